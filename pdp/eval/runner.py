"""Batched evaluation episodes for any controller: a PPO expert or a behaviour-cloned policy.

Every episode starts at a random clip time (spread over the clips in proportion to their
length) and runs the clip's full length (cyclic clips: ``seconds`` of looping), optionally with
Gaussian action noise and one random horizontal pelvis push. The trajectories are scored by
the pure functions of ``pdp.eval.metrics``.
"""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path

import numpy as np
import torch

from pdp.character import TOTAL_MASS
from pdp.eval import metrics
from pdp.expert.checkpoint import CheckpointError, checkpoint_format
from pdp.expert.train import build_tables
from pdp.expert.vecenv import PushConfig, TaskConfig, VecTrackingEnv
from pdp.sim.env import GRAVITY

PUSH_DURATION = 0.3
FALL_HEIGHT = 0.5


class ExpertActor:
    """A PPO expert acting on its own observation; residual actions."""

    def __init__(self, path: str | Path) -> None:
        from pdp.expert.evaluate import load_expert

        self.model, cfg = load_expert(path)
        self.clips, self.task = list(cfg.clips), cfg.task

    def reset(self, n: int, seed: int) -> None:
        pass

    def observe(self, venv: VecTrackingEnv) -> np.ndarray:
        return venv.observe()

    @torch.no_grad()
    def act(self, venv: VecTrackingEnv, obs: np.ndarray | None = None) -> np.ndarray:
        """Residual actions of every env (``obs`` from ``observe``, computed when omitted)."""
        obs = self.observe(venv) if obs is None else obs
        return self.model.act(torch.from_numpy(obs)).numpy().astype(np.float64)


class PolicyActor:
    """A behaviour-cloned policy per env behind the Policy contract; its absolute PD targets
    are turned into residuals around the reference."""

    def __init__(self, path: str | Path, **predict_kwargs) -> None:
        from pdp.policy.checkpoint import load_policy

        self.model, ck = load_policy(path)
        if ck["task"] == "text":
            raise CheckpointError(f"{path}: a text policy; evaluate it with --task text and --prompts")
        self.task_name = ck["task"]
        self.clips = list(ck["dataset_meta"]["clips"])
        self.task = TaskConfig(push=PushConfig(enabled=True))
        self.predict_kwargs = predict_kwargs
        self.policies: list = []

    def reset(self, n: int, seed: int) -> None:
        from pdp.policy.policy import SequencePolicy

        self.policies = [SequencePolicy(self.model, seed=seed + i, **self.predict_kwargs) for i in range(n)]

    def observe(self, venv: VecTrackingEnv) -> np.ndarray:
        from pdp.data.collect import state_rows
        from pdp.data.observations import observation

        return observation(self.task_name, state_rows(venv))

    def act(self, venv: VecTrackingEnv, obs: np.ndarray | None = None) -> np.ndarray:
        """Residual actions of every env (``obs`` from ``observe``, computed when omitted)."""
        obs = self.observe(venv) if obs is None else obs
        targets = np.stack([p.act(o) for p, o in zip(self.policies, obs)])
        return (targets - venv._ref("qpos", 1)[:, 7:]) / venv.config.action_scale


def load_actor(path: str | Path, **predict_kwargs):
    """The actor for an expert file, a run folder or a policy checkpoint."""
    path = Path(path)
    if path.is_dir():
        path = path / "expert.pt"
    fmt = checkpoint_format(path)
    if fmt == "pdp-expert":
        return ExpertActor(path)
    if fmt == "pdp-policy":
        return PolicyActor(path, **predict_kwargs)
    raise CheckpointError(f"{path}: a {fmt!r} file is neither an expert nor a policy")


@dataclasses.dataclass
class Trajectory:
    body_pos: np.ndarray  # (T, 15, 3)
    ref_body_pos: np.ndarray  # (T, 15, 3)
    push_step: int | None


ID_DIRECTIONS_DEG = (0.0, 90.0, 180.0, 270.0)  # relative to the heading: front, left, back, right
ID_FRACTIONS = (0.075, 0.15)
ID_PUSH_STEP = 30  # 1 s after the clip's start: one gait phase for all in-distribution pushes


@dataclasses.dataclass
class PushPlan:
    """One push per episode: control step, world direction (rad) or None (relative to the
    heading then), fraction of body weight; step -1 for no push."""

    step: np.ndarray
    fraction: np.ndarray
    relative_deg: np.ndarray | None = None  # direction relative to the heading at the push
    angle: np.ndarray | None = None  # world direction


def push_plan(kind: str | None, episodes: int, limit: np.ndarray, rng: np.random.Generator,
              fraction: float = 0.0) -> PushPlan:
    """"id": the training push set (4 directions x 2 magnitudes, one gait phase), cycled over the
    episodes; "ood": time uniform in [0, 2] s, magnitude in [7.5, 15] % of body weight, any
    direction; "random": ``fraction`` at a random time and direction, leaving 6 s to recover."""
    if kind is None:
        return PushPlan(np.full(episodes, -1), np.zeros(episodes))
    if kind == "id":
        cond = np.arange(episodes) % (len(ID_DIRECTIONS_DEG) * len(ID_FRACTIONS))
        return PushPlan(np.full(episodes, ID_PUSH_STEP), np.array(ID_FRACTIONS)[cond // len(ID_DIRECTIONS_DEG)],
                        relative_deg=np.array(ID_DIRECTIONS_DEG)[cond % len(ID_DIRECTIONS_DEG)])
    if kind == "ood":
        return PushPlan(rng.integers(0, 61, episodes), rng.uniform(0.075, 0.15, episodes),
                        angle=rng.uniform(-np.pi, np.pi, episodes))
    if kind == "random":
        earliest = np.minimum(30, limit - 1)
        return PushPlan(rng.integers(earliest, np.maximum(earliest + 1, limit - 180)), np.full(episodes, fraction),
                        angle=rng.uniform(-np.pi, np.pi, episodes))
    raise ValueError(f"pushes must be id, ood or random, got {kind!r}")


def run_episodes(actor, *, clips: list[str], episodes: int, seconds: float = 10.0, seed: int = 0,
                 action_noise: float = 0.0, push_fraction: float = 0.0, pushes: str | None = None) -> list[Trajectory]:
    torch.set_num_threads(1)
    tables = build_tables(tuple(clips), 1.0 / 30.0, seconds)
    cfg = dataclasses.replace(actor.task, terminate_distance=np.inf, horizon_s=seconds)
    venv = VecTrackingEnv(tables, episodes, config=cfg, threads=min(2, os.cpu_count() or 1), seed=seed)
    rng = np.random.default_rng(seed + 1)
    clip_idx = rng.choice(len(tables), size=episodes, p=venv._weights)
    starts = np.array([rng.integers(tables[c].num_starts) for c in clip_idx])
    if pushes == "id":
        starts[:] = 0  # one gait phase
    venv.reset(np.ones(episodes, dtype=bool), clip=clip_idx, start=starts)
    venv.next_push[:] = np.inf
    actor.reset(episodes, seed)
    limit = np.array([tables[c].max_steps[j] for c, j in zip(clip_idx, starts)])
    plan = push_plan(pushes or ("random" if push_fraction > 0 else None), episodes, limit, rng, push_fraction)
    bodies, refs = [], []
    for step in range(int(limit.max())):
        for i in np.flatnonzero(plan.step == step):
            env = venv.envs[i]
            if plan.angle is not None:
                a = plan.angle[i]
            else:
                r = env.data.xmat[env.ids.root].reshape(3, 3)
                a = np.arctan2(r[1, 0], r[0, 0]) + np.radians(plan.relative_deg[i])
            f = plan.fraction[i] * TOTAL_MASS * GRAVITY
            env.push(f * np.array([np.cos(a), np.sin(a)]), PUSH_DURATION)
        action = actor.act(venv)
        if action_noise > 0:
            # In residual units for every actor (x action_scale = rad on the PD targets).
            action = action + rng.normal(0.0, action_noise, size=action.shape)
        result = venv.step(action)
        bodies.append(result.body_pos)
        refs.append(result.ref_body_pos)
    venv.close()
    body, ref = np.stack(bodies, 1), np.stack(refs, 1)  # (N, T, 15, 3)
    return [Trajectory(body[i, : limit[i]], ref[i, : limit[i]], int(plan.step[i]) if plan.step[i] >= 0 else None)
            for i in range(episodes)]


def score(trajectories: list[Trajectory], dt: float = 1.0 / 30.0) -> dict:
    """Tracking metrics (PHC style) and, for pushed episodes, survival (no fall within 6 s)."""
    results = [metrics.tracking_metrics(t.body_pos, t.ref_body_pos) for t in trajectories]
    out = metrics.summarize_tracking(results)
    survived = []
    for t in trajectories:
        low = np.flatnonzero(t.body_pos[:, 0, 2] < FALL_HEIGHT)
        fall = float(low[0] * dt) if len(low) else None
        survived.append(metrics.push_success(fall, (t.push_step or 0) * dt) if t.push_step is not None
                        else fall is None)
    out["survival_rate"] = float(np.mean(survived))
    out["episode_length_s"] = float(np.mean([r.frames for r in results]) * dt)
    out["episodes"] = len(trajectories)
    return out


def evaluate(path: str | Path, *, episodes: int = 100, seconds: float = 10.0, seed: int = 0,
             action_noise: float = 0.0, push_fraction: float = 0.0, pushes: str | None = None,
             clips: list[str] | None = None, **predict_kwargs) -> dict:
    """Evaluate an expert or a policy; ``pushes`` "id" / "ood" for the perturbation task."""
    actor = load_actor(path, **predict_kwargs)
    clips = list(clips or actor.clips)
    traj = run_episodes(actor, clips=clips, episodes=episodes, seconds=seconds, seed=seed,
                        action_noise=action_noise, push_fraction=push_fraction, pushes=pushes)
    return {**score(traj), "clips": clips, "action_noise": action_noise, "push_fraction": push_fraction,
            "pushes": pushes, "seed": seed, "checkpoint": str(path)}
