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

from pdp.character import CONTROL_DT
from pdp.checkpoint import CheckpointError
from pdp.eval import metrics
from pdp.eval.metrics import fall_time
from pdp.motion.rotations import yaw
from pdp.policy.controller import load_controller
from pdp.motion.clip import MotionClip
from pdp.sim.reference import ReferenceTable, build_tables, entry_start
from pdp.sim.tracking import TrackingSim

PUSH_DURATION = 0.3


@dataclasses.dataclass
class Trajectory:
    body_pos: np.ndarray  # (T, 15, 3)
    ref_body_pos: np.ndarray  # (T, 15, 3)
    push_step: int | None
    condition: tuple[float, float] | None = None  # (direction from facing (deg), fraction) of an id push
    touchdowns: list[tuple[str, float, float, float]] = dataclasses.field(default_factory=list)
    """Foot landings within TOUCHDOWN_WINDOW_S after the push: (foot, forward, left, seconds
    after the push), in the character frame at the push (origin under the pelvis)."""
    clip: str = ""
    start_s: float = 0.0  # the reference's clip time at the episode's start
    cycle_s: float = 0.0  # a cyclic clip's length (clip times wrap at it), 0 for a one-shot clip

    def clip_time(self, frame: int, dt: float) -> float:
        """The reference's clip time at ``frame`` (frame k is the state after k + 1 steps)."""
        t = self.start_s + (frame + 1) * dt
        return t % self.cycle_s if self.cycle_s > 0 else t

    def first_touchdown(self, foot: str = "left") -> np.ndarray | None:
        """(forward, left) of the first landing of ``foot`` after the push, or None."""
        return next((np.array([x, y]) for f, x, y, _ in self.touchdowns if f == foot), None)


TOUCHDOWN_WINDOW_S = 2.0


class _Touchdowns:
    """Landings of each foot after each env's push, in the character frame at the push."""

    def __init__(self, n: int) -> None:
        self.frames: dict[int, tuple[np.ndarray, np.ndarray, int]] = {}
        self.down = np.zeros((n, 2), dtype=bool)
        self.points: list[list] = [[] for _ in range(n)]

    def start(self, i: int, env, step: int) -> None:
        a = float(yaw(env.data.xquat[env.ids.root]))
        rot = np.array([[np.cos(a), np.sin(a)], [-np.sin(a), np.cos(a)]])
        self.frames[i] = (env.data.xpos[env.ids.root, :2].copy(), rot, step)
        self.down[i] = [any(c.foot == f for c in env.contacts()) for f in ("left", "right")]

    def update(self, sim, step: int, dt: float) -> None:
        for i, (origin, rot, at) in self.frames.items():
            if (step - at) * dt > TOUCHDOWN_WINDOW_S:
                continue
            contacts = sim.envs[i].contacts()
            for k, foot in enumerate(("left", "right")):
                pts = [c.pos[:2] for c in contacts if c.foot == foot]
                if pts and not self.down[i, k]:
                    x, y = rot @ (np.mean(pts, axis=0) - origin)
                    self.points[i].append((foot, float(x), float(y), (step - at) * dt))
                self.down[i, k] = bool(pts)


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


def run_episodes(controller, *, clips: list[str], episodes: int, seconds: float = 10.0, seed: int = 0,
                 action_noise: float = 0.0, push_fraction: float = 0.0, pushes: str | None = None,
                 entry_from: list[str] | None = None, progress: bool = False,
                 every_start: bool = False, references: list[MotionClip] | None = None) -> list[Trajectory]:
    """Roll ``controller`` out in ``episodes`` envs stepped together (MuJoCo on both cores, one
    batched policy forward per step); ``progress`` shows a bar over the control steps.
    ``entry_from``: every episode starts in a pose of one of these clips (a random frame, with
    its velocities), a one-shot clip's reference at its beginning: entering the motion.
    ``every_start``: one episode from every start frame of every clip instead (``episodes`` is
    ignored): the starts an expert cannot recover from, one by one. ``references``: one episode
    along each of these clips from its start instead (stitched sequences; ``clips`` is ignored)."""
    from tqdm import tqdm

    torch.set_num_threads(1)
    if references is not None:
        tables = [ReferenceTable.build(c, CONTROL_DT, horizon_s=seconds) for c in references]
        episodes = len(tables)
    else:
        tables = build_tables(tuple(clips), CONTROL_DT, seconds)
    if every_start:
        episodes = sum(t.num_starts for t in tables)
    cfg = dataclasses.replace(controller.tracking, terminate_distance=np.inf, horizon_s=seconds)
    sim = TrackingSim(tables, episodes, config=cfg, threads=min(2, os.cpu_count() or 1), seed=seed,
                      observe_after_step=False)
    rng = np.random.default_rng(seed + 1)
    if references is not None:
        clip_idx, starts = np.arange(episodes), np.zeros(episodes, dtype=int)
    elif every_start:
        clip_idx = np.concatenate([np.full(t.num_starts, c) for c, t in enumerate(tables)])
        starts = np.concatenate([np.arange(t.num_starts) for t in tables])
    else:
        clip_idx = rng.choice(len(tables), size=episodes, p=sim.clip_weights)
        starts = np.array([rng.integers(tables[c].num_starts) for c in clip_idx])
    if pushes == "id":
        starts[:] = 0  # one gait phase
    if entry_from:
        starts = np.array([entry_start(tables[c], rng) for c in clip_idx])
    sim.reset(np.ones(episodes, dtype=bool), clip=clip_idx, start=starts)
    if entry_from:
        sources = build_tables(tuple(entry_from), CONTROL_DT, 1.0)
        for i in range(episodes):
            sim.enter(i, sources, rng)
        starts = sim.start.copy()  # a cyclic clip is entered at its frame nearest the pose (TrackingSim.enter)
    sim.no_random_pushes()
    controller.reset(episodes, seed)
    limit = sim.episode_limit
    plan = push_plan(pushes or ("random" if push_fraction > 0 else None), episodes, limit, rng, push_fraction)
    scale = controller.action_scale  # rad per unit of action noise
    bodies, refs = [], []
    landings = _Touchdowns(episodes)
    for step in tqdm(range(int(limit.max())), desc=f"{episodes} episodes", unit="step", disable=not progress,
                     leave=False):
        for i in np.flatnonzero(plan.step == step):
            env = sim.envs[i]
            landings.start(i, env, step)
            if plan.angle is not None:
                a = plan.angle[i]
            else:
                a = float(yaw(env.data.xquat[env.ids.root])) + np.radians(plan.relative_deg[i])
            sim.push_towards(i, a, plan.fraction[i], PUSH_DURATION)
        targets = controller.act(sim.state_rows())
        if action_noise > 0:
            # In the experts' action units for every controller (x action_scale = rad on the PD targets).
            targets = targets + scale * rng.normal(0.0, action_noise, size=targets.shape)
        result = sim.step(targets)
        landings.update(sim, step + 1, sim.dt)
        bodies.append(result.body_pos)
        refs.append(result.ref_body_pos)
    sim.close()
    body, ref = np.stack(bodies, 1), np.stack(refs, 1)  # (N, T, 15, 3)
    return [Trajectory(body[i, : limit[i]], ref[i, : limit[i]], int(plan.step[i]) if plan.step[i] >= 0 else None,
                       condition=None if plan.relative_deg is None else (float(plan.relative_deg[i]),
                                                                         float(plan.fraction[i])),
                       touchdowns=landings.points[i], clip=tables[clip_idx[i]].name,
                       start_s=float(starts[i] * sim.dt),
                       cycle_s=tables[clip_idx[i]].duration if tables[clip_idx[i]].loop else 0.0)
            for i in range(episodes)]


def first_touchdowns(trajectories: list[Trajectory], foot: str = "left") -> dict[tuple[float, float], np.ndarray]:
    """Per id push condition, the (forward, left) first landings of ``foot`` after the push (K, 2)."""
    out: dict[tuple[float, float], list] = {}
    for t in trajectories:
        p = t.first_touchdown(foot)
        if t.condition is not None and p is not None:
            out.setdefault(t.condition, []).append(p)
    return {k: np.stack(v) for k, v in out.items()}


def fpc(trajectories: list[Trajectory], truth: dict[tuple[float, float], np.ndarray], foot: str = "left") -> float:
    """Foot placement correctness (mm): the mean over pushed rollouts of the distance from the
    first post-push landing of ``foot`` to the nearest ground-truth landing of the same push
    condition (``truth`` from ``first_touchdowns`` of the ground-truth rollouts)."""
    dist = []
    for cond, points in first_touchdowns(trajectories, foot).items():
        if cond in truth and len(truth[cond]):
            dist += [metrics.foot_placement_correctness(p, truth[cond]) for p in points]
    return 1000.0 * float(np.mean(dist)) if dist else float("nan")


def placement_coverage(touchdowns: dict[tuple[float, float], np.ndarray],
                       truth: dict[tuple[float, float], np.ndarray]) -> float:
    """Foot placement coverage (mm): the mean over the ground-truth landings of each push
    condition of the distance to the nearest of the policy's first post-push landings of the
    same condition (``touchdowns`` as ``first_touchdowns`` gives them); FPC's other direction."""
    dist = []
    for cond, points in truth.items():
        mine = touchdowns.get(cond)
        if mine is not None and len(mine) and len(points):
            dist += [metrics.foot_placement_correctness(p, mine) for p in points]
    return 1000.0 * float(np.mean(dist)) if dist else float("nan")


def survived(t: Trajectory, dt: float = CONTROL_DT) -> bool:
    """No fall in the episode, or none within 6 s after its push (``metrics.push_success``)."""
    fall = fall_time(t.body_pos[:, 0, 2], t.ref_body_pos[:, 0, 2], dt)
    return metrics.push_success(fall, (t.push_step or 0) * dt) if t.push_step is not None else fall is None


def falls_per_condition(trajectories: list[Trajectory], dt: float = CONTROL_DT) -> dict[str, list[int]]:
    """Per id push condition ("direction from facing (deg)/fraction"), [falls, episodes]."""
    out: dict[str, list[int]] = {}
    for t in trajectories:
        if t.condition is not None:
            row = out.setdefault(f"{t.condition[0]:g}/{t.condition[1]:g}", [0, 0])
            row[0] += not survived(t, dt)
            row[1] += 1
    return dict(sorted(out.items()))


def score(trajectories: list[Trajectory], dt: float = CONTROL_DT) -> dict:
    """Tracking metrics (PHC style) and, for pushed episodes, survival (no fall within 6 s)."""
    results = [metrics.tracking_metrics(t.body_pos, t.ref_body_pos) for t in trajectories]
    out = metrics.summarize_tracking(results)
    out["survival_rate"] = float(np.mean([survived(t, dt) for t in trajectories]))
    failures: dict[str, list[tuple[float, float, float]]] = {}
    for t, r in zip(trajectories, results):
        if r.failed:
            at = (t.clip_time(r.fail_frame, dt), t.start_s, (r.fail_frame + 1) * dt)
            failures.setdefault(t.clip, []).append(tuple(round(x, 3) for x in at))
    # Three lists per clip, in the same order (by the clip time where the reference was lost):
    # that time, the clip time the episode started at, and the seconds from its start.
    for key, k in (("failure_clip_times_s", 0), ("failure_start_times_s", 1), ("failure_elapsed_s", 2)):
        out[key] = {c: [f[k] for f in sorted(v)] for c, v in failures.items()}
    out["episode_length_s"] = float(np.mean([r.frames for r in results]) * dt)
    out["episodes"] = len(trajectories)
    return out


def evaluate(path: str | Path, *, episodes: int = 100, seconds: float = 10.0, seed: int = 0,
             action_noise: float = 0.0, push_fraction: float = 0.0, pushes: str | None = None,
             clips: list[str] | None = None, fpc_truth: dict | None = None, progress: bool = False,
             entry_from: list[str] | None = None, every_start: bool = False, entry_anchor_s: float | None = None,
             **predict_kwargs) -> dict:
    """Evaluate an expert or a policy; ``pushes`` "id" / "ood" for the perturbation task;
    ``fpc_truth`` (from ``ground_truth_touchdowns``) adds FPC for id pushes. ``entry_anchor_s``:
    with ``entry_from``, the seconds the reference's pelvis follows the character's after the
    entry (``TrackingConfig.entry_anchor_s``), whatever the controller was trained with."""
    controller = load_controller(path, **predict_kwargs)
    if entry_anchor_s is not None:
        controller.tracking = dataclasses.replace(controller.tracking, entry_anchor_s=entry_anchor_s)
    if controller.uses_prompt:
        raise CheckpointError(f"{path}: a text policy; evaluate it with --task text (and --prompts FILE)")
    references = list(clips or [])  # as asked for (``pdp eval --clips``): names, variants, files
    clips = list(clips or controller.clips)
    traj = run_episodes(controller, clips=clips, episodes=episodes, seconds=seconds, seed=seed,
                        action_noise=action_noise, push_fraction=push_fraction, pushes=pushes, progress=progress,
                        entry_from=entry_from, every_start=every_start)
    out = {**score(traj), "clips": clips, "references": references, "every_start": every_start, "action_noise": action_noise, "seconds": seconds,
           "push_fraction": push_fraction,
           "pushes": pushes, "entry_from": list(entry_from or []), "seed": seed, "checkpoint": str(path)}
    if entry_from:
        out["entry_anchor_s"] = controller.tracking.entry_anchor_s
    if pushes == "id":
        landings = first_touchdowns(traj)
        if fpc_truth is not None:
            out["fpc_mm"] = fpc(traj, fpc_truth)
            out["coverage_mm"] = placement_coverage(landings, fpc_truth)
        out["left_touchdowns"] = {f"{d:g}/{f:g}": v.tolist() for (d, f), v in landings.items()}
        out["falls_per_condition"] = falls_per_condition(traj)
    return out


def ground_truth_touchdowns(expert: str | Path, *, episodes: int, noise: float, seconds: float = 8.0,
                            seed: int = 1000, clips: list[str] | None = None) -> dict[tuple[float, float], np.ndarray]:
    """The ground-truth landing distribution of the id push conditions: the expert's first
    post-push left-foot landings under the collection's action noise (no human push data ships;
    the expert is what the policy imitates)."""
    controller = load_controller(expert)
    traj = run_episodes(controller, clips=list(clips or controller.clips), episodes=episodes, seconds=seconds, seed=seed,
                        action_noise=noise, pushes="id")
    return first_touchdowns(traj)
