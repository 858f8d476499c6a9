"""The tracking simulator: N characters following references, stepped together across threads
(mj_step releases the GIL). It is the one rollout engine: training, evaluation, collection and
the sandbox all step their characters through it.

- **References** come from a list of ``ReferenceTable`` (``pdp.sim.reference``): library clips,
  variants, imported files, stitched sequences. ``reference(field, offset)`` reads every env's
  reference ``offset`` steps ahead.
- **Actions** are absolute PD targets (N, 28) rad, whoever computes them: an expert adds its
  residual to the reference (``pdp.expert.controller``), a policy predicts them outright.
- **Starts** are drawn by a start sampler: uniform over the clips' start frames unless training
  passes its curriculum (``pdp.expert.curriculum``); ``reset`` also takes given clips and
  frames, ``reset_to_state`` a given state, ``enter`` a pose of another clip.
- **Pushes**: random ones from ``TrackingConfig.push`` (the perturbation expert's training), or
  ``push`` / ``push_towards`` at the caller's time.
- **Observation**: ``state_rows`` gives what a controller observes (dataset-style rows: state,
  the reference ahead, push flag, phase); ``observe`` the PPO expert's own observation of it.
"""

from __future__ import annotations

import dataclasses
import json
from concurrent.futures import ThreadPoolExecutor
from typing import Protocol

import mujoco
import numpy as np

from pdp.motion.rotations import quat_mul, quat_to_mat, twist_heading, yaw
from pdp.motion.stitch import state_features
from pdp.sim import terms
from pdp.sim.env import EnvConfig, HumanoidEnv
from pdp.sim.reference import ReferenceTable

DEFAULT_ACTION_SCALE = 0.5
"""Rad per action unit of the experts (PD target = reference + scale x action). Action noise is
given in this unit everywhere (collection, evaluation), whoever acts."""

ROW_LOOKAHEAD = 4
"""Reference frames ahead in ``state_rows`` (the dataset stores as many)."""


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

    def __post_init__(self) -> None:
        for name in ("fraction", "duration", "interval"):
            low, high = getattr(self, name)
            if not 0 <= low <= high:
                raise ValueError(f"push {name} must be a range 0 <= low <= high, got {(low, high)}")


def anchored_frames(table: ReferenceTable, after_s: float | None) -> np.ndarray:
    """(F,) the frames of ``table`` whose reference pelvis follows the character's
    (``TrackingConfig.bridge_anchor_s``): its bridges' frames and ``after_s`` seconds after each
    bridge; none when ``after_s`` is None."""
    bridge = table.bridge
    if after_s is None or not bridge.any():
        return np.zeros(len(bridge), dtype=bool)
    out = bridge.copy()
    extra = int(round(after_s / table.dt))
    for end in np.flatnonzero(bridge[:-1] & ~bridge[1:]) + 1:  # the first frame after each bridge
        out[end:end + extra] = True
    return out


@dataclasses.dataclass(frozen=True)
class TrackingConfig:
    """How the characters follow their references: episode length, termination, the character
    frame of the observation, pushes and entry anchoring."""

    horizon_s: float = 10.0
    """Episode length for cyclic clips (s); one-shot clips end with the clip."""
    terminate_distance: float = 0.5
    """End an episode when a body is this far (m) from its reference (see ``terminate_on``)."""
    terminate_on: str = "max"
    """"max": when any body is that far; "mean": when the bodies are that far on average (the
    evaluation's success criterion), which lets a hard motion's training run past the moment
    where a limb slips off the reference and learn to catch it up."""
    heading: str = "forward"
    """The character frame of the observation and the end-effector reward (``terms.HEADINGS``):
    "forward" (the pelvis x axis, what the shipped experts use) or "twist", which stays defined
    when the pelvis pitches through 90 deg (the getups, rolls, spin's airborne turn)."""
    push: PushConfig = PushConfig()
    phase: bool = True
    """Show the reference clip's phase in the observation; off (zeros), the observation is the
    reference ahead alone, as a tracker of any clip or stitched sequence needs."""
    bridge_anchor_s: float | None = None
    """Off (None), or: through every bridge of a stitched sequence and this long after it, the
    reference's pelvis is moved (in x and y) under the character's at every step, as after an
    entry; then it stays where it got to. A transition is then asked for the next motion's poses
    and speed, not for the kinematic blend's path of the pelvis: a bridge from a walk into a
    standing kick brakes in 0.43 s, which no tracker followed."""
    entry_anchor_s: float = 0.0
    """For this long after an episode enters its motion from another clip's pose (``enter``),
    the reference's pelvis is moved (in x and y) under the character's at every step; then it
    stays where it got to. The character is asked for the motion's poses and speed, not to catch
    up with a reference that runs off (a 3.2 m/s run entered from a 1.2 m/s walk)."""
    anchor_always: bool = False
    """At every step of every episode, the reference is moved (in x and y) and turned (about the
    vertical) so that its pelvis stands under the character's and faces its way. For labelling a
    policy that sees no reference (``pdp collect --actor`` of a text policy): it walks and turns
    its own way, and the expert is asked for the motion where the character stands, not to walk
    back to where the reference went."""

    def __post_init__(self) -> None:
        if self.terminate_on not in ("max", "mean"):
            raise ValueError(f"terminate_on must be 'max' or 'mean', got {self.terminate_on!r}")
        if self.heading not in terms.HEADINGS:
            raise ValueError(f"heading must be one of {sorted(terms.HEADINGS)}, got {self.heading!r}")
        if self.entry_anchor_s < 0:
            raise ValueError(f"entry_anchor_s must be >= 0, got {self.entry_anchor_s}")
        if self.bridge_anchor_s is not None and self.bridge_anchor_s < 0:
            raise ValueError(f"bridge_anchor_s must be None (off) or >= 0, got {self.bridge_anchor_s}")
        if not self.horizon_s > 0:
            raise ValueError(f"horizon_s must be positive, got {self.horizon_s}")


# ----------------------------------------------------------------------------- start poses
def start_from_pose(env: HumanoidEnv, qpos: np.ndarray, qvel: np.ndarray) -> None:
    """Put the character in the pose ``qpos``/``qvel`` (another clip's), moved over the pelvis
    the env stands at now and turned to face its way; the height is the pose's own."""
    d = env.data
    dyaw = float(yaw(d.qpos[3:7]) - yaw(qpos[3:7]))
    qz = np.array([np.cos(dyaw / 2), 0.0, 0.0, np.sin(dyaw / 2)])
    q, v = qpos.copy(), qvel.copy()
    q[:2] = d.qpos[:2]
    q[3:7] = quat_mul(qz, qpos[3:7])
    v[:3] = quat_to_mat(qz) @ qvel[:3]  # world linear velocity; the angular part is in the body frame
    d.qpos[:], d.qvel[:] = q, v
    mujoco.mj_forward(env.model, d)


EXIT_WINDOW_S = 0.5
"""A one-shot clip (``loop`` False) is entered from within its last 0.5 s, as a stitched
sequence leaves it (``pdp.motion.stitch.ENTRY_WINDOW_S``): a motion follows a kick's end, not
its middle."""


def source_frame(source: ReferenceTable, rng: np.random.Generator) -> int:
    """A random frame of ``source`` to enter another motion from: any frame of a cyclic clip,
    one of the last EXIT_WINDOW_S of a one-shot clip."""
    if source.loop:
        return int(rng.integers(len(source.qpos) - 1))
    end = max(1, int(round(source.duration / source.dt)))
    return int(rng.integers(max(0, end - int(round(EXIT_WINDOW_S / source.dt))), end + 1))


def entry_pose(sources: list[ReferenceTable], rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """The qpos and qvel of a frame (``source_frame``) of a random one of ``sources``."""
    source = sources[int(rng.integers(len(sources)))]
    f = source_frame(source, rng)
    return source.qpos[f], source.qvel[f]


def matched_frame(table: ReferenceTable, qpos: np.ndarray, qvel: np.ndarray, features: np.ndarray | None = None) -> int:
    """The start frame of ``table`` whose pose and velocity are nearest the state ``qpos``,
    ``qvel`` (``pdp.motion.stitch.state_features``, in each one's own heading frame): where a
    cyclic motion entered from that state fits, as a stitched transition picks it.
    ``features``: the table's start frames' features, when the caller keeps them."""
    if features is None:
        features = state_features(table.qpos[: table.num_starts], table.qvel[: table.num_starts])
    here = state_features(qpos[None], qvel[None])
    return int(np.argmin(((features - here) ** 2).sum(1)))


# ----------------------------------------------------------------------------- start samplers
@dataclasses.dataclass
class Start:
    """Where a reset puts an env: a clip and its start frame, and optionally a state other than
    the reference's there (``state``) or a pose of another clip to enter from (``enter``)."""

    clip: int
    frame: int
    state: tuple[np.ndarray, np.ndarray] | None = None
    enter: bool = False


class StartSampler(Protocol):
    """Picks the random starts of the resets that name none. The simulator calls ``draw`` for
    each such reset and ``after_step`` after every step (training curricula learn from it)."""

    def draw(self, sim: TrackingSim, rng: np.random.Generator, clip: int | None = None) -> Start: ...
    """A start (of clip ``clip`` when given)."""

    def after_step(self, sim: TrackingSim, mean_dist: np.ndarray, terminated: np.ndarray) -> None: ...


class UniformStarts:
    """A clip in proportion to its number of start frames, then a uniform start frame."""

    def draw(self, sim: TrackingSim, rng: np.random.Generator, clip: int | None = None) -> Start:
        c = int(rng.choice(len(sim.tables), p=sim.clip_weights)) if clip is None else clip
        return Start(c, int(rng.integers(sim.tables[c].num_starts)))

    def after_step(self, sim: TrackingSim, mean_dist: np.ndarray, terminated: np.ndarray) -> None:
        pass


@dataclasses.dataclass
class StepResult:
    obs: np.ndarray | None  # (N, D) expert observation after the step (after resets of envs that ended)
    reward: np.ndarray | None  # (N,) with reward weights given, else None
    terminated: np.ndarray  # (N,) bool: failed (no bootstrap)
    truncated: np.ndarray  # (N,) bool: time limit (bootstrap from final_obs)
    final_obs: np.ndarray | None  # (N, D) observation before the reset (valid where done)
    terms: dict[str, np.ndarray]
    body_pos: np.ndarray  # (N, 15, 3) bodies after the step, before any reset
    ref_body_pos: np.ndarray  # (N, 15, 3) their reference


class TrackingSim:
    """N characters tracking references, with reference state initialization."""

    def __init__(self, tables: list[ReferenceTable], num_envs: int, *, config: TrackingConfig = TrackingConfig(),
                 rewards: terms.RewardWeights | None = None, starts: StartSampler | None = None,
                 env_config: EnvConfig | None = None, threads: int = 2, seed: int = 0,
                 observe_after_step: bool = True) -> None:
        """``rewards``: compute the tracking reward with these weights at every step (training);
        ``starts``: the sampler of random starts (default uniform); ``observe_after_step``:
        whether ``step`` computes the expert observation (its ``obs``, ``final_obs``)."""
        if not tables:
            raise ValueError("a tracking simulator needs at least one reference")
        self.tables = tables
        self.config = config
        self.rewards = rewards
        self.starts = starts or UniformStarts()
        self.envs = [HumanoidEnv(env_config) for _ in range(num_envs)]
        self.dt = self.envs[0].config.control_dt
        for t in tables:
            if abs(t.dt - self.dt) > 1e-9:
                raise ValueError(f"reference {t.name} is sampled every {t.dt} s, the env steps {self.dt} s")
        self.n = num_envs
        self.observe_after_step = observe_after_step
        self.rng = np.random.default_rng(seed)
        self.clip = np.zeros(num_envs, dtype=int)
        self.start = np.zeros(num_envs, dtype=int)
        self.step_count = np.zeros(num_envs, dtype=int)
        self.push_flag = np.zeros(num_envs)
        self.next_push = np.full(num_envs, np.inf)
        self.prev_com = np.zeros((num_envs, 3))
        self.entering = np.zeros(num_envs, dtype=bool)  # started in another clip's pose
        self.anchor = np.zeros((num_envs, 2))  # x, y added to the reference (entry_anchor_s)
        self.shift = np.zeros(num_envs, dtype=int)  # frames the reference clock was moved by (``retime``)
        self.turn = np.zeros(num_envs)  # rad the reference is turned by about ``pivot`` (``anchor_always``)
        self.pivot = np.zeros((num_envs, 2))
        # All tables end to end, so a batch of reference frames is one fancy index.
        self._offset = np.cumsum([0] + [len(t.qpos) for t in tables[:-1]])
        self._last = self._offset + np.array([len(t.qpos) for t in tables]) - 1  # each table's last frame
        self._cat = {f: np.concatenate([getattr(t, f) for t in tables])
                     for f in ("qpos", "qvel", "body_pos", "body_quat", "com_vel", "phase")}
        self._anchored = np.concatenate([anchored_frames(t, config.bridge_anchor_s) for t in tables])
        self._anchors = config.entry_anchor_s > 0 or config.bridge_anchor_s is not None or config.anchor_always
        weights = np.array([t.num_starts for t in tables], dtype=float)
        self.clip_weights = weights / weights.sum()
        """Each clip's share of the random starts: in proportion to its start frames."""
        self._features: dict[int, np.ndarray] = {}  # per clip: every frame's state_features (``frame_features``)
        self._pool = ThreadPoolExecutor(threads) if threads > 1 else None
        self._chunks = np.array_split(np.arange(num_envs), max(1, threads))
        self.reset(np.ones(num_envs, dtype=bool))

    @property
    def obs_size(self) -> int:
        """Size of the expert observation (``observe``)."""
        return terms.observation_size(len(terms.LOOKAHEAD), self.config.push.enabled)

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown()

    # ----------------------------------------------------------------------------- resets
    def reset(self, mask: np.ndarray, *, clip: np.ndarray | None = None, start: np.ndarray | None = None) -> None:
        """Restart the envs in ``mask``: at the given clips (indices) and start frames, or where
        the start sampler puts them."""
        for i in np.flatnonzero(mask):
            if start is not None:
                c = int(self.rng.choice(len(self.tables), p=self.clip_weights)) if clip is None else int(clip[i])
                s = Start(c, int(start[i]))
            else:
                s = self.starts.draw(self, self.rng, None if clip is None else int(clip[i]))
            table = self.tables[s.clip]
            self.clip[i], self.start[i], self.step_count[i] = s.clip, s.frame, 0
            q, v = s.state if s.state is not None else (table.qpos[s.frame], table.qvel[s.frame])
            self.envs[i].reset_to(q, v)
            self.entering[i], self.anchor[i], self.shift[i] = False, 0.0, 0
            self.turn[i], self.pivot[i] = 0.0, 0.0
            if s.enter:
                self.enter(i, self.starts.entry_tables, self.rng)
            self.prev_com[i] = self.envs[i].com()
            self.push_flag[i] = 0.0
            self.next_push[i] = self._draw_push_time() if self.config.push.enabled else np.inf

    def reset_to_state(self, i: int, qpos: np.ndarray, qvel: np.ndarray) -> None:
        """Put env ``i`` (its reference where it is) in the state ``qpos``, ``qvel``."""
        self.envs[i].reset_to(qpos, qvel)
        self.prev_com[i] = self.envs[i].com()

    def enter(self, i: int, sources: list[ReferenceTable], rng: np.random.Generator) -> None:
        """Env ``i`` (just reset) enters its motion from a pose of ``sources`` (``source_frame``). A cyclic
        motion is entered at its frame nearest that pose (``matched_frame``), as a stitched
        transition enters it; a one-shot one where the reset put it (its beginning)."""
        c = int(self.clip[i])
        table = self.tables[c]
        q, v = entry_pose(sources, rng)
        if table.loop:
            frame = matched_frame(table, q, v, self.frame_features(c)[: table.num_starts])
            self.start[i] = frame
            self.envs[i].reset_to(table.qpos[frame], table.qvel[frame])  # the reference's place and heading
        start_from_pose(self.envs[i], q, v)
        self.entering[i] = True
        self.prev_com[i] = self.envs[i].com()

    def _draw_push_time(self) -> float:
        return float(self.rng.uniform(*self.config.push.interval))

    def no_random_pushes(self) -> None:
        """No random push from now on (until a reset draws new push times): the caller pushes."""
        self.next_push[:] = np.inf

    def max_steps(self, clip: int, start: int) -> int:
        """Steps an episode of clip ``clip`` from frame ``start`` may run."""
        return int(self.tables[clip].max_steps[start])

    @property
    def episode_limit(self) -> np.ndarray:
        """(N,) steps each env's current episode may run from its start."""
        return np.array([self.max_steps(c, j) for c, j in zip(self.clip, self.start)])

    # ----------------------------------------------------------------------------- pushes
    def push(self, i: int, force: np.ndarray, duration: float) -> None:
        """Push env ``i``'s pelvis with the horizontal ``force`` (N, world) for ``duration`` s."""
        self.envs[i].push(force, duration)

    def push_towards(self, i: int, direction_rad: float, fraction: float, duration: float) -> None:
        """Push env ``i`` along the world yaw ``direction_rad`` with ``fraction`` of body weight."""
        self.envs[i].push_fraction(direction_rad, fraction, duration)

    def _apply_pushes(self) -> None:
        cfg = self.config.push
        t = self.step_count * self.dt
        for i in np.flatnonzero(t >= self.next_push):
            angle = self.rng.uniform(-np.pi, np.pi)
            frac = self.rng.uniform(*cfg.fraction)
            dur = self.rng.uniform(*cfg.duration)
            self.push_towards(i, angle, frac, dur)
            self.next_push[i] = t[i] + dur + self._draw_push_time()

    # ----------------------------------------------------------------------------- state
    @property
    def frame(self) -> np.ndarray:
        """(N,) the reference frame each env is at: its start, the steps since, and any ``retime``."""
        return self.start + self.step_count + self.shift

    def _index(self, offset: int = 0) -> np.ndarray:
        """(N,) every env's reference frame ``offset`` steps from now in the tables laid end to end;
        a reference retimed ahead holds its table's last frame."""
        return np.minimum(self._offset[self.clip] + self.frame + offset, self._last[self.clip])

    def retime(self, mask: np.ndarray, ahead: int) -> None:
        """Move the reference clock of the envs in ``mask`` to the frame nearest each character's
        state (``pdp.motion.stitch.state_features``) among the frame before now up to ``ahead``
        frames after it: the reference waits for a character slower than itself and skips ahead
        for a faster one. A character acting on a clock of its own (a text policy, which sees no
        reference) is then labelled by a tracker for the motion where it is, not asked to catch
        up with, or wait for, the reference's time."""
        look = max(ROW_LOOKAHEAD, max(terms.LOOKAHEAD))
        idx = np.flatnonzero(mask)
        here = state_features(np.stack([self.envs[i].data.qpos for i in idx]),
                              np.stack([self.envs[i].data.qvel for i in idx])) if len(idx) else None
        for k, i in enumerate(idx):
            c = int(self.clip[i])
            f = int(self.frame[i])
            lo, hi = max(0, f - 1), min(len(self.tables[c].qpos) - 1 - look, f + ahead)
            if hi >= lo:
                gap = ((self.frame_features(c)[lo:hi + 1] - here[k]) ** 2).sum(1)
                self.shift[i] += lo + int(np.argmin(gap)) - f
        if self.config.anchor_always and len(idx):
            self._follow(np.asarray(mask, dtype=bool))

    def _follow(self, mask: np.ndarray) -> None:
        """``anchor_always``: the reference of the envs in ``mask`` moved and turned so that its
        pelvis now stands under the character's, facing its way (the twist heading)."""
        raw = self._cat["qpos"][self._index()][mask]
        here = np.stack([e.data.qpos[:7] for e in self.envs])[mask]
        self.pivot[mask] = raw[:, :2]
        self.turn[mask] = twist_heading(here[:, 3:7]) - twist_heading(raw[:, 3:7])
        self.anchor[mask] = here[:, :2] - raw[:, :2]

    def _turned(self, field: str, value: np.ndarray) -> np.ndarray:
        """``value`` (a reference ``field``, (N, ...)) turned by each env's ``turn`` about its
        ``pivot``: positions about the pivot, orientations and world velocities with them."""
        c, s = np.cos(self.turn), np.sin(self.turn)
        rot = np.stack([np.stack([c, -s], -1), np.stack([s, c], -1)], -2)  # (N, 2, 2)
        qz = np.stack([np.cos(self.turn / 2), np.zeros(self.n), np.zeros(self.n), np.sin(self.turn / 2)], -1)
        if field == "qpos":
            value[:, :2] = np.einsum("nij,nj->ni", rot, value[:, :2] - self.pivot) + self.pivot
            value[:, 3:7] = quat_mul(qz, value[:, 3:7])
        elif field == "body_pos":
            value[..., :2] = np.einsum("nij,nbj->nbi", rot, value[..., :2] - self.pivot[:, None]) + self.pivot[:, None]
        elif field == "body_quat":
            value[:] = quat_mul(qz[:, None], value)
        elif field == "qvel":  # the free joint's linear velocity is in the world frame, its angular in the body's
            value[:, :2] = np.einsum("nij,nj->ni", rot, value[:, :2])
        elif field == "com_vel":
            value[:, :2] = np.einsum("nij,nj->ni", rot, value[:, :2])
        return value

    def frame_features(self, clip: int) -> np.ndarray:
        """(F, D) ``state_features`` of every frame of table ``clip``, computed once."""
        if clip not in self._features:
            table = self.tables[clip]
            self._features[clip] = state_features(table.qpos, table.qvel)
        return self._features[clip]

    def reference(self, field: str, offset: int = 0) -> np.ndarray:
        """(N, ...) a fresh array: the reference ``field`` (a ``ReferenceTable`` array: qpos,
        qvel, body_pos, body_quat, com_vel, phase) of every env ``offset`` steps from now,
        moved by the entry or bridge anchor (and turned, ``anchor_always``)."""
        value = self._cat[field][self._index(offset)]
        if self.config.anchor_always:
            value = self._turned(field, value)
        if field in ("qpos", "body_pos") and self._anchors:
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

    def state_rows(self) -> dict[str, np.ndarray]:
        """(N, ...) what a controller observes now, before its next action, as dataset rows
        (fields of ``pdp.data.dataset``): qpos, qvel, body positions, orientations, linear and
        angular velocities (world), the reference ROW_LOOKAHEAD steps ahead, push flag, phase."""
        envs = self.envs
        vel = [e.body_velocity() for e in envs]
        ahead = range(1, ROW_LOOKAHEAD + 1)
        return {
            "qpos": np.stack([e.data.qpos for e in envs]), "qvel": np.stack([e.data.qvel for e in envs]),
            "body_pos": np.stack([e.data.xpos[e.ids.bodies] for e in envs]),
            "body_quat": np.stack([e.data.xquat[e.ids.bodies] for e in envs]),
            "body_vel": np.stack([v[0] for v in vel]), "body_angvel": np.stack([v[1] for v in vel]),
            "ref_qpos": np.stack([self.reference("qpos", k) for k in ahead], axis=1),
            "ref_body_pos": np.stack([self.reference("body_pos", k) for k in ahead], axis=1),
            "ref_body_quat": np.stack([self.reference("body_quat", k) for k in ahead], axis=1),
            "push_flag": self.push_flag.copy(), "phase": self.reference("phase"),
        }

    def observe(self) -> np.ndarray:
        """(N, D) the PPO expert's observation (``terms.observation``) now."""
        qpos, qvel, body = self._sim()
        ref_q = np.stack([self.reference("qpos", k) for k in terms.LOOKAHEAD], axis=1)
        ref_b = np.stack([self.reference("body_pos", k) for k in terms.LOOKAHEAD], axis=1)
        flag = self.push_flag if self.config.push.enabled else None
        phase = self.reference("phase") if self.config.phase else None
        return terms.observation(qpos, qvel, body, ref_q, ref_b, phase, flag, self.config.heading)

    # ----------------------------------------------------------------------------- step
    def _step_chunk(self, idx: np.ndarray, targets: np.ndarray) -> None:
        for i in idx:
            self.envs[i].step(targets[i])

    def step(self, targets: np.ndarray) -> StepResult:
        """One control step of every env holding the PD ``targets`` (N, 28) rad; envs whose
        episode ended (terminated or at its limit) are reset."""
        targets = np.asarray(targets, dtype=np.float64)
        if self.config.push.enabled:
            self._apply_pushes()
        if self._pool is None:
            self._step_chunk(np.arange(self.n), targets)
        else:
            list(self._pool.map(lambda idx: self._step_chunk(idx, targets), self._chunks))
        self.step_count += 1
        pushing = np.array([e.pushing for e in self.envs])
        self.push_flag = np.where(pushing, 1.0, self.push_flag * terms.PUSH_DECAY)
        qpos, qvel, body = self._sim()
        anchoring = self.entering & (self.step_count <= round(self.config.entry_anchor_s / self.dt))
        if self.config.bridge_anchor_s is not None:
            anchoring |= self._anchored[self._index()]
        if self.config.anchor_always:
            self._follow(np.ones(self.n, dtype=bool))
        elif anchoring.any():
            self.anchor[anchoring] += (qpos[:, :2] - self.reference("qpos")[:, :2])[anchoring]
        com = np.stack([e.data.subtree_com[e.ids.root] for e in self.envs])
        com_vel = (com - self.prev_com) / self.dt
        self.prev_com = com
        ref_body = self.reference("body_pos")
        reward, reward_terms = None, {}
        if self.rewards is not None:
            reward, reward_terms = terms.tracking_reward(self.rewards, qpos, qvel, body, com_vel,
                                                         self.reference("qpos"), self.reference("qvel"), ref_body,
                                                         self.reference("com_vel"), self.config.heading)
        mean_dist, max_dist = terms.body_distance(body, ref_body)
        terminated = (max_dist if self.config.terminate_on == "max" else mean_dist) > self.config.terminate_distance
        self.starts.after_step(self, mean_dist, terminated)
        truncated = ~terminated & (self.step_count >= self.episode_limit)
        done = terminated | truncated
        final_obs = self.observe() if self.observe_after_step else None
        if done.any():
            self.reset(done)
            obs = self.observe() if self.observe_after_step else None
        else:
            obs = final_obs
        return StepResult(obs, reward, terminated, truncated, final_obs, reward_terms, body, ref_body)

    # ----------------------------------------------------------------------------- snapshot
    def get_state(self) -> dict:
        """Everything needed to continue these envs exactly (for --resume)."""
        envs = [{"qpos": e.data.qpos.copy(), "qvel": e.data.qvel.copy(), "act": e.data.act.copy(),
                 "ctrl": e.data.ctrl.copy(), "warm": e.data.qacc_warmstart.copy(), "time": float(e.data.time),
                 **e.push_state()} for e in self.envs]
        return {
            "envs": {k: np.stack([np.asarray(s[k]) for s in envs]) for k in envs[0]},
            "clip": self.clip.copy(), "start": self.start.copy(), "step_count": self.step_count.copy(),
            "push_flag": self.push_flag.copy(), "next_push": self.next_push.copy(), "prev_com": self.prev_com.copy(),
            "entering": self.entering.copy(), "anchor": self.anchor.copy(), "shift": self.shift.copy(),
            "turn": self.turn.copy(), "pivot": self.pivot.copy(), "rng": json.dumps(self.rng.bit_generator.state),
        }

    def set_state(self, state: dict) -> None:
        for i, e in enumerate(self.envs):
            s = {k: np.asarray(v[i]) for k, v in state["envs"].items()}
            e.data.qpos[:], e.data.qvel[:], e.data.ctrl[:] = s["qpos"], s["qvel"], s["ctrl"]
            if e.data.act.size:
                e.data.act[:] = s["act"]
            e.data.time = float(s["time"])
            e.set_push_state(s)
            mujoco.mj_forward(e.model, e.data)
            e.data.qacc_warmstart[:] = s["warm"]
        for k in ("clip", "start", "step_count", "push_flag", "next_push", "prev_com"):
            setattr(self, k, np.array(state[k]))
        # States saved before entry anchors: no env was anchored.
        self.entering = np.array(state.get("entering", np.zeros(self.n, dtype=bool)))
        self.anchor = np.array(state.get("anchor", np.zeros((self.n, 2))))
        self.shift = np.array(state.get("shift", np.zeros(self.n, dtype=int)))
        self.turn = np.array(state.get("turn", np.zeros(self.n)))
        self.pivot = np.array(state.get("pivot", np.zeros((self.n, 2))))
        self.rng.bit_generator.state = json.loads(state["rng"])
