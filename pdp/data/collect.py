"""Stochastic data collection: roll experts out with action noise, record state and action.

Strategies (the paper's Table of sampling strategies):
    noisy-clean  execute the expert's action plus noise, record the clean action (PDP's);
    clean-clean  execute and record the clean action;
    noisy-noisy  execute and record the noisy action.
Actions are recorded as absolute PD targets (rad), what the behaviour-cloned policy outputs.
Recovery episodes start from the reference with the root moved and turned by a random
offset, so the data also covers getting back onto the motion (the paper's extension of DASS).
Transition episodes (for text-to-motion) start from a pose of another clip of the collection,
put where the expert's reference stands and facing its way: the expert goes from that motion
into its own, which is what a text policy must do when the prompt changes.
"""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path

import numpy as np
import torch

from pdp.data.dataset import LOOKAHEAD, DatasetWriter, Episode
from pdp.expert.evaluate import load_expert
from pdp.expert.train import build_tables
from pdp.expert.vecenv import VecTrackingEnv, entry_start
from pdp.motion.library import MotionLibrary
from pdp.motion.rotations import quat_mul, quat_to_mat

STRATEGIES = ("noisy-clean", "clean-clean", "noisy-noisy")


@dataclasses.dataclass(frozen=True)
class CollectConfig:
    """A collection run."""

    strategy: str = "noisy-clean"
    noise: float = 0.1
    """Gaussian action noise (expert action units; x action_scale 0.5 = 0.05 rad on the PD
    targets, about the paper's 0.12 in normalized action units for our joints' ranges)."""
    episodes: int = 100
    """Episodes in all, split evenly over the experts."""
    episode_seconds: float = 5.0
    recovery_fraction: float = 0.2
    """Share of episodes that start from an offset root."""
    recovery_offset_m: float = 0.2
    recovery_yaw_deg: float = 20.0
    recovery_seconds: float = 2.0
    transition_fraction: float = 0.0
    """Share of episodes that start from a pose of another clip of the collection (text data)."""
    transition_seconds: float = 3.0
    failure_margin_s: float = 1.0
    """Rows this long before a failure are dropped (the expert's actions there are bad)."""
    num_envs: int = 32
    seed: int = 0

    def __post_init__(self) -> None:
        if self.strategy not in STRATEGIES:
            raise ValueError(f"strategy must be one of {', '.join(STRATEGIES)}, got {self.strategy!r}")
        if self.noise < 0:
            raise ValueError(f"noise must be >= 0, got {self.noise}")
        if not 0 <= self.recovery_fraction <= 1:
            raise ValueError(f"recovery_fraction must be in [0, 1], got {self.recovery_fraction}")
        if not 0 <= self.transition_fraction <= 1 - self.recovery_fraction:
            raise ValueError(f"transition_fraction must be in [0, 1 - recovery_fraction], got {self.transition_fraction}")
        if self.episodes < 1 or self.num_envs < 1:
            raise ValueError("episodes and num_envs must be >= 1")


def _offset_root(env, rng, offset_m: float, yaw_deg: float) -> None:
    """Move and turn the whole character about the vertical through its pelvis."""
    d = env.data
    r = offset_m * np.sqrt(rng.uniform())
    a = rng.uniform(-np.pi, np.pi)
    yaw = np.radians(rng.uniform(-yaw_deg, yaw_deg))
    qz = np.array([np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)])
    d.qpos[3:7] = quat_mul(qz, d.qpos[3:7])
    d.qpos[:2] += r * np.array([np.cos(a), np.sin(a)])
    d.qvel[:3] = quat_to_mat(qz) @ d.qvel[:3]  # world linear velocity turns with the body
    import mujoco

    mujoco.mj_forward(env.model, d)


class _Recorder:
    """Per-env buffers of the current episode's rows."""

    def __init__(self, n: int) -> None:
        self.rows: list[list[dict]] = [[] for _ in range(n)]

    def add(self, i: int, row: dict) -> None:
        self.rows[i].append(row)

    def take(self, i: int, keep: int) -> dict[str, np.ndarray] | None:
        rows, self.rows[i] = self.rows[i][:keep], []
        if not rows:
            return None
        return {k: np.stack([r[k] for r in rows]) for k in rows[0]}


def angular_velocity(quat: np.ndarray, prev_quat: np.ndarray, dt: float) -> np.ndarray:
    """(..., 3) world angular velocity (rad/s) taking ``prev_quat`` to ``quat`` in ``dt`` (wxyz)."""
    conj = prev_quat * np.array([1.0, -1.0, -1.0, -1.0])
    d = quat_mul(quat, conj)
    w, v = d[..., :1], d[..., 1:]
    v = np.where(w < 0, -v, v)  # shortest rotation
    s = np.linalg.norm(v, axis=-1, keepdims=True)
    angle = 2.0 * np.arctan2(s, np.abs(w))
    return np.where(s > 1e-12, v / np.maximum(s, 1e-12) * angle, 2.0 * v) / dt


def state_rows(venv: VecTrackingEnv) -> dict[str, np.ndarray]:
    """(N, ...) state fields of every env now (before its next action)."""
    envs = venv.envs
    vel = [e.body_velocity() for e in envs]
    ahead = range(1, LOOKAHEAD + 1)
    return {
        "qpos": np.stack([e.data.qpos for e in envs]), "qvel": np.stack([e.data.qvel for e in envs]),
        "body_pos": np.stack([e.data.xpos[e.ids.bodies] for e in envs]),
        "body_quat": np.stack([e.data.xquat[e.ids.bodies] for e in envs]),
        "body_vel": np.stack([v[0] for v in vel]), "body_angvel": np.stack([v[1] for v in vel]),
        "ref_qpos": np.stack([venv._ref("qpos", k) for k in ahead], axis=1),
        "ref_body_pos": np.stack([venv._ref("body_pos", k) for k in ahead], axis=1),
        "ref_body_quat": np.stack([venv._ref("body_quat", k) for k in ahead], axis=1),
        "push_flag": venv.push_flag.copy(), "phase": venv._ref("phase"),
    }


@torch.no_grad()
def collect_from_expert(expert_path: str | Path, writer: DatasetWriter, cfg: CollectConfig, *, episodes: int,
                        expert_index: int, clip_ids: dict[str, int], seed: int, progress=None,
                        start_poses: list | None = None) -> int:
    """Run ``episodes`` episodes of one expert into ``writer``; returns the rows written.
    ``start_poses``: reference tables whose poses transition episodes start from."""
    model, ecfg = load_expert(expert_path)
    torch.set_num_threads(1)
    task_cfg = dataclasses.replace(ecfg.task.without_training_starts(),  # the collection chooses its starts
                                   terminate_distance=np.inf, horizon_s=cfg.episode_seconds)
    tables = build_tables(ecfg.clips, 1.0 / 30.0, cfg.episode_seconds)
    n = min(cfg.num_envs, episodes)
    venv = VecTrackingEnv(tables, n, config=task_cfg, seed=seed)
    rng = np.random.default_rng(seed + 7)
    scale = ecfg.task.action_scale
    lo, hi = venv.envs[0].model.actuator_ctrlrange.T
    margin = int(round(cfg.failure_margin_s / venv.dt))
    recorder = _Recorder(n)
    started, finished, rows_written = 0, 0, 0
    kind = np.zeros(n, dtype=int)
    limit = np.zeros(n, dtype=int)

    def begin(i: int) -> None:
        nonlocal started
        started += 1
        mask = np.eye(n, dtype=bool)[i]
        venv.reset(mask)
        u = rng.uniform()
        kind[i] = 1 if u < cfg.recovery_fraction else 2 if u < cfg.recovery_fraction + cfg.transition_fraction else 0
        if kind[i] == 2 and not start_poses:
            kind[i] = 0
        if kind[i] == 2:  # a one-shot action is entered from its beginning, as when a prompt asks for it
            venv.reset(mask, clip=venv.clip.copy(), start=np.full(n, entry_start(tables[venv.clip[i]], rng)))
        venv.next_push[i] = np.inf if not ecfg.task.push.enabled else venv.next_push[i]
        base = venv._max_steps[venv.clip[i]][venv.start[i]]
        seconds = {0: np.inf, 1: cfg.recovery_seconds, 2: cfg.transition_seconds}[int(kind[i])]
        limit[i] = min(base, int(round(seconds / venv.dt))) if kind[i] else base
        if kind[i] == 1:
            _offset_root(venv.envs[i], rng, cfg.recovery_offset_m, cfg.recovery_yaw_deg)
        elif kind[i] == 2:
            venv.enter(i, start_poses, rng)
        venv.prev_com[i] = venv.envs[i].com()

    for i in range(n):
        begin(i)
    running = np.ones(n, dtype=bool)
    steps = np.zeros(n, dtype=int)
    obs = venv.observe()
    while running.any():
        clean = model.act(torch.from_numpy(obs)).numpy().astype(np.float64)
        noisy = clean + rng.normal(0.0, cfg.noise, size=clean.shape) if cfg.noise > 0 else clean
        execute = clean if cfg.strategy == "clean-clean" else noisy
        record = noisy if cfg.strategy == "noisy-noisy" else clean
        ref_next = venv._ref("qpos", 1)[:, 7:]
        state = state_rows(venv)
        for i in np.flatnonzero(running):
            row = {k: v[i] for k, v in state.items()}
            row["action"] = np.clip(ref_next[i] + scale * record[i], lo, hi)
            row["executed"] = np.clip(ref_next[i] + scale * execute[i], lo, hi)
            row["clip"] = np.int16(clip_ids[tables[venv.clip[i]].name])
            recorder.add(i, row)
        result = venv.step(execute)
        steps += 1
        mean_d = np.linalg.norm(result.body_pos - result.ref_body_pos, axis=-1).mean(-1)
        failed = running & (mean_d > 0.5)
        ended = running & (failed | (steps >= limit))
        for i in np.flatnonzero(ended):
            keep = len(recorder.rows[i]) - (margin if failed[i] else 0)
            clip_name = tables[venv.clip[i]].name
            data = recorder.take(i, keep)
            if data is not None:
                writer.add(Episode(data, clip=clip_ids[clip_name], kind=int(kind[i]), expert=expert_index))
                rows_written += len(data["action"])
            finished += 1
            if progress is not None:
                progress.update(1)
            if started < episodes:
                begin(i)
                steps[i] = 0
            else:
                running[i] = False
        obs = venv.observe()
    venv.close()
    return rows_written


def collect(experts: list[str | Path], out: str | Path, cfg: CollectConfig, *, progress: bool = True) -> dict:
    """Collect ``cfg.episodes`` episodes from the experts into the dataset at ``out``."""
    lib = MotionLibrary.default()
    clips: list[str] = []
    for path in experts:
        _, ecfg = load_expert(path)
        clips += [c for c in ecfg.clips if c not in clips]
    meta = {"strategy": cfg.strategy, "noise": cfg.noise, "control_dt": 1.0 / 30.0, "clips": clips,
            "captions": {c: lib.captions(c) for c in clips if c in lib},
            "experts": [str(p) for p in experts], "config": dataclasses.asdict(cfg),
            "action": "absolute PD targets (rad), JOINT_NAMES order",
            "state": "qpos/qvel MuJoCo; body_pos/body_vel world m, m/s; body_quat world wxyz"}
    writer = DatasetWriter(out, meta)
    clip_ids = {c: i for i, c in enumerate(writer.meta["clips"])}
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=cfg.episodes, unit="episodes")
    start, rows = time.perf_counter(), 0
    per = np.array_split(np.arange(cfg.episodes), len(experts))
    poses = build_tables(clips, 1.0 / 30.0, cfg.transition_seconds) if cfg.transition_fraction > 0 else None
    for k, (path, share) in enumerate(zip(experts, per)):
        if len(share):
            rows += collect_from_expert(path, writer, cfg, episodes=len(share), expert_index=k, clip_ids=clip_ids,
                                        seed=cfg.seed + 1000 * k + writer.num_episodes, progress=bar,
                                        start_poses=poses)
    if bar is not None:
        bar.close()
    return {"episodes": writer.num_episodes, "rows": writer.rows, "rows_added": rows,
            "seconds": time.perf_counter() - start}
