"""Many tracking environments stepped together, across threads (mj_step releases the GIL).

The action of each env is the policy's output ``a`` (28,); the PD targets are the next
reference pose plus ``action_scale * a`` (a residual around the reference: the policy starts
out tracking, so learning takes minutes, not hours).
"""

from __future__ import annotations

import dataclasses
import json
from concurrent.futures import ThreadPoolExecutor

import numpy as np

from pdp.character import TOTAL_MASS
from pdp.expert import task
from pdp.expert.reference import ReferenceTable
from pdp.motion.rotations import quat_mul, quat_to_mat
from pdp.sim.env import GRAVITY, EnvConfig, HumanoidEnv


@dataclasses.dataclass(frozen=True)
class PushConfig:
    """Random horizontal pelvis pushes during episodes (the perturbation expert)."""

    enabled: bool = False
    fraction: tuple[float, float] = (0.075, 0.15)
    """Push magnitude range, fraction of body weight."""
    duration: tuple[float, float] = (0.2, 0.4)
    """Push duration range (s)."""
    interval: tuple[float, float] = (1.5, 3.5)
    """Seconds between pushes."""


@dataclasses.dataclass(frozen=True)
class TaskConfig:
    action_scale: float = 0.5
    """PD target = reference + action_scale * action (rad)."""
    horizon_s: float = 10.0
    """Episode length for cyclic clips (s); one-shot clips end with the clip."""
    terminate_distance: float = 0.5
    """End an episode when a body is this far (m) from its reference (see ``terminate_on``)."""
    terminate_on: str = "max"
    """"max": when any body is that far; "mean": when the bodies are that far on average (the
    evaluation's success criterion), which lets a hard motion's training run past the moment
    where a limb slips off the reference and learn to catch it up."""
    heading: str = "forward"
    """The character frame of the observation and the end-effector reward (``task.HEADINGS``):
    "forward" (the pelvis x axis, what the shipped experts use) or "twist", which stays defined
    when the pelvis pitches through 90 deg (the getups, rolls, spin's airborne turn)."""
    rewards: task.RewardWeights = task.RewardWeights()
    push: PushConfig = PushConfig()
    entry_clips: tuple[str, ...] = ()
    """Clips whose poses start ``entry_fraction`` of the episodes: the character, in a pose of
    one of them (any frame, with its velocities), enters this expert's motion, as a text policy
    does when the prompt changes; a one-shot clip's reference then starts at its beginning."""
    entry_fraction: float = 0.0
    entry_anchor_s: float = 0.0
    """For this long after an episode enters its motion from another clip's pose, the
    reference's pelvis is moved (in x and y) under the character's at every step; then it stays
    where it got to. The expert is asked for the motion's poses and speed, not to catch up with
    a reference that runs off (a 3.2 m/s run entered from a 1.2 m/s walk)."""

    focus_fraction: float = 0.0
    """Fraction of the random resets that start shortly before a frame where recent training
    episodes failed, drawn in proportion to those failures (``FailureFocus``), instead of at a
    uniform random frame: practice goes where the expert still falls (dance_b's second hop),
    not to the stretches it already follows. Only terminations count, so an env that never
    terminates (evaluation, collection, the sandbox) starts uniformly. 0: off."""
    focus_lead_s: float = 1.0
    """Such a start lies uniformly up to this long before its counted frame."""
    focus_on: str = "failure"
    """The frame a failed episode counts at: "failure", the frame where it lost the reference
    (practice leads up to the hard stretch), or "start", the frame it started from. Some starts
    fail however the expert got there before: dance_b's expert follows its second hop from
    every other start but falls from those at 1.03-1.20 s, a pose and speed (turning +0.84
    rad/s) unlike its own on the way there (-0.8 to -1.7 rad/s), and these starts end within
    0.75 s, so practice from them is about 0.8 % of the samples unless they are drawn again.
    (3.4 M samples of it did not cure those: PPO found next to no successful episode there.)"""
    blend_starts: float = 0.0
    """Fraction of the focused starts (``focus_fraction``) that begin between the reference's
    state at their frame and a state the expert itself reached there in an earlier training
    episode (``VisitedStates``), at a uniform random weight: stepping stones from the states the
    expert handles to the reference's own, which it may not (dance_b's expert follows its second
    hop from its own state at 1.10 s, and from halfway to the reference's, but not from the
    reference's, whose pelvis is rolled 15 deg the other way). 0: off."""

    def without_training_starts(self) -> TaskConfig:
        """This task with the training's own choice of starts switched off (entries from other
        clips' poses, the failure focus, blended starts): for whoever drives an expert and picks
        its starts itself (evaluation, collection, the sandbox), and so that no rollout records
        visited states it will never blend from."""
        return dataclasses.replace(self, entry_clips=(), entry_fraction=0.0, focus_fraction=0.0, blend_starts=0.0)

    def __post_init__(self) -> None:
        if not 0 <= self.focus_fraction <= 1:
            raise ValueError(f"focus_fraction must be in [0, 1], got {self.focus_fraction}")
        if not self.focus_lead_s >= 0:
            raise ValueError(f"focus_lead_s must be >= 0, got {self.focus_lead_s}")
        if not 0 <= self.blend_starts <= 1:
            raise ValueError(f"blend_starts must be in [0, 1], got {self.blend_starts}")
        if self.blend_starts > 0 and self.focus_fraction == 0:
            raise ValueError("blend_starts > 0 blends the focused starts: set focus_fraction too")
        if self.focus_on not in ("failure", "start"):
            raise ValueError(f"focus_on must be 'failure' or 'start', got {self.focus_on!r}")
        if self.terminate_on not in ("max", "mean"):
            raise ValueError(f"terminate_on must be 'max' or 'mean', got {self.terminate_on!r}")
        if self.heading not in task.HEADINGS:
            raise ValueError(f"heading must be one of {sorted(task.HEADINGS)}, got {self.heading!r}")
        if not 0 <= self.entry_fraction <= 1:
            raise ValueError(f"entry_fraction must be in [0, 1], got {self.entry_fraction}")
        if self.entry_anchor_s < 0:
            raise ValueError(f"entry_anchor_s must be >= 0, got {self.entry_anchor_s}")
        if self.entry_fraction > 0 and not self.entry_clips:
            raise ValueError("entry_fraction > 0 needs entry_clips to take the start poses from")


ENTRY_STEPS = 8
"""Episodes entering a one-shot clip start its reference within its first 8 steps."""


def yaw_angle(quat: np.ndarray) -> float:
    """Heading (rad about z) of a wxyz quaternion."""
    m = quat_to_mat(quat)
    return float(np.arctan2(m[1, 0], m[0, 0]))


def start_from_pose(env: HumanoidEnv, qpos: np.ndarray, qvel: np.ndarray) -> None:
    """Put the character in the pose ``qpos``/``qvel`` (another clip's), moved over the pelvis
    the env stands at now and turned to face its way; the height is the pose's own."""
    import mujoco

    d = env.data
    dyaw = yaw_angle(d.qpos[3:7]) - yaw_angle(qpos[3:7])
    qz = np.array([np.cos(dyaw / 2), 0.0, 0.0, np.sin(dyaw / 2)])
    q, v = qpos.copy(), qvel.copy()
    q[:2] = d.qpos[:2]
    q[3:7] = quat_mul(qz, qpos[3:7])
    v[:3] = quat_to_mat(qz) @ qvel[:3]  # world linear velocity; the angular part is in the body frame
    d.qpos[:], d.qvel[:] = q, v
    mujoco.mj_forward(env.model, d)


def enter_from(env: HumanoidEnv, sources: list[ReferenceTable], rng: np.random.Generator) -> None:
    """``start_from_pose`` with a random frame of a random one of ``sources``."""
    source = sources[int(rng.integers(len(sources)))]
    f = int(rng.integers(len(source.qpos) - 1))
    start_from_pose(env, source.qpos[f], source.qvel[f])


def entry_start(table: ReferenceTable, rng: np.random.Generator) -> int:
    """Where an episode entering ``table``'s clip starts it: a one-shot clip at its beginning
    (within ENTRY_STEPS), a cyclic one anywhere."""
    return int(rng.integers(table.num_starts if table.loop else min(table.num_starts, ENTRY_STEPS)))


class FailureFocus:
    """Where recent training episodes failed (or started from, ``TaskConfig.focus_on``): a count
    per start frame of every clip (a cyclic clip's failure frame taken modulo its cycle, a
    one-shot clip's clipped to its last start), each count decaying by ``DECAY`` per later
    failure, so it holds about the last ``MEMORY`` failures and follows the expert as it
    improves."""

    MEMORY = 2000
    DECAY = 1.0 - 1.0 / MEMORY

    def __init__(self, tables: list[ReferenceTable], lead_steps: int) -> None:
        self.tables, self.lead_steps = tables, lead_steps
        self.offset = np.cumsum([0] + [t.num_starts for t in tables])
        self.counts = np.zeros(self.offset[-1])

    def record(self, clip: np.ndarray, frame: np.ndarray) -> None:
        """Failures of clips ``clip`` (indices) at reference frames ``frame``."""
        n = np.array([self.tables[c].num_starts for c in clip])
        loop = np.array([self.tables[c].loop for c in clip], dtype=bool)
        f = np.where(loop, frame % n, np.minimum(frame, n - 1))
        self.counts *= self.DECAY ** len(f)
        np.add.at(self.counts, self.offset[clip] + f, 1.0)

    def draw(self, c: int, rng: np.random.Generator) -> int | None:
        """A start frame of clip ``c`` up to ``lead_steps`` before a failure drawn in proportion
        to the counts; None while the clip has none."""
        counts = self.counts[self.offset[c]:self.offset[c + 1]]
        total = counts.sum()
        if total <= 0:
            return None
        f = int(rng.choice(len(counts), p=counts / total)) - int(rng.integers(self.lead_steps + 1))
        return f % len(counts) if self.tables[c].loop else max(f, 0)


def blend_state(ref_qpos: np.ndarray, ref_qvel: np.ndarray, qpos: np.ndarray, qvel: np.ndarray,
                w: float) -> tuple[np.ndarray, np.ndarray]:
    """The state a fraction ``w`` of the way from the reference's (``ref_qpos``, ``ref_qvel``) to
    another at the same frame: the pelvis over the reference's (x, y), its height, the joint
    angles and all velocities interpolated, its orientation slerped."""
    from pdp.motion.rotations import quat_slerp

    q = (1.0 - w) * ref_qpos + w * qpos
    q[:2] = ref_qpos[:2]
    q[3:7] = quat_slerp(ref_qpos[None, 3:7], qpos[None, 3:7], np.array([w]))[0]
    return q, (1.0 - w) * ref_qvel + w * qvel


class VisitedStates:
    """The latest state the expert reached at each start frame of every clip, for
    ``TaskConfig.blend_starts``: taken from episodes at least ``MIN_STEPS`` steps after their
    start (so not the reference's own state) while they track (mean body distance under
    ``TRACKING_M``), on a clip's first pass (frames below its number of starts: later cycles
    of a loop are moved by its cycle transform), not entering from another clip's pose."""

    MIN_STEPS = 15
    TRACKING_M = 0.2

    def __init__(self, tables: list[ReferenceTable], nq: int, nv: int) -> None:
        self.offset = np.cumsum([0] + [t.num_starts for t in tables])
        self.num_starts = np.diff(self.offset)
        self.qpos = np.zeros((self.offset[-1], nq))
        self.qvel = np.zeros((self.offset[-1], nv))
        self.seen = np.zeros(self.offset[-1], dtype=bool)

    def record(self, clip, frame, step_count, mean_dist, entering, qpos, qvel) -> None:
        keep = ((step_count >= self.MIN_STEPS) & (frame < self.num_starts[clip]) & (mean_dist < self.TRACKING_M)
                & ~entering)
        k = self.offset[clip[keep]] + frame[keep]
        self.qpos[k], self.qvel[k], self.seen[k] = qpos[keep], qvel[keep], True

    def get(self, c: int, j: int) -> tuple[np.ndarray, np.ndarray] | None:
        k = self.offset[c] + j
        return (self.qpos[k], self.qvel[k]) if self.seen[k] else None

    def state(self) -> dict:
        return {"qpos": self.qpos.copy(), "qvel": self.qvel.copy(), "seen": self.seen.copy()}

    def load(self, state: dict | None) -> None:
        if state is not None:  # states saved before blend starts: none visited
            self.qpos, self.qvel = np.array(state["qpos"]), np.array(state["qvel"])
            self.seen = np.array(state["seen"], dtype=bool)


@dataclasses.dataclass
class StepResult:
    obs: np.ndarray  # (N, D) observation after the step (after resets for envs that ended)
    reward: np.ndarray  # (N,)
    terminated: np.ndarray  # (N,) bool: failed (no bootstrap)
    truncated: np.ndarray  # (N,) bool: time limit (bootstrap from final_obs)
    final_obs: np.ndarray  # (N, D) observation before the reset (valid where done)
    terms: dict[str, np.ndarray]
    body_pos: np.ndarray  # (N, 15, 3) bodies after the step, before any reset
    ref_body_pos: np.ndarray  # (N, 15, 3) their reference


class VecTrackingEnv:
    """N environments tracking reference clips, with reference state initialization."""

    def __init__(self, tables: list[ReferenceTable], num_envs: int, *, config: TaskConfig = TaskConfig(),
                 env_config: EnvConfig | None = None, threads: int = 2, seed: int = 0,
                 entry_tables: list[ReferenceTable] | None = None) -> None:
        """``entry_tables``: the poses that ``config.entry_fraction`` of the random resets start
        from (the reference tables of ``config.entry_clips``)."""
        self.tables = tables
        self.entry_tables = entry_tables or []
        if config.entry_fraction > 0 and not self.entry_tables:
            raise ValueError("config.entry_fraction > 0: pass entry_tables (the poses to start from)")
        self.config = config
        self.envs = [HumanoidEnv(env_config) for _ in range(num_envs)]
        self.dt = self.envs[0].config.control_dt
        for t in tables:
            if abs(t.dt - self.dt) > 1e-9:
                raise ValueError(f"reference {t.name} is sampled every {t.dt} s, the env steps {self.dt} s")
        self.n = num_envs
        self.observe_after_step = True  # False: step() leaves the observations to the caller (obs None)
        self.rng = np.random.default_rng(seed)
        self.clip = np.zeros(num_envs, dtype=int)
        self.start = np.zeros(num_envs, dtype=int)
        self.step_count = np.zeros(num_envs, dtype=int)
        self.push_flag = np.zeros(num_envs)
        self.next_push = np.full(num_envs, np.inf)
        self.prev_com = np.zeros((num_envs, 3))
        self.entering = np.zeros(num_envs, dtype=bool)  # started in another clip's pose
        self.anchor = np.zeros((num_envs, 2))  # x, y added to the reference (entry_anchor_s)
        # All tables end to end, so a batch of reference frames is one fancy index.
        self._offset = np.cumsum([0] + [len(t.qpos) for t in tables[:-1]])
        self._cat = {f: np.concatenate([getattr(t, f) for t in tables])
                     for f in ("qpos", "qvel", "body_pos", "body_quat", "com_vel", "phase")}
        self._max_steps = [t.max_steps for t in tables]
        self.focus = FailureFocus(tables, round(config.focus_lead_s / self.dt))
        model = self.envs[0].model
        self.visited = VisitedStates(tables, model.nq, model.nv)
        self._weights = np.array([t.num_starts for t in tables], dtype=float)
        self._weights /= self._weights.sum()
        self._pool = ThreadPoolExecutor(threads) if threads > 1 else None
        self._chunks = np.array_split(np.arange(num_envs), max(1, threads))
        self.reset(np.ones(num_envs, dtype=bool))

    @property
    def obs_size(self) -> int:
        return task.observation_size(len(task.LOOKAHEAD), self.config.push.enabled)

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown()

    # ----------------------------------------------------------------------------- resets
    def reset(self, mask: np.ndarray, *, clip: np.ndarray | None = None, start: np.ndarray | None = None) -> None:
        """Restart the envs in ``mask`` at random (or given) clips and start frames."""
        for i in np.flatnonzero(mask):
            c = int(self.rng.choice(len(self.tables), p=self._weights)) if clip is None else int(clip[i])
            table = self.tables[c]
            enter = start is None and self.config.entry_fraction > 0 and self.rng.uniform() < self.config.entry_fraction
            focused = False
            if start is not None:
                j = int(start[i])
            elif enter:
                j = entry_start(table, self.rng)
            else:
                j, focused = self._draw_start(c)
            self.clip[i], self.start[i], self.step_count[i] = c, j, 0
            q, v = table.qpos[j], table.qvel[j]
            if focused and self.config.blend_starts > 0 and self.rng.uniform() < self.config.blend_starts:
                visited = self.visited.get(c, j)
                if visited is not None:
                    q, v = blend_state(q, v, *visited, self.rng.uniform())
            self.envs[i].reset_to(q, v)
            self.entering[i], self.anchor[i] = False, 0.0
            if enter:
                self.enter(i, self.entry_tables, self.rng)
            self.prev_com[i] = self.envs[i].com()
            self.push_flag[i] = 0.0
            self.next_push[i] = self._draw_push_time() if self.config.push.enabled else np.inf

    def _draw_start(self, c: int) -> tuple[int, bool]:
        """A random start frame of clip ``c``: before a recent failure (``focus_fraction`` of
        the time, once there are failures) or uniform; and whether it is the former."""
        if self.config.focus_fraction > 0 and self.rng.uniform() < self.config.focus_fraction:
            j = self.focus.draw(c, self.rng)
            if j is not None:
                return j, True
        return int(self.rng.integers(self.tables[c].num_starts)), False

    def enter(self, i: int, sources: list[ReferenceTable], rng: np.random.Generator) -> None:
        """Env ``i`` (just reset) enters its motion from a random pose of ``sources``."""
        enter_from(self.envs[i], sources, rng)
        self.entering[i] = True
        self.prev_com[i] = self.envs[i].com()

    def _draw_push_time(self) -> float:
        return float(self.rng.uniform(*self.config.push.interval))

    # ----------------------------------------------------------------------------- state
    def _ref(self, field: str, offset: int = 0) -> np.ndarray:
        """The reference ``field`` of every env at ``offset`` steps from now (moved by the anchor)."""
        value = self._cat[field][self._offset[self.clip] + self.start + self.step_count + offset]  # a fresh array
        if field in ("qpos", "body_pos") and self.config.entry_anchor_s > 0:
            if field == "qpos":
                value[:, :2] += self.anchor
            else:
                value[..., :2] += self.anchor[:, None]
        return value

    def _sim(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        qpos = np.stack([e.data.qpos for e in self.envs])
        qvel = np.stack([e.data.qvel for e in self.envs])
        body = np.stack([e.data.xpos[e.ids.bodies] for e in self.envs])
        return qpos, qvel, body

    def observe(self) -> np.ndarray:
        qpos, qvel, body = self._sim()
        ref_q = np.stack([self._ref("qpos", k) for k in task.LOOKAHEAD], axis=1)
        ref_b = np.stack([self._ref("body_pos", k) for k in task.LOOKAHEAD], axis=1)
        phase = self._ref("phase")
        flag = self.push_flag if self.config.push.enabled else None
        return task.observation(qpos, qvel, body, ref_q, ref_b, phase, flag, self.config.heading)

    # ----------------------------------------------------------------------------- step
    def _step_chunk(self, idx: np.ndarray, targets: np.ndarray) -> None:
        for i in idx:
            self.envs[i].step(targets[i])

    def _apply_pushes(self) -> None:
        cfg = self.config.push
        t = self.step_count * self.dt
        for i in np.flatnonzero(t >= self.next_push):
            env = self.envs[i]
            angle = self.rng.uniform(-np.pi, np.pi)
            frac = self.rng.uniform(*cfg.fraction)
            dur = self.rng.uniform(*cfg.duration)
            env.push(frac * TOTAL_MASS * GRAVITY * np.array([np.cos(angle), np.sin(angle)]), dur)
            self.next_push[i] = t[i] + dur + self._draw_push_time()

    def step(self, actions: np.ndarray) -> StepResult:
        actions = np.asarray(actions, dtype=np.float64)
        targets = self._ref("qpos", 1)[:, 7:] + self.config.action_scale * actions
        if self.config.push.enabled:
            self._apply_pushes()
        if self._pool is None:
            self._step_chunk(np.arange(self.n), targets)
        else:
            list(self._pool.map(lambda idx: self._step_chunk(idx, targets), self._chunks))
        self.step_count += 1
        pushing = np.array([e.pushing for e in self.envs])
        self.push_flag = np.where(pushing, 1.0, self.push_flag * task.PUSH_DECAY)
        qpos, qvel, body = self._sim()
        anchoring = self.entering & (self.step_count <= round(self.config.entry_anchor_s / self.dt))
        if anchoring.any():
            self.anchor[anchoring] += (qpos[:, :2] - self._ref("qpos")[:, :2])[anchoring]
        com = np.stack([e.data.subtree_com[e.ids.root] for e in self.envs])
        com_vel = (com - self.prev_com) / self.dt
        self.prev_com = com
        reward, terms = task.tracking_reward(self.config.rewards, qpos, qvel, body, com_vel, self._ref("qpos"),
                                             self._ref("qvel"), self._ref("body_pos"), self._ref("com_vel"),
                                             self.config.heading)
        ref_body = self._ref("body_pos")
        mean_dist, max_dist = task.body_distance(body, ref_body)
        terminated = (max_dist if self.config.terminate_on == "max" else mean_dist) > self.config.terminate_distance
        if self.config.blend_starts > 0:
            self.visited.record(self.clip, self.start + self.step_count, self.step_count, mean_dist, self.entering,
                                qpos, qvel)
        if self.config.focus_fraction > 0 and terminated.any():
            at = self.start if self.config.focus_on == "start" else self.start + self.step_count
            self.focus.record(self.clip[terminated], at[terminated])
        limit = np.array([self._max_steps[c][j] for c, j in zip(self.clip, self.start)])
        truncated = ~terminated & (self.step_count >= limit)
        done = terminated | truncated
        final_obs = self.observe() if self.observe_after_step else None
        if done.any():
            self.reset(done)
            obs = self.observe() if self.observe_after_step else None
        else:
            obs = final_obs
        return StepResult(obs, reward, terminated, truncated, final_obs, terms, body, ref_body)

    # ----------------------------------------------------------------------------- snapshot
    def get_state(self) -> dict:
        """Everything needed to continue these envs exactly (for --resume)."""
        envs = [{"qpos": e.data.qpos.copy(), "qvel": e.data.qvel.copy(), "act": e.data.act.copy(),
                 "ctrl": e.data.ctrl.copy(), "warm": e.data.qacc_warmstart.copy(), "time": float(e.data.time),
                 "push_force": e._push_force.copy(), "push_left": int(e._push_left)} for e in self.envs]
        return {
            "envs": {k: np.stack([np.asarray(s[k]) for s in envs]) for k in envs[0]},
            "clip": self.clip.copy(), "start": self.start.copy(), "step_count": self.step_count.copy(),
            "push_flag": self.push_flag.copy(), "next_push": self.next_push.copy(), "prev_com": self.prev_com.copy(),
            "entering": self.entering.copy(), "anchor": self.anchor.copy(),
            "focus": self.focus.counts.copy(), "rng": json.dumps(self.rng.bit_generator.state),
            "visited": self.visited.state(),
        }

    def set_state(self, state: dict) -> None:
        import mujoco

        for i, e in enumerate(self.envs):
            s = {k: np.asarray(v[i]) for k, v in state["envs"].items()}
            e.data.qpos[:], e.data.qvel[:], e.data.ctrl[:] = s["qpos"], s["qvel"], s["ctrl"]
            if e.data.act.size:
                e.data.act[:] = s["act"]
            e.data.time = float(s["time"])
            e._push_force, e._push_left = s["push_force"].astype(float), int(s["push_left"])
            mujoco.mj_forward(e.model, e.data)
            e.data.qacc_warmstart[:] = s["warm"]
        for k in ("clip", "start", "step_count", "push_flag", "next_push", "prev_com"):
            setattr(self, k, np.array(state[k]))
        # States saved before entry anchors: no env was anchored.
        self.entering = np.array(state.get("entering", np.zeros(self.n, dtype=bool)))
        self.anchor = np.array(state.get("anchor", np.zeros((self.n, 2))))
        self.focus.counts = np.array(state.get("focus", np.zeros_like(self.focus.counts)), dtype=float)
        self.rng.bit_generator.state = json.loads(state["rng"])
        self.visited.load(state.get("visited"))
