"""Training an expert: PPO on the tracking task, with logs, periodic checkpoints and resume.

A run lives in one folder: ``checkpoint.pt`` (everything needed to continue exactly: model,
optimizer, normalizer, RNG and env states, counters), ``expert.pt`` (the policy alone, what
evaluation, collection and the sandbox load) and ``log.csv`` (one row per iteration).
"""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path

import numpy as np
import torch

from pdp.character import CONTROL_DT, NQ, NUM_JOINTS, NV
from pdp.checkpoint import load_checkpoint, parent_of, save_atomic, with_sitting
from pdp.expert import ppo
from pdp.expert.checkpoint import EXPERT_FORMAT, build_model, expert_file, expert_payload
from pdp.expert.config import ExpertConfig, config_differences
from pdp.expert.curriculum import TrainingStarts
from pdp.expert.demos import load_demos
from pdp.runs import RunLog, StopFlag, describe_differences
from pdp.sim.env import GRAVITY
from pdp.motion.stitch import random_sequences
from pdp.sim.reference import ReferenceTable, build_tables, reference_library
from pdp.sim.tracking import TrackingSim


FLIGHT_CLEARANCE = 0.03  # m: no body geom this close to the floor means the character is airborne
FLIGHT_MIN_S = 0.2  # flights shorter than this are not checked (too few frames to fit)
FLIGHT_GRAVITY_TOLERANCE = 0.3  # a flight whose centre of mass falls 30 % faster or slower than g


def flight_problems(clip) -> list[str]:
    """Airborne stretches of a clip (no body within ``FLIGHT_CLEARANCE`` of the floor for at
    least ``FLIGHT_MIN_S``) whose centre of mass, on our character's masses, does not fall at
    gravity's 9.81 m/s^2: no physics can follow such a flight exactly. A clip at the wrong frame
    rate or scale shows up here too."""
    from pdp.motion.kinematics import ForwardKinematics

    fk = ForwardKinematics()
    q = clip.qpos
    air = np.flatnonzero(fk.lowest_point(q) > FLIGHT_CLEARANCE)
    problems = []
    for frames in np.split(air, np.flatnonzero(np.diff(air) > 1) + 1):
        if len(frames) < 4 or len(frames) / clip.fps < FLIGHT_MIN_S:
            continue
        t = frames / clip.fps
        fall = 2.0 * np.polyfit(t, fk.com(q[frames])[:, 2], 2)[0]  # the fitted parabola's acceleration
        if abs(fall + GRAVITY) > FLIGHT_GRAVITY_TOLERANCE * GRAVITY:
            problems.append(f"{clip.name}: airborne for {len(frames) / clip.fps:.2f} s from {t[0]:.2f} s, the reference's "
                            f"centre of mass falls at {-fall:.1f} m/s^2, not {GRAVITY:.2f}; the character cannot follow "
                            "that flight exactly")
    return problems


def reference_problems(clip) -> list[str]:
    """What in a clip's reference the character cannot follow: joint angles past the joint
    ranges (the PD targets get clipped there), a loop whose last frame's joint angles are not
    its first's (a hinge that winds a full turn per cycle, e.g. a windmilling arm) and flights
    that do not fall at gravity's rate (``flight_problems``)."""
    from pdp.character.humanoid import JOINT_NAMES
    from pdp.sim.env import HumanoidEnv

    lo, hi = HumanoidEnv().model.actuator_ctrlrange.T
    q = clip.qpos[:, 7:]
    out = (q < lo - 1e-3) | (q > hi + 1e-3)
    problems = []
    if out.any():
        joints = ", ".join(JOINT_NAMES[k] for k in np.flatnonzero(out.any(axis=0)))
        problems.append(f"{clip.name}: the reference leaves the joint ranges in {100 * out.any(axis=1).mean():.0f} % "
                        f"of its frames ({joints}); the character cannot follow it there")
    if clip.loop:
        jump = np.abs(q[-1] - q[0])
        if jump.max() > np.radians(30):
            joints = ", ".join(JOINT_NAMES[k] for k in np.flatnonzero(jump > np.radians(30)))
            problems.append(f"{clip.name}: the loop's joint angles jump by up to {np.degrees(jump.max()):.0f} deg from "
                            f"its last frame to its first ({joints}); the reference jumps there every cycle")
    return problems + flight_problems(clip)


def training_references(cfg: ExpertConfig) -> list[ReferenceTable]:
    """The references a run tracks: its clips, then its ``cfg.sequences`` stitched sequences over
    them (sequence i drawn with seed ``cfg.sequence_seed * 100_000 + i``)."""
    lib = reference_library(cfg.clips)
    tables = build_tables(cfg.clips, CONTROL_DT, cfg.tracking.horizon_s, lib)
    if cfg.sequences:
        seqs = random_sequences(lib, list(cfg.clips), cfg.sequences,
                                seconds=cfg.sequence_seconds, seed=cfg.sequence_seed, prefix="train_seq")
        tables += [ReferenceTable.build(q, CONTROL_DT, horizon_s=cfg.tracking.horizon_s) for q in seqs]
    return tables


class Trainer:
    """One expert's PPO run; ``run`` trains until ``total_samples`` or ``max_seconds``."""

    def __init__(self, cfg: ExpertConfig, out: str | Path, *, resume: bool = False,
                 init: str | Path | None = None, init_std: float | None = None) -> None:
        """``init``: an expert to warm-start from, with its exploration noise or ``init_std``."""
        self.cfg, self.out = cfg, Path(out)
        self.out.mkdir(parents=True, exist_ok=True)
        torch.manual_seed(cfg.seed)
        tables = training_references(cfg)
        self.starts = TrainingStarts(cfg.curriculum, tables, build_tables(cfg.curriculum.entry_clips, CONTROL_DT, 1.0),
                                     dt=CONTROL_DT, nq=NQ, nv=NV)
        self.sim = TrackingSim(tables, cfg.num_envs, config=cfg.tracking, rewards=cfg.rewards, starts=self.starts,
                               threads=cfg.threads, seed=cfg.seed)
        self.model = build_model(cfg, self.sim.obs_size)
        self.optimizer = torch.optim.Adam(self.model.parameters(), lr=cfg.ppo.lr)
        self.generator = torch.Generator().manual_seed(cfg.seed)
        self.iteration, self.samples, self.wall = 0, 0, 0.0
        self.episode_return = np.zeros(cfg.num_envs)
        self.episode_length = np.zeros(cfg.num_envs, dtype=int)
        self.finished: list[tuple[float, int]] = []
        self.obs = self.sim.observe()
        self.lineage = {"parent": parent_of(expert_file(init)) if init is not None and not resume else None,
                        "sittings": []}
        self._sitting: tuple[int, float] | None = None  # (samples, wall s) when this sitting began
        self.demos = None
        resuming = resume and (self.out / "checkpoint.pt").exists()
        if cfg.demos and not resuming:
            self.demos = load_demos(cfg.demos, self.sim.obs_size, NUM_JOINTS)
        if resuming:
            self._load(self.out / "checkpoint.pt")
        elif init is not None:
            warm_start(self.model, init)
            if init_std is not None:
                if not init_std >= cfg.min_std:
                    raise ValueError(f"--init-std {init_std} is below --min-std {cfg.min_std}; the floor would hide it")
                with torch.no_grad():
                    self.model.log_std.fill_(float(np.log(init_std)))

    # ----------------------------------------------------------------------------- state
    def state(self) -> dict:
        return {
            "format": "pdp-expert-run", "version": 1, "config": self.cfg.to_dict(),
            "model": self.model.state_dict(), "optimizer": self.optimizer.state_dict(),
            "generator": self.generator.get_state(), "torch_rng": torch.get_rng_state(),
            "venv": to_torch({**self.sim.get_state(), **self.starts.state()}), "obs": torch.from_numpy(self.obs),
            "iteration": self.iteration, "samples": self.samples, "wall": self.wall,
            "episode_return": torch.from_numpy(self.episode_return),
            "episode_length": torch.from_numpy(self.episode_length),
            "lineage": self.lineage_now(),
            **({"demos": self.demos} if self.demos is not None else {}),
        }

    def lineage_now(self) -> dict:
        """The run's lineage with the sitting in progress (``pdp.checkpoint.sitting``) in it."""
        return with_sitting(self.lineage, self._sitting, self.cfg.to_dict(), counter="samples", count=self.samples,
                            wall_s=self.wall)

    def _load(self, path: Path) -> None:
        ck = load_checkpoint(path, expect="pdp-expert-run")
        differ = config_differences(ExpertConfig.from_dict(ck["config"]), self.cfg)  # older runs: new fields default
        if differ:
            raise ValueError(f"{path}: the run was started with another configuration ({describe_differences(differ)}); "
                             "use a new --out or the same flags")
        self.model.load_state_dict(ck["model"])
        self.optimizer.load_state_dict(ck["optimizer"])
        self.generator.set_state(ck["generator"])
        torch.set_rng_state(ck["torch_rng"])
        state = to_numpy(ck["venv"])
        self.sim.set_state(state)
        self.starts.load(state)
        self.obs = ck["obs"].numpy()
        self.iteration, self.samples, self.wall = ck["iteration"], ck["samples"], ck["wall"]
        self.episode_return = ck["episode_return"].numpy().copy()
        self.episode_length = ck["episode_length"].numpy().copy()
        self.lineage = ck.get("lineage", self.lineage)  # runs started before lineage: none recorded
        if self.cfg.demos:
            self.demos = ck["demos"]

    def save(self) -> None:
        save_atomic(self.state(), self.out / "checkpoint.pt")
        save_atomic(expert_payload(self.model, self.cfg, self.sim.obs_size,
                                   {"samples": self.samples, "wall_s": self.wall, "iteration": self.iteration},
                                   self.lineage_now()),
                    self.out / "expert.pt")

    # ----------------------------------------------------------------------------- loop
    def collect(self) -> dict[str, np.ndarray]:
        """One rollout of steps_per_iter steps in every env."""
        t_len = self.cfg.steps_per_iter
        buf = {k: [] for k in ("obs", "actions", "logp", "values", "rewards", "next_values", "terminated", "done")}
        terms_sum: dict[str, float] = {}
        self.model.obs_norm.update(torch.from_numpy(self.obs))
        for _ in range(t_len):
            obs_t = torch.from_numpy(self.obs)
            with torch.no_grad():
                mean, value = self.model(obs_t)
                dist = self.model.distribution(mean)
                action = mean + dist.stddev * torch.randn(mean.shape, generator=self.generator)
                logp = dist.log_prob(action).sum(-1)
            a = action.numpy().astype(np.float64)
            r = self.sim.step(self.sim.reference("qpos", 1)[:, 7:] + self.cfg.action_scale * a)
            done = r.terminated | r.truncated
            # V of the state after the step: where the episode goes on, that state is the next
            # step's observation, whose value the next forward pass gives (filled in below); only
            # the episodes that ended need the critic on their final observation now.
            next_value = np.full(len(done), np.nan, dtype=np.float32)
            if done.any():
                with torch.no_grad():
                    next_value[done] = self.model.value(torch.from_numpy(r.final_obs[done])).numpy()
            if buf["next_values"]:
                previous = buf["next_values"][-1]
                went_on = np.isnan(previous)
                previous[went_on] = value.numpy()[went_on]
            for k, v in zip(buf, (self.obs, action.numpy(), logp.numpy(), value.numpy(), r.reward,
                                  next_value, r.terminated.astype(np.float64), done.astype(np.float64))):
                buf[k].append(v)
            for name, v in r.terms.items():
                terms_sum[name] = terms_sum.get(name, 0.0) + float(v.mean())
            self.episode_return += r.reward
            self.episode_length += 1
            for i in np.flatnonzero(done):
                self.finished.append((float(self.episode_return[i]), int(self.episode_length[i])))
            self.episode_return[done] = 0.0
            self.episode_length[done] = 0
            self.obs = r.obs
        last = buf["next_values"][-1]
        went_on = np.isnan(last)
        if went_on.any():
            with torch.no_grad():
                last[went_on] = self.model.value(torch.from_numpy(self.obs[went_on])).numpy()
        out = {k: np.stack(v) for k, v in buf.items()}
        out["terms"] = {k: v / t_len for k, v in terms_sum.items()}
        return out

    def iterate(self) -> dict[str, float]:
        start = time.perf_counter()
        torch.set_num_threads(1)  # MuJoCo's threads need the cores during rollouts
        roll = self.collect()
        rollout_s = time.perf_counter() - start
        adv, ret = ppo.gae(roll["rewards"], roll["values"], roll["next_values"], roll["terminated"], roll["done"],
                           self.cfg.ppo.gamma, self.cfg.ppo.lam)
        flat = lambda a: torch.as_tensor(a.reshape(-1, *a.shape[2:]), dtype=torch.float32)  # noqa: E731
        batch = {"obs": flat(roll["obs"]), "actions": flat(roll["actions"]), "logp": flat(roll["logp"]),
                 "adv": flat(adv), "returns": flat(ret)}
        torch.set_num_threads(self.cfg.threads)  # the update has the cores to itself
        warmup = self.iteration < self.cfg.critic_warmup
        if self.cfg.critic_warmup and self.iteration in (0, self.cfg.critic_warmup):
            # The critic alone learns at the top of the rate range; the actor then starts at the set rate.
            for group in self.optimizer.param_groups:
                group["lr"] = self.cfg.ppo.lr_range[1] if warmup else self.cfg.ppo.lr
        stats = ppo.update(self.model, self.optimizer, batch, self.cfg.ppo, self.generator, self.demos,
                           train_actor=not warmup)
        stats["lr"] = (self.optimizer.param_groups[0]["lr"] if warmup
                       else ppo.adapt_learning_rate(self.optimizer, stats["approx_kl"], self.cfg.ppo))
        self.iteration += 1
        self.samples += self.cfg.num_envs * self.cfg.steps_per_iter
        self.wall += time.perf_counter() - start
        recent = self.finished[-200:]
        row = {"iteration": self.iteration, "samples": self.samples, "wall_s": round(self.wall, 2),
               "reward": float(roll["rewards"].mean()),
               "episode_return": float(np.mean([r for r, _ in recent])) if recent else float("nan"),
               "episode_length": float(np.mean([n for _, n in recent])) if recent else float("nan"),
               "std": self.model.std().mean().item(), "rollout_s": round(rollout_s, 3),
               "update_s": round(time.perf_counter() - start - rollout_s, 3), **stats,
               **{f"reward_{k}": v for k, v in roll["terms"].items()}}
        self.finished = recent
        return row

    def run(self, *, max_seconds: float | None = None, progress: bool = True) -> dict[str, float]:
        return run_sitting(self, max_seconds=max_seconds, progress=progress,
                           postfix=lambda row: {"reward": f"{row['reward']:.3f}",
                                                "ep_len": f"{row['episode_length']:.0f}"})


def run_sitting(run, *, max_seconds: float | None = None, progress: bool = True, postfix=None) -> dict[str, float]:
    """One sitting of an expert run (``Trainer``, ``pdp.expert.distill.Distiller``): ``iterate``
    until its ``total_samples`` or ``max_seconds``, each row to its log (CSV and TensorBoard),
    a checkpoint every ``checkpoint_every_s`` and at the end, a clean stop on a signal; the
    sitting goes into the run's lineage."""
    log = RunLog(run.out / "log.csv", "samples")
    pbar = None
    if progress:
        from tqdm import tqdm

        pbar = tqdm(total=run.cfg.total_samples, initial=run.samples, unit="samples", unit_scale=True)
    session_start = last_save = time.perf_counter()
    row: dict[str, float] = {}
    stop = StopFlag()
    run._sitting = (run.samples, run.wall)
    try:
        while run.samples < run.cfg.total_samples and not stop.requested:
            row = run.iterate()
            log.add(row)
            if pbar is not None:
                pbar.update(run.cfg.num_envs * run.cfg.steps_per_iter)
                if postfix is not None:
                    pbar.set_postfix(**postfix(row))
            if time.perf_counter() - last_save > run.cfg.checkpoint_every_s:
                run.save()
                last_save = time.perf_counter()
            if max_seconds is not None and time.perf_counter() - session_start > max_seconds:
                break
    finally:
        stop.restore()
        run.lineage, run._sitting = run.lineage_now(), None
        run.save()
        log.close()
        if pbar is not None:
            pbar.close()
        run.sim.close()
    return row


def warm_start(model: ppo.ActorCritic, path: str | Path) -> None:
    """Start from another expert's weights. Observation features the source lacks (appended at
    the end, e.g. the push flag) get zero input weights and unit statistics, so the warm-started
    policy acts exactly like the source until training changes it."""
    src = load_checkpoint(expert_file(path), expect=EXPERT_FORMAT)["model"]
    own = model.state_dict()
    for key, value in own.items():
        if key not in src:
            continue
        s = src[key]
        if s.shape == value.shape:
            value.copy_(s)
        elif s.ndim == value.ndim and s.shape[1:] == value.shape[1:] and s.shape[0] < value.shape[0]:
            value[: s.shape[0]] = s  # normalizer statistics of the shared features
        elif s.ndim == 2 and s.shape[0] == value.shape[0] and s.shape[1] < value.shape[1]:
            value.zero_()
            value[:, : s.shape[1]] = s  # first layers: shared input columns
        else:
            raise ValueError(f"{path}: cannot warm-start {key} of shape {tuple(value.shape)} from {tuple(s.shape)}")
    model.load_state_dict(own)


def to_torch(tree):
    """A nested dict of arrays as tensors (what a checkpoint holds)."""
    if isinstance(tree, dict):
        return {k: to_torch(v) for k, v in tree.items()}
    if isinstance(tree, np.ndarray):
        return torch.from_numpy(tree.copy())
    return tree


def to_numpy(tree):
    """``to_torch``'s tree back as arrays."""
    if isinstance(tree, dict):
        return {k: to_numpy(v) for k, v in tree.items()}
    if isinstance(tree, torch.Tensor):
        return tree.numpy()
    return tree
