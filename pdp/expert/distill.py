"""Distilling specialists into one student (DAgger): the first stage of the universal tracker.

The student is an expert network (``ppo.ActorCritic``; its file is an expert file, so every
tool that takes an expert takes it) that observes the reference ahead without the clip's phase,
in the twist heading frame (defined for the getups too). Every iteration:

1. it acts in the tracking simulator over all the teachers' clips, with the collection's action
   noise (the teacher acts instead in a share of the envs that falls from 1 to 0 over the first
   ``teacher_iters`` iterations, so early episodes do not all end at once);
2. the specialist of each env's clip labels every visited state with its own action (its own
   observation of the same state rows, its residual turned into the student's);
3. the student fits the labels of the aggregated set (the newest ``buffer`` rows), a squared
   error on the mean action.

Episodes end when the bodies are ``terminate_distance`` from the reference on average, so the
student's own mistakes are what it learns to recover from. A resumed run continues the weights,
the optimizer, the simulator and the counters exactly; the aggregated set starts empty again
(it is large and refills within a few iterations).
"""

from __future__ import annotations

import dataclasses
import json
import time
from pathlib import Path

import numpy as np
import torch

from pdp.character import CONTROL_DT, NUM_JOINTS
from pdp.checkpoint import CheckpointError, load_checkpoint, parent_of, save_atomic, with_sitting
from pdp.expert.checkpoint import EXPERT_FORMAT, build_model, expert_file, expert_payload
from pdp.expert.config import ExpertConfig
from pdp.expert.controller import ExpertController
from pdp.expert.train import run_sitting, to_numpy, to_torch
from pdp.runs import describe_differences, setting_differences
from pdp.sim.reference import build_tables
from pdp.sim.tracking import PushConfig, TrackingConfig, TrackingSim

RUN_FORMAT = "pdp-distill-run"


@dataclasses.dataclass(frozen=True)
class DistillConfig:
    """A distillation run."""

    teachers: tuple[str, ...] = ()
    """Expert files; each labels the states of its own clips."""
    clips: tuple[str, ...] = ()
    """Clips to track (default: all the teachers' clips); each needs a teacher."""
    num_envs: int = 64
    """Environments stepped together."""
    steps_per_iter: int = 64
    """Control steps per env per iteration."""
    total_samples: int = 20_000_000
    """Stop after this many environment steps."""
    hidden: tuple[int, ...] = (512, 512, 256)
    """The student's actor and critic layers."""
    action_noise: float = 0.1
    """Gaussian noise on the student's actions while it collects (action units, the collection's)."""
    teacher_iters: int = 10
    """The teachers act in a share of the envs that falls linearly from 1 to 0 over these iterations."""
    buffer: int = 200_000
    """Rows of the aggregated set the student fits (the newest)."""
    epochs: int = 2
    """Passes over the newest rows per iteration (as many older rows drawn beside them)."""
    minibatch: int = 1024
    lr: float = 3e-4
    tracking: TrackingConfig = TrackingConfig(heading="twist", terminate_on="mean", phase=False)
    threads: int = 2
    seed: int = 0
    checkpoint_every_s: float = 180.0

    def __post_init__(self) -> None:
        if not self.teachers:
            raise ValueError("teachers: name at least one expert file")
        for field in ("num_envs", "steps_per_iter", "total_samples", "buffer", "epochs", "minibatch", "threads"):
            if getattr(self, field) < 1:
                raise ValueError(f"{field} must be >= 1, got {getattr(self, field)}")
        if self.action_noise < 0 or self.teacher_iters < 0:
            raise ValueError("action_noise and teacher_iters must be >= 0")

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> DistillConfig:
        d = dict(d)
        t = dict(d["tracking"])
        t["push"] = PushConfig(**{k: tuple(v) if isinstance(v, list) else v for k, v in t["push"].items()})
        d["tracking"] = TrackingConfig(**t)
        for f in ("teachers", "clips", "hidden"):
            d[f] = tuple(d[f])
        return cls(**d)


RESUME_FREE = ("threads", "checkpoint_every_s", "total_samples")


class Distiller:
    """One DAgger run in a folder: ``checkpoint.pt`` (to resume), ``expert.pt`` (the student as
    an expert file), ``log.csv`` and its TensorBoard twin."""

    def __init__(self, cfg: DistillConfig, out: str | Path, *, resume: bool = False) -> None:
        self.cfg, self.out = cfg, Path(out)
        self.out.mkdir(parents=True, exist_ok=True)
        torch.manual_seed(cfg.seed)
        self.teachers = [ExpertController(t) for t in cfg.teachers]
        owner = {}
        for k, t in enumerate(self.teachers):
            for c in t.clips:
                owner.setdefault(c, k)
        self.clips = list(cfg.clips or owner)
        missing = [c for c in self.clips if c not in owner]
        if missing:
            raise ValueError(f"no teacher tracks {', '.join(missing)}: add its expert to --teachers")
        self.teacher_of_clip = np.array([owner[c] for c in self.clips])
        self.sim = TrackingSim(build_tables(self.clips, CONTROL_DT, cfg.tracking.horizon_s), cfg.num_envs,
                               config=cfg.tracking, threads=cfg.threads, seed=cfg.seed)
        self.expert_cfg = ExpertConfig(clips=tuple(self.clips), num_envs=cfg.num_envs, hidden=cfg.hidden,
                                       tracking=cfg.tracking, threads=cfg.threads, seed=cfg.seed)
        self.model = build_model(self.expert_cfg, self.sim.obs_size)
        self.optimizer = torch.optim.Adam(self.model.actor.parameters(), lr=cfg.lr)
        self.generator = torch.Generator().manual_seed(cfg.seed)
        self.rng = np.random.default_rng(cfg.seed + 1)
        self.iteration, self.samples, self.wall = 0, 0, 0.0
        self.obs_buf = np.zeros((0, self.sim.obs_size), dtype=np.float32)
        self.label_buf = np.zeros((0, NUM_JOINTS), dtype=np.float32)
        self.lineage = {"parent": None, "teachers": [parent_of(t) for t in cfg.teachers], "sittings": []}
        self._sitting: tuple[int, float] | None = None
        if resume and (self.out / "checkpoint.pt").exists():
            self._load(self.out / "checkpoint.pt")

    # ----------------------------------------------------------------------------- labels
    def labels(self, rows: dict[str, np.ndarray]) -> np.ndarray:
        """(N, 28) each env's teacher's action, in the student's units (residual x 0.5 rad)."""
        out = np.zeros((self.sim.n, NUM_JOINTS))
        teacher = self.teacher_of_clip[self.sim.clip]
        for k in np.unique(teacher):
            idx = np.flatnonzero(teacher == k)
            sub = {key: value[idx] for key, value in rows.items()}
            t = self.teachers[k]
            targets = t.targets(sub, t.residual(t.features(sub)))
            out[idx] = (targets - sub["ref_qpos"][:, 0, 7:]) / self.expert_cfg.action_scale
        return out

    def teacher_share(self) -> float:
        return max(0.0, 1.0 - self.iteration / self.cfg.teacher_iters) if self.cfg.teacher_iters else 0.0

    # ----------------------------------------------------------------------------- loop
    def collect(self) -> dict[str, float]:
        """One rollout of steps_per_iter steps; the visited states and labels join the set."""
        obs_rows, label_rows = [], []
        teacher_acts = self.rng.uniform(size=self.sim.n) < self.teacher_share()
        ended, failed = 0, 0
        for _ in range(self.cfg.steps_per_iter):
            rows = self.sim.state_rows()
            obs = self.sim.observe()
            label = self.labels(rows)
            with torch.no_grad():
                own = self.model.act(torch.from_numpy(obs)).numpy().astype(np.float64)
            action = np.where(teacher_acts[:, None], label, own)
            action = action + self.rng.normal(0.0, self.cfg.action_noise, size=action.shape)
            obs_rows.append(obs)
            label_rows.append(label.astype(np.float32))
            r = self.sim.step(rows["ref_qpos"][:, 0, 7:] + self.expert_cfg.action_scale * action)
            ended += int((r.terminated | r.truncated).sum())
            failed += int(r.terminated.sum())
        obs_new, label_new = np.concatenate(obs_rows), np.concatenate(label_rows)
        self.model.obs_norm.update(torch.from_numpy(obs_new))
        self.obs_buf = np.concatenate([self.obs_buf, obs_new])[-self.cfg.buffer:]
        self.label_buf = np.concatenate([self.label_buf, label_new])[-self.cfg.buffer:]
        return {"episodes_ended": ended, "failure_share": failed / max(1, ended), "teacher_share": float(
            teacher_acts.mean())}

    def take_student(self, path: str | Path) -> None:
        """Act with the weights of the expert at ``path`` (``dagger_set`` of a student trained
        on since, e.g. by PPO); it must observe as this run does (layers, heading frame, phase)."""
        ck = load_checkpoint(expert_file(path), expect=EXPERT_FORMAT)
        theirs = ExpertConfig.from_dict(ck["config"])
        mine = self.cfg.tracking
        if theirs.hidden != self.cfg.hidden or ck["obs_size"] != self.sim.obs_size or (
                theirs.tracking.heading, theirs.tracking.phase) != (mine.heading, mine.phase):
            raise ValueError(f"{path}: a student of layers {theirs.hidden}, {ck['obs_size']} observations, "
                             f"{theirs.tracking.heading} heading, phase {theirs.tracking.phase}; this run's is "
                             f"{self.cfg.hidden}, {self.sim.obs_size}, {mine.heading}, phase {mine.phase}")
        self.model.load_state_dict(ck["model"])

    def dagger_set(self, rows: int) -> tuple[np.ndarray, np.ndarray]:
        """(rows, D) observations and (rows, 28) labels of states the student visits acting alone
        (with the collection noise), each labelled by its clip's teacher: the distillation term
        a PPO fine-tune keeps beside its own loss (``pdp train-expert --demos``). The run's
        counters and set stay as they were."""
        obs, labels = [], []
        while sum(len(o) for o in obs) < rows:
            for _ in range(self.cfg.steps_per_iter):
                r_obs, state = self.sim.observe(), self.sim.state_rows()
                label = self.labels(state)
                with torch.no_grad():
                    own = self.model.act(torch.from_numpy(r_obs)).numpy().astype(np.float64)
                obs.append(r_obs)
                labels.append(label.astype(np.float32))
                action = own + self.rng.normal(0.0, self.cfg.action_noise, size=own.shape)
                self.sim.step(state["ref_qpos"][:, 0, 7:] + self.expert_cfg.action_scale * action)
        return np.concatenate(obs)[:rows], np.concatenate(labels)[:rows]

    def fit(self) -> float:
        """Minibatch passes over the newest rows, each batch half newest, half drawn from the set."""
        n = len(self.obs_buf)
        new = min(n, self.cfg.num_envs * self.cfg.steps_per_iter)
        obs, labels = torch.from_numpy(self.obs_buf), torch.from_numpy(self.label_buf)
        losses = []
        for _ in range(self.cfg.epochs):
            order = torch.randperm(new, generator=self.generator) + (n - new)
            for start in range(0, new, self.cfg.minibatch // 2):
                pick = torch.cat([order[start:start + self.cfg.minibatch // 2],
                                  torch.randint(0, n, (self.cfg.minibatch // 2,), generator=self.generator)])
                loss = ((self.model.act(obs[pick]) - labels[pick]) ** 2).sum(-1).mean()
                self.optimizer.zero_grad()
                loss.backward()
                self.optimizer.step()
                losses.append(loss.item())
        return float(np.mean(losses))

    def iterate(self) -> dict[str, float]:
        start = time.perf_counter()
        torch.set_num_threads(1)  # MuJoCo's threads need the cores during rollouts
        stats = self.collect()
        rollout_s = time.perf_counter() - start
        torch.set_num_threads(self.cfg.threads)
        loss = self.fit()
        self.iteration += 1
        self.samples += self.cfg.num_envs * self.cfg.steps_per_iter
        self.wall += time.perf_counter() - start
        return {"iteration": self.iteration, "samples": self.samples, "wall_s": round(self.wall, 2),
                "loss": loss, "buffer": len(self.obs_buf), "rollout_s": round(rollout_s, 3), **stats}

    def run(self, *, max_seconds: float | None = None, progress: bool = False) -> dict[str, float]:
        return run_sitting(self, max_seconds=max_seconds, progress=progress,
                           postfix=lambda row: {"loss": f"{row['loss']:.4f}"})

    # ----------------------------------------------------------------------------- state
    def lineage_now(self) -> dict:
        return with_sitting(self.lineage, self._sitting, self.cfg.to_dict(), counter="samples", count=self.samples,
                            wall_s=self.wall)

    def save(self) -> None:
        state = {"format": RUN_FORMAT, "version": 1, "config": self.cfg.to_dict(), "model": self.model.state_dict(),
                 "optimizer": self.optimizer.state_dict(), "generator": self.generator.get_state(),
                 "rng": json.dumps(self.rng.bit_generator.state), "torch_rng": torch.get_rng_state(),
                 "sim": to_torch(self.sim.get_state()),
                 "iteration": self.iteration, "samples": self.samples, "wall": self.wall,
                 "lineage": self.lineage_now()}
        save_atomic(state, self.out / "checkpoint.pt")
        save_atomic(expert_payload(self.model, self.expert_cfg, self.sim.obs_size,
                                   {"samples": self.samples, "wall_s": self.wall, "iteration": self.iteration},
                                   self.lineage_now()), self.out / "expert.pt")

    def _load(self, path: Path) -> None:
        ck = load_checkpoint(path, expect=RUN_FORMAT)
        differ = setting_differences(ck["config"], self.cfg.to_dict(), free=RESUME_FREE)
        if differ:
            raise CheckpointError(f"{path}: the run was started with other settings ({describe_differences(differ)}); "
                                  "use the same flags or a new --out")
        self.model.load_state_dict(ck["model"])
        self.optimizer.load_state_dict(ck["optimizer"])
        self.generator.set_state(ck["generator"])
        self.rng.bit_generator.state = json.loads(ck["rng"])
        torch.set_rng_state(ck["torch_rng"])
        self.sim.set_state(to_numpy(ck["sim"]))
        self.iteration, self.samples, self.wall = ck["iteration"], ck["samples"], ck["wall"]
        self.lineage = ck.get("lineage", self.lineage)
