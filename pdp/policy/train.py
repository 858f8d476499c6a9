"""`pdp train`: behaviour cloning of a policy on a collected dataset.

Single process, or data-parallel with ``torchrun --nproc_per_node N -m pdp.cli train ...``
(gloo on CPUs: each rank draws its own batches, gradients are averaged, rank 0 writes the
checkpoint). Checkpoints are written atomically every ``checkpoint_every_s`` and at the end;
``--resume`` continues from the last one (optimizer, schedule, EMA, RNG, step).
"""

from __future__ import annotations

import dataclasses
import math
import os
import sys
import time
from pathlib import Path

import numpy as np
import torch
from torch.optim.swa_utils import AveragedModel, get_ema_multi_avg_fn

from pdp.runs import RunLog, StopFlag, describe_differences, setting_differences
from pdp.data.dataset import Dataset, dataset_experts
from pdp.data.observations import dataset_observation
from pdp.data.sampler import windows
from pdp.checkpoint import load_checkpoint, parent_of, save_atomic, with_sitting
from pdp.policy.checkpoint import FORMAT, build_model, policy_payload
from pdp.policy.models import DiffusionConfig


PRECISIONS = ("fp32", "bf16")


def autocast(precision: str):
    """The context a training forward pass runs in for ``precision`` (one of PRECISIONS)."""
    return torch.autocast("cpu", dtype=torch.bfloat16, enabled=precision == "bf16")


def cpu_has_bf16() -> bool:
    """Whether this CPU computes in bfloat16 (AVX512-BF16 or AMX); without it autocast emulates
    bf16, 4-6x slower than float32 (an AVX2-only EPYC: 1.65 vs 0.40 s a diffusion step of 256)."""
    return bool(torch.cpu._is_avx512_bf16_supported() or torch.cpu._is_amx_tile_supported())


def make_optimizer(model: torch.nn.Module, lr: float, weight_decay: float) -> torch.optim.AdamW:
    """AdamW, betas (0.9, 0.95); the fused kernel takes 1.4 instead of
    7.6 ms a step for the shipped 1.2 M-parameter text policy on 2 cores."""
    return torch.optim.AdamW(model.parameters(), lr=lr, betas=(0.9, 0.95), weight_decay=weight_decay, fused=True)


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    """Behaviour cloning of one policy."""

    dataset: str
    out: str
    policy: str = "diffusion"
    task: str = "track"
    obs_horizon: int = 4
    action_horizon: int = 1
    """Actions predicted (and executed) per plan. The paper uses 12 for text; at our scale a
    12-action text policy fell within 1-5 s in every episode where the same data at 1 walks
    (README, "Text to motion"), as the paper's push ablation also finds longer horizons worse."""
    emb: int = 128
    """The shipped size (emb 128, 2 + 2 layers, 1.1 M parameters with the tracking observation);
    the paper's is emb 256, 2 + 4 (6.4 M): see README, "Network size"."""
    encoder_layers: int = 2
    decoder_layers: int = 2
    heads: int = 4
    dropout: float = 0.0
    """Dropout in the transformer's attention and feed-forward blocks (runs before this option
    had 0.1). At 0 the text policy trains 1.5x faster on a CPU (its random masks were a fifth
    of a step) and succeeded in 74 instead of 48 % of the prompted episodes (README "Training
    speed")."""
    batch: int = 256
    steps: int = 20_000
    lr: float = 1e-4
    weight_decay: float = 1e-3
    warmup: int = 100
    ema_decay: float = 0.999
    diffusion_steps: int = 10
    text_encoder: str = "minilm"
    text_dropout: float = 0.0
    """Text policies: the share of training windows whose caption embedding is the null text
    (zeros), so the network also learns the unconditioned policy that classifier-free guidance
    (``pdp eval --guidance``) steers away from."""
    beta: float = 1e-3
    """C-VAE: weight of the KL term."""
    seed: int = 0
    checkpoint_every_s: float = 120.0
    threads: int = 0
    """Torch threads per process (0: the cores divided by the processes)."""
    precision: str = "fp32"
    """"bf16": the forward pass under bfloat16 autocast (weights, optimizer and EMA stay fp32);
    faster on CPUs with bf16 units (AMX, AVX512-BF16), see README "Training speed"."""

    init: str = ""
    """Start from this policy's weights and normalizers instead of at random (a fine-tune on more
    or other data of the same task; its network must be this one's): its raw weights, with the
    average starting from them."""

    def __post_init__(self) -> None:
        if self.task not in ("track", "push", "text"):
            raise ValueError(f"task must be track, push or text, got {self.task!r}")
        if self.policy not in ("diffusion", "mlp", "cvae"):
            raise ValueError(f"policy must be diffusion, mlp or cvae, got {self.policy!r}")
        if self.policy == "cvae" and self.task == "text":
            raise ValueError("the C-VAE baseline is for the push and track tasks (its latent takes the text slot)")
        if not 0.0 <= self.dropout < 1.0:
            raise ValueError(f"dropout must be in [0, 1), got {self.dropout}")
        if not 0.0 <= self.text_dropout < 1.0:
            raise ValueError(f"text_dropout must be in [0, 1), got {self.text_dropout}")
        if self.text_dropout and self.task != "text":
            raise ValueError(f"text_dropout drops captions: it is for the text task, not {self.task}")
        if self.precision not in PRECISIONS:
            raise ValueError(f"precision must be one of {', '.join(PRECISIONS)}, got {self.precision!r}")
        for f in ("batch", "steps", "obs_horizon", "action_horizon"):
            if getattr(self, f) < 1:
                raise ValueError(f"{f} must be >= 1, got {getattr(self, f)}")


def upgrade_config(d: dict) -> dict:
    """A ``TrainConfig`` dict of an older run as today's fields read it: an unset action
    horizon was the task's (12 for text, else 1), the dropout 0.1; a field added since takes its
    default."""
    d = dict(d)
    d.setdefault("dropout", 0.1)  # what every run had before the option
    for f in dataclasses.fields(TrainConfig):
        if f.name not in d and f.default is not dataclasses.MISSING:
            d[f.name] = f.default
    if d.get("action_horizon", 0) is None:
        d["action_horizon"] = 12 if d.get("task") == "text" else 1
    return d


def _dist() -> tuple[int, int]:
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world > 1 and not torch.distributed.is_initialized():
        torch.distributed.init_process_group("gloo")
    return (torch.distributed.get_rank() if world > 1 else 0), world


class BCTrainer:
    def __init__(self, cfg: TrainConfig, *, resume: bool = False) -> None:
        self.cfg = cfg
        self.rank, self.world = _dist()
        # One intra-op pool per core in all: oversubscribed torch threads spin and crawl.
        torch.set_num_threads(cfg.threads or max(1, (os.cpu_count() or 1) // self.world))
        if cfg.precision == "bf16" and not cpu_has_bf16() and self.rank == 0:
            print(f"{cfg.out}: warning: this CPU has no bfloat16 instructions (avx512_bf16 or amx_bf16), so "
                  "precision bf16 is emulated and trains several times slower than fp32 here", file=sys.stderr)
        ds = Dataset(cfg.dataset)
        if ds.num_steps == 0:
            raise ValueError(f"{cfg.dataset}: the dataset holds no episode")
        self.obs = torch.from_numpy(dataset_observation(ds, cfg.task))
        self.actions = torch.from_numpy(ds.load(["action"])["action"].astype(np.float32))
        self.win = windows(ds.episode_starts, ds.episode_ends, cfg.obs_horizon, cfg.action_horizon)
        self.next_row = windows(ds.episode_starts, ds.episode_ends, 1, 2).action_index[:, 1]  # t+1, held at the end
        self.dataset_meta = ds.meta
        self.text_info, self.text_table, self.text_of_row = None, None, None
        if cfg.task == "text":
            self._prepare_text(ds)
        net = dict(obs_dim=self.obs.shape[1], action_dim=self.actions.shape[1], obs_horizon=cfg.obs_horizon,
                   action_horizon=cfg.action_horizon, emb=cfg.emb, encoder_layers=cfg.encoder_layers,
                   decoder_layers=cfg.decoder_layers, heads=cfg.heads, attn_dropout=cfg.dropout,
                   text_dim=self.text_info["dim"] if self.text_info else 0)
        diffusion = dataclasses.asdict(DiffusionConfig(train_steps=cfg.diffusion_steps,
                                                       inference_steps=cfg.diffusion_steps))
        torch.manual_seed(cfg.seed)
        self.model = build_model(cfg.policy, net, diffusion if cfg.policy == "diffusion" else None,
                                 {"beta": cfg.beta} if cfg.policy == "cvae" else None)
        self.model.fit_normalizers(self.obs, self.actions)
        resuming = resume and Path(cfg.out).exists()
        init = self._warm_start(Path(cfg.init)) if cfg.init and not resuming else None
        self.ema = AveragedModel(self.model, multi_avg_fn=get_ema_multi_avg_fn(cfg.ema_decay))
        self.net = self.model
        if self.world > 1:
            self.net = torch.nn.parallel.DistributedDataParallel(self.model)
        self.opt = make_optimizer(self.model, cfg.lr, cfg.weight_decay)
        warm, total = cfg.warmup, cfg.steps
        self.sched = torch.optim.lr_scheduler.LambdaLR(self.opt, lambda s: min(1.0, (s + 1) / max(1, warm)) * 0.5 * (
            1 + math.cos(math.pi * min(1.0, s / max(1, total)))))
        self.gen = torch.Generator().manual_seed(cfg.seed * 1000 + self.rank)
        self.step = 0
        self.out = Path(cfg.out)
        # What it was made from: the dataset (by name) and the experts that labelled it (name, SHA-256).
        experts = [parent_of(e) for e in dataset_experts(ds.meta) if Path(e).is_file()]
        self.lineage = {"parent": {"file": Path(cfg.dataset).name, "experts": experts}, "sittings": []}
        if init is not None:
            self.lineage["parent"]["init"] = init
        self._sitting: tuple[int, float] | None = None  # (step, time) when this sitting began
        if resuming:
            self._load()

    def _warm_start(self, path: Path) -> dict:
        """Load the weights and normalizers of the policy at ``path`` (``cfg.init``) into the
        model; returns its lineage entry (the run's starting point beside the dataset)."""
        ck = load_checkpoint(path, expect=FORMAT)
        for key in ("task", "policy"):
            if ck.get(key) != getattr(self.cfg, key):
                raise ValueError(f"{path}: a {ck.get(key)} policy; --init needs one of this run's {key} "
                                 f"({getattr(self.cfg, key)})")
        try:
            self.model.load_state_dict(ck["model"])
        except RuntimeError as e:
            shapes = ", ".join(f"{k}={v}" for k, v in ck.get("net", {}).items() if k != "text_dim")
            raise ValueError(f"{path}: its network ({shapes}) is not this run's; give --init a policy of the "
                             f"same --emb, layers, horizons and observation ({str(e).splitlines()[0]})") from None
        return parent_of(path)

    def _prepare_text(self, ds: Dataset) -> None:
        from pdp.policy.text import caption_pairs, text_encoder

        enc = text_encoder(self.cfg.text_encoder)
        clips = ds.meta["clips"]
        captions = caption_pairs(clips, ds.meta.get("captions", {}))
        emb = enc.encode([t for _, t in captions])
        self.text_info = {**enc.describe(), "spec": self.cfg.text_encoder}
        self.text_table = torch.from_numpy(emb)
        # Each clip's captions are consecutive rows of the table: a random one per sample.
        counts = [sum(c == clip for c, _ in captions) for clip in clips]
        self.caption_count = torch.tensor(counts)
        self.caption_first = torch.tensor(np.concatenate([[0], np.cumsum(counts)[:-1]]).astype(np.int64))
        self.text_of_row = torch.from_numpy(ds.load(["clip"])["clip"].astype(np.int64))

    # ----------------------------------------------------------------------------- batches
    def batch(self) -> tuple[torch.Tensor, ...]:
        idx = torch.randint(0, len(self.win.obs_index), (self.cfg.batch,), generator=self.gen).numpy()
        obs = self.obs[self.win.obs_index[idx]]
        act = self.actions[self.win.action_index[idx]]
        valid = torch.from_numpy(self.win.action_valid[idx].astype(np.float32))
        text = None
        if self.text_table is not None:
            clip = self.text_of_row[self.win.obs_index[idx, -1]]
            u = torch.rand(len(clip), generator=self.gen)
            pick = self.caption_first[clip] + (u * self.caption_count[clip]).long().clamp(max=self.caption_count[clip] - 1)
            text = self.text_table[pick]
            if self.cfg.text_dropout:
                text = text * (torch.rand(len(text), 1, generator=self.gen) >= self.cfg.text_dropout)
        return obs, act, text, valid, self.obs[self.next_row[self.win.obs_index[idx, -1]]]

    # ----------------------------------------------------------------------------- state
    def save(self) -> None:
        if self.rank != 0:
            return
        train_state = {"step": self.step, "config": dataclasses.asdict(self.cfg), "optimizer": self.opt.state_dict(),
                       "scheduler": self.sched.state_dict(), "generator": self.gen.get_state(),
                       "torch_rng": torch.get_rng_state(),  # dropout draws from the global generator
                       "ema_full": self.ema.state_dict()}
        payload = policy_payload(self.model, self.ema.module.state_dict(), task=self.cfg.task,
                                 text_encoder=self.text_info, dataset_meta=self.dataset_meta, train_state=train_state)
        payload["lineage"] = self.lineage_now()
        self.out.parent.mkdir(parents=True, exist_ok=True)
        save_atomic(payload, self.out)

    def lineage_now(self) -> dict:
        """The policy's lineage with the sitting in progress (``pdp.checkpoint.sitting``) in it."""
        return with_sitting(self.lineage, self._sitting, dataclasses.asdict(self.cfg), counter="steps",
                            count=self.step, wall_s=time.perf_counter())

    def _load(self) -> None:
        ck = load_checkpoint(self.out, expect=FORMAT)
        t = ck["train"]
        old, new = upgrade_config(t["config"]), dataclasses.asdict(self.cfg)
        if old != new:
            diff = describe_differences(setting_differences(old, new))
            raise ValueError(f"{self.out}: trained with another configuration ({diff}); use a new --out or the same flags")
        self.model.load_state_dict(ck["model"])
        self.ema.load_state_dict(t["ema_full"])
        self.opt.load_state_dict(t["optimizer"])
        self.sched.load_state_dict(t["scheduler"])
        self.gen.set_state(t["generator"])
        torch.set_rng_state(t["torch_rng"])
        self.step = int(t["step"])
        self.lineage = ck.get("lineage", self.lineage)  # files trained before lineage: none recorded

    # ----------------------------------------------------------------------------- loop
    def train_step(self) -> float:
        self.model.train()
        obs, act, text, valid, next_obs = self.batch()
        with autocast(self.cfg.precision):
            loss = self.net(obs, act, text, valid, self.gen, next_obs)  # through DDP's forward when distributed
        self.opt.zero_grad()
        loss.backward()
        torch.nn.utils.clip_grad_norm_(self.model.parameters(), 1.0)
        self.opt.step()
        self.sched.step()
        self.ema.update_parameters(self.model)
        self.step += 1
        return loss.item()

    def run(self, *, progress: bool = True, max_seconds: float | None = None) -> dict:
        log = RunLog(self.out.with_suffix(".csv"), "step") if self.rank == 0 else None
        bar = None
        if progress and self.rank == 0:
            from tqdm import tqdm

            bar = tqdm(total=self.cfg.steps, initial=self.step, unit="steps")
        start = last_save = time.perf_counter()
        self._sitting = (self.step, start)
        losses: list[float] = []
        stop = StopFlag()
        try:
            while self.step < self.cfg.steps and not stop.requested:
                losses.append(self.train_step())
                if bar is not None:
                    bar.update(1)
                    bar.set_postfix(loss=f"{np.mean(losses[-50:]):.4f}")
                if log is not None and self.step % 50 == 0:
                    log.add({"step": self.step, "loss": float(np.mean(losses[-50:])),
                             "lr": self.sched.get_last_lr()[0], "wall_s": round(time.perf_counter() - start, 2)})
                if time.perf_counter() - last_save > self.cfg.checkpoint_every_s:
                    self.save()
                    last_save = time.perf_counter()
                if max_seconds is not None and time.perf_counter() - start > max_seconds:
                    break
        finally:
            stop.restore()
            if log is not None and losses and self.step % 50:  # the log ends where the training stopped
                log.add({"step": self.step, "loss": float(np.mean(losses[-50:])),
                         "lr": self.sched.get_last_lr()[0], "wall_s": round(time.perf_counter() - start, 2)})
            if log is not None:
                log.close()
            self.lineage, self._sitting = self.lineage_now(), None
            self.save()
            if bar is not None:
                bar.close()
        return {"step": self.step, "loss": float(np.mean(losses[-50:])) if losses else float("nan"),
                "samples_per_s": len(losses) * self.cfg.batch * self.world / max(1e-9, time.perf_counter() - start)}

