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
from pdp.eval.metrics import fall_time
from pdp.expert.checkpoint import CheckpointError, checkpoint_format
from pdp.expert.train import build_tables
from pdp.expert.vecenv import PushConfig, TaskConfig, VecTrackingEnv, entry_start
from pdp.sim.env import GRAVITY

PUSH_DURATION = 0.3
class ExpertActor:
    """A PPO expert acting on its own observation; residual actions."""

    def __init__(self, path: str | Path) -> None:
        from pdp.expert.evaluate import load_expert

        self.model, cfg = load_expert(path)
        # Its task without the training's own starts: whoever drives it chooses the starts.
        self.clips, self.task = list(cfg.clips), cfg.task.without_training_starts()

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
    """A behaviour-cloned policy for a batch of envs behind the Policy contract; its absolute PD
    targets are turned into residuals around the reference. A text policy also takes a prompt
    (``set_prompt``), embedded once per distinct prompt with the checkpoint's text encoder."""

    def __init__(self, path: str | Path, *, snap_prompts: bool = True, **predict_kwargs) -> None:
        from pdp.policy.checkpoint import load_policy

        self.model, ck = load_policy(path)
        self.path = str(path)
        self.task_name = ck["task"]
        meta = ck["dataset_meta"]
        self.clips = list(meta["clips"])
        self.captions = {c: list(meta.get("captions", {}).get(c, [])) for c in self.clips}
        self.task = TaskConfig(push=PushConfig(enabled=True))
        self.predict_kwargs = predict_kwargs
        self.policy = None
        self.uses_prompt = self.task_name == "text"
        self.prompt, self._encoder, self._embeddings = "", None, {}
        self.snap_prompts, self._caption_table = snap_prompts, None
        if self.uses_prompt:
            from pdp.policy.text import caption_pairs

            self.task = TaskConfig()
            self._encoder_info = ck["text_encoder"]
            self.caption_pairs = caption_pairs(self.clips, self.captions)
            self.prompt = self.default_prompt()
            self.prompt_clip, self.taken_as = self.caption_pairs[0]
            """The clip and the text that condition the policy: the training caption nearest to
            the prompt, or with ``snap_prompts`` off the prompt itself."""

    def default_prompt(self) -> str:
        return self.caption_pairs[0][1]

    def _encode(self, prompt: str) -> np.ndarray:
        from pdp.policy.text import check_encoder, text_encoder

        if self._encoder is None:
            self._encoder = text_encoder(self._encoder_info.get("spec", "minilm"))
            check_encoder(self._encoder_info, self._encoder, self.path)
        if prompt not in self._embeddings:
            self._embeddings[prompt] = self._encoder.encode([prompt])[0]
        return self._embeddings[prompt]

    def caption_for(self, prompt: str) -> tuple[str, str]:
        """(clip, caption): the training caption whose text embedding is nearest (cosine) to the
        prompt's. The prompt itself when it is one of them."""
        if self._caption_table is None:
            emb = np.stack([self._encode(t) for _, t in self.caption_pairs])
            self._caption_table = emb / np.linalg.norm(emb, axis=1, keepdims=True)
        e = self._encode(prompt)
        return self.caption_pairs[int(np.argmax(self._caption_table @ (e / max(np.linalg.norm(e), 1e-12))))]

    def set_prompt(self, prompt: str) -> None:
        """Condition on ``prompt`` from the next step on ("" falls back to the first clip's
        caption): with ``snap_prompts`` through its nearest training caption (the policy saw only
        those; a paraphrase's own embedding lies between them, where it was never trained)."""
        self.prompt = prompt or self.default_prompt()
        if self.uses_prompt:
            self.prompt_clip, caption = self.caption_for(self.prompt)
            self.taken_as = caption if self.snap_prompts else self.prompt
            if self.policy is not None:
                self.policy.set_text(self._encode(self.taken_as))

    def reset(self, n: int, seed: int) -> None:
        from pdp.policy.policy import SequencePolicy

        self.policy = SequencePolicy(self.model, seed=seed, **self.predict_kwargs)  # all n envs in one batch
        if self.uses_prompt:
            self.policy.set_text(self._encode(self.taken_as))

    def observe(self, venv: VecTrackingEnv) -> np.ndarray:
        from pdp.data.collect import state_rows
        from pdp.data.observations import observation

        return observation(self.task_name, state_rows(venv))

    def act(self, venv: VecTrackingEnv, obs: np.ndarray | None = None) -> np.ndarray:
        """Residual actions of every env (``obs`` from ``observe``, computed when omitted)."""
        obs = self.observe(venv) if obs is None else obs
        targets = self.policy.act(obs)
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
        r = env.data.xmat[env.ids.root].reshape(3, 3)
        yaw = np.arctan2(r[1, 0], r[0, 0])
        rot = np.array([[np.cos(yaw), np.sin(yaw)], [-np.sin(yaw), np.cos(yaw)]])
        self.frames[i] = (env.data.xpos[env.ids.root, :2].copy(), rot, step)
        self.down[i] = [any(c.foot == f for c in env.contacts()) for f in ("left", "right")]

    def update(self, venv, step: int, dt: float) -> None:
        for i, (origin, rot, at) in self.frames.items():
            if (step - at) * dt > TOUCHDOWN_WINDOW_S:
                continue
            contacts = venv.envs[i].contacts()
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


def run_episodes(actor, *, clips: list[str], episodes: int, seconds: float = 10.0, seed: int = 0,
                 action_noise: float = 0.0, push_fraction: float = 0.0, pushes: str | None = None,
                 entry_from: list[str] | None = None, progress: bool = False,
                 every_start: bool = False) -> list[Trajectory]:
    """Roll ``actor`` out in ``episodes`` envs stepped together (MuJoCo on both cores, one
    batched policy forward per step); ``progress`` shows a bar over the control steps.
    ``entry_from``: every episode starts in a pose of one of these clips (a random frame, with
    its velocities), a one-shot clip's reference at its beginning: entering the motion.
    ``every_start``: one episode from every start frame of every clip instead (``episodes`` is
    ignored): the starts an expert cannot recover from, one by one."""
    from tqdm import tqdm

    torch.set_num_threads(1)
    tables = build_tables(tuple(clips), 1.0 / 30.0, seconds)
    if every_start:
        episodes = sum(t.num_starts for t in tables)
    cfg = dataclasses.replace(actor.task, terminate_distance=np.inf, horizon_s=seconds)
    venv = VecTrackingEnv(tables, episodes, config=cfg, threads=min(2, os.cpu_count() or 1), seed=seed)
    rng = np.random.default_rng(seed + 1)
    if every_start:
        clip_idx = np.concatenate([np.full(t.num_starts, c) for c, t in enumerate(tables)])
        starts = np.concatenate([np.arange(t.num_starts) for t in tables])
    else:
        clip_idx = rng.choice(len(tables), size=episodes, p=venv._weights)
        starts = np.array([rng.integers(tables[c].num_starts) for c in clip_idx])
    if pushes == "id":
        starts[:] = 0  # one gait phase
    if entry_from:
        starts = np.array([entry_start(tables[c], rng) for c in clip_idx])
    venv.reset(np.ones(episodes, dtype=bool), clip=clip_idx, start=starts)
    if entry_from:
        sources = build_tables(tuple(entry_from), 1.0 / 30.0, 1.0)
        for i in range(episodes):
            venv.enter(i, sources, rng)
    venv.next_push[:] = np.inf
    actor.reset(episodes, seed)
    limit = np.array([tables[c].max_steps[j] for c, j in zip(clip_idx, starts)])
    plan = push_plan(pushes or ("random" if push_fraction > 0 else None), episodes, limit, rng, push_fraction)
    bodies, refs = [], []
    landings = _Touchdowns(episodes)
    for step in tqdm(range(int(limit.max())), desc=f"{episodes} episodes", unit="step", disable=not progress,
                     leave=False):
        for i in np.flatnonzero(plan.step == step):
            env = venv.envs[i]
            landings.start(i, env, step)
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
        landings.update(venv, step + 1, venv.dt)
        bodies.append(result.body_pos)
        refs.append(result.ref_body_pos)
    venv.close()
    body, ref = np.stack(bodies, 1), np.stack(refs, 1)  # (N, T, 15, 3)
    return [Trajectory(body[i, : limit[i]], ref[i, : limit[i]], int(plan.step[i]) if plan.step[i] >= 0 else None,
                       condition=None if plan.relative_deg is None else (float(plan.relative_deg[i]),
                                                                         float(plan.fraction[i])),
                       touchdowns=landings.points[i], clip=tables[clip_idx[i]].name,
                       start_s=float(starts[i] * venv.dt),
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


def score(trajectories: list[Trajectory], dt: float = 1.0 / 30.0) -> dict:
    """Tracking metrics (PHC style) and, for pushed episodes, survival (no fall within 6 s)."""
    results = [metrics.tracking_metrics(t.body_pos, t.ref_body_pos) for t in trajectories]
    out = metrics.summarize_tracking(results)
    survived = []
    for t in trajectories:
        fall = fall_time(t.body_pos[:, 0, 2], t.ref_body_pos[:, 0, 2], dt)
        survived.append(metrics.push_success(fall, (t.push_step or 0) * dt) if t.push_step is not None
                        else fall is None)
    out["survival_rate"] = float(np.mean(survived))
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
             entry_from: list[str] | None = None, every_start: bool = False, **predict_kwargs) -> dict:
    """Evaluate an expert or a policy; ``pushes`` "id" / "ood" for the perturbation task;
    ``fpc_truth`` (from ``ground_truth_touchdowns``) adds FPC for id pushes."""
    actor = load_actor(path, **predict_kwargs)
    if getattr(actor, "uses_prompt", False):
        raise CheckpointError(f"{path}: a text policy; evaluate it with --task text (and --prompts FILE)")
    clips = list(clips or actor.clips)
    traj = run_episodes(actor, clips=clips, episodes=episodes, seconds=seconds, seed=seed,
                        action_noise=action_noise, push_fraction=push_fraction, pushes=pushes, progress=progress,
                        entry_from=entry_from, every_start=every_start)
    out = {**score(traj), "clips": clips, "every_start": every_start, "action_noise": action_noise,
           "push_fraction": push_fraction,
           "pushes": pushes, "entry_from": list(entry_from or []), "seed": seed, "checkpoint": str(path)}
    if fpc_truth is not None and pushes == "id":
        out["fpc_mm"] = fpc(traj, fpc_truth)
    if pushes == "id":
        out["left_touchdowns"] = {f"{d:g}/{f:g}": v.tolist() for (d, f), v in first_touchdowns(traj).items()}
    return out


def ground_truth_touchdowns(expert: str | Path, *, episodes: int, noise: float, seconds: float = 8.0,
                            seed: int = 1000, clips: list[str] | None = None) -> dict[tuple[float, float], np.ndarray]:
    """The ground-truth landing distribution of the id push conditions: the expert's first
    post-push left-foot landings under the collection's action noise (no human push data ships;
    the expert is what the policy imitates)."""
    actor = load_actor(expert)
    traj = run_episodes(actor, clips=list(clips or actor.clips), episodes=episodes, seconds=seconds, seed=seed,
                        action_noise=noise, pushes="id")
    return first_touchdowns(traj)
