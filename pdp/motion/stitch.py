"""Stitched references: long motions that go from clip to clip through short bridges, so a
tracker (and the data it collects) sees the states between motions.

A **motion graph** over library clips (and their mirrors) holds, for each allowed ordered pair
(A, B), the cost of leaving A at each of its frames for B at each of its entry frames: the
distance between the two poses and velocities in each pose's own character frame (heading
frame at the pelvis), so where and which way the clips face does not count. A **sequence**
plays a clip, leaves it at a cheap frame near the planned time, bridges to the next clip's entry
frame, and plays that:

- a bridge cross-fades the two clips over 0.3-1.0 s (longer for costlier pairs, and for a change
  of speed or turn rate that a person makes no faster): the first clip plays on past its exit,
  the next one plays the bridge's length up to its entry, turned and moved so that the two
  pelves meet halfway, and the pose goes from one to the other with a smoothstep weight
  (``crossfade``); the next clip then starts where the bridge ends;
- one-shot clips (kick, punch) are entered near their start and left near their end, into and
  from the cyclic standing motions (walk, run, dances, ...); a getup only starts a sequence;
  crawl only stitches with itself.

The result is a ``MotionClip`` whose ``segments`` label every frame with its clip, whether it is
a bridge, and whose captions it carries (a bridge those of the clip it leads into).
"""

from __future__ import annotations

import dataclasses
import functools

import numpy as np

from pdp.character import BODY_NAMES
from pdp.motion.clip import ClipError, MotionClip, Segment
from pdp.motion.kinematics import ForwardKinematics
from pdp.motion.library import MotionLibrary
from pdp.motion.rotations import quat_slerp, quat_to_mat, rot_from_wxyz, wxyz, yaw, yaw_rotation

FPS = 30.0
FEET = [BODY_NAMES.index("left_ankle"), BODY_NAMES.index("right_ankle")]
"""Frames per second of a stitched sequence (the control rate)."""
BRIDGE_S = (0.3, 1.0)
"""Shortest and longest bridge (s)."""
ENTRY_WINDOW_S = 0.5
"""A one-shot clip is entered within its first 0.5 s and left within its last 0.5 s."""
ONE_SHOT = {"kick", "punch"}
"""Clips played once, between standing motions."""
STARTS_ONLY = {"getup_facedown", "getup_faceup"}
"""Clips that only start a sequence (the character lies on the floor at their start)."""
ALONE = {"crawl"}
"""Clips that stitch only with themselves (on hands and knees)."""


def base_name(name: str) -> str:
    """The library clip a (variant) name plays: ``walk:mirrored`` -> ``walk``."""
    return name.split(":")[0]


def played_once(name: str, clip: MotionClip) -> bool:
    """Whether a sequence plays the clip once, entered near its start and left near its end: the
    one-shot clips and any clip that does not loop (an imported file)."""
    return base_name(name) in ONE_SHOT or not clip.loop


def allowed(a: str, b: str) -> bool:
    """Whether a sequence may go from clip ``a`` to clip ``b`` (variant names allowed)."""
    ba, bb = base_name(a), base_name(b)
    if a == b and ba not in ONE_SHOT:
        return False  # a cyclic clip plays on by itself
    if ba in ALONE or bb in ALONE:
        return ba == bb and ba in ALONE and a != b  # crawl <-> its mirror
    if bb in STARTS_ONLY:
        return False
    if ba in ONE_SHOT and bb in ONE_SHOT:
        return False  # one-shot clips go through a standing motion
    return True


# ----------------------------------------------------------------------------- features
def pose_features(clip: MotionClip, t: np.ndarray) -> np.ndarray:
    """(N, D) the pose and velocity at times ``t`` in each frame's own character frame
    (``state_features`` of the clip's qpos and qvel there)."""
    return state_features(clip.sample_qpos(t), clip.sample_qvel(t))


def state_features(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """(N, D) features of states (qpos ``q``, qvel ``v``: a clip's or a simulated character's) in
    each one's own character frame: hinge angles, pelvis height, pelvis tilt (the up axis in the
    heading frame), pelvis velocity in the heading frame, turn rate and hinge velocities (scaled
    so that a 1 rad error, a 0.1 m height error and a 1 m/s velocity error weigh about alike)."""
    heading = yaw(q[:, 3:7])
    c, s = np.cos(heading), np.sin(heading)
    rot = quat_to_mat(q[:, 3:7])
    up = rot[:, :, 2]  # the pelvis z axis, world
    up_local = np.stack([c * up[:, 0] + s * up[:, 1], -s * up[:, 0] + c * up[:, 1], up[:, 2]], axis=1)
    vel = np.stack([c * v[:, 0] + s * v[:, 1], -s * v[:, 0] + c * v[:, 1], v[:, 2]], axis=1)
    turn = np.einsum("nij,nj->ni", rot, v[:, 3:6])[:, 2]  # world angular velocity about z
    return np.concatenate([q[:, 7:], 10.0 * q[:, 2:3], 2.0 * up_local, 0.5 * vel, 0.3 * turn[:, None],
                           0.05 * v[:, 6:]], axis=1)


@dataclasses.dataclass
class Transition:
    """Leaving clip ``a`` at time ``t_a`` (s) for clip ``b`` at its time ``t_b``."""

    a: str
    b: str
    t_a: float
    t_b: float
    cost: float


class MotionGraph:
    """The transition costs between every allowed ordered pair of ``clips``."""

    def __init__(self, library: MotionLibrary, clips: list[str]) -> None:
        self.library = library
        self.clips = list(clips)
        for name in self.clips:
            library.get(name)  # one clear error for an unknown clip
        self.times = {c: self._frame_times(c) for c in self.clips}
        self.edges = {c: [b for b in self.clips if allowed(c, b)] for c in self.clips}

    def _frame_times(self, name: str) -> np.ndarray:
        clip = self.library.get(name)
        return np.arange(0.0, clip.duration + 1e-9, 1.0 / FPS)

    def cost(self, a: str, b: str) -> np.ndarray:
        """(F_a, F_b) cost of leaving ``a`` at each of its frames for ``b`` at each frame."""
        fa = pose_features(self.library.get(a), self.times[a])
        fb = pose_features(self.library.get(b), self.times[b])
        return np.sqrt(((fa[:, None] - fb[None]) ** 2).mean(-1))

    def entry_times(self, b: str) -> np.ndarray:
        """Where clip ``b`` may be entered: a clip played once within ENTRY_WINDOW_S of its start."""
        t = self.times[b]
        return t[t <= ENTRY_WINDOW_S] if played_once(b, self.library.get(b)) else t

    def best(self, a: str, b: str, exit_times: np.ndarray) -> Transition:
        """The cheapest transition from ``a`` at one of ``exit_times`` into ``b``."""
        fa = pose_features(self.library.get(a), exit_times)
        entries = self.entry_times(b)
        fb = pose_features(self.library.get(b), entries)
        c = np.sqrt(((fa[:, None] - fb[None]) ** 2).mean(-1))
        i, j = np.unravel_index(int(np.argmin(c)), c.shape)
        return Transition(a, b, float(exit_times[i]), float(entries[j]), float(c[i, j]))


# ----------------------------------------------------------------------------- sequences
BRIDGE_ACCELERATION = 3.0
"""m/s^2: the pelvis's horizontal speed changes at most this fast in a bridge (a person stops
from a 3 m/s run in about a second)."""

BRIDGE_TURN_ACCELERATION = 6.0
"""rad/s^2: the pelvis's turn rate changes at most this fast in a bridge."""


def bridge_seconds(cost: float, speed_change: float = 0.0, turn_change: float = 0.0) -> float:
    """A costlier pair of poses gets a longer bridge, and so does a change of speed or turn rate
    that no person makes faster (``BRIDGE_ACCELERATION``, ``BRIDGE_TURN_ACCELERATION``), within
    BRIDGE_S: a 0.43 s bridge from a run into a standing kick asked for 7 m/s^2, and every
    tracker fell there."""
    need = max(BRIDGE_S[0] + 0.5 * cost, abs(speed_change) / BRIDGE_ACCELERATION,
               abs(turn_change) / BRIDGE_TURN_ACCELERATION)
    return float(np.clip(need, *BRIDGE_S))


def _hermite(p0, v0, p1, v1, T: float, s: np.ndarray) -> np.ndarray:
    """Cubic Hermite from p0 (velocity v0) to p1 (v1) over T seconds at fractions s."""
    s = s[:, None]
    h00, h10, h01, h11 = 2 * s**3 - 3 * s**2 + 1, s**3 - 2 * s**2 + s, -2 * s**3 + 3 * s**2, s**3 - s**2
    return h00 * p0 + h10 * T * v0 + h01 * p1 + h11 * T * v1


def _turn_rate(quat: np.ndarray, ang_vel_local: np.ndarray) -> float:
    return float((quat_to_mat(quat[None])[0] @ ang_vel_local)[2])


def bridge(exit_q: np.ndarray, exit_v: np.ndarray, entry_q: np.ndarray, entry_v: np.ndarray,
           seconds: float) -> tuple[np.ndarray, tuple[float, np.ndarray]]:
    """The bridge frames (K, 35) after ``exit_q`` (not included) up to the entry pose (included,
    moved), and where the entry pose goes (its yaw, its pelvis x, y) so that the next clip starts
    where the bridge ends. Velocities are qvel (linear world, angular in the pelvis frame);
    ``entry_v``'s linear part is in the next clip's own placement and is turned with it."""
    k = max(2, int(round(seconds * FPS)))
    T = k / FPS
    s = np.arange(1, k + 1) / k
    y0, w0 = float(yaw(exit_q[3:7])), _turn_rate(exit_q[3:7], exit_v[3:6])
    w1 = _turn_rate(entry_q[3:7], entry_v[3:6])
    y1 = y0 + T * 0.5 * (w0 + w1)  # the turn rate blended linearly over the bridge
    d = y1 - float(yaw(entry_q[3:7]))
    v0 = exit_v[:2]
    v1 = np.array([np.cos(d) * entry_v[0] - np.sin(d) * entry_v[1], np.sin(d) * entry_v[0] + np.cos(d) * entry_v[1]])
    p1 = exit_q[:2] + T * 0.5 * (v0 + v1)
    xy = _hermite(exit_q[:2], v0, p1, v1, T, s)
    yaws = y0 + T * (w0 * s + 0.5 * (w1 - w0) * s**2)
    # The tilt (the pelvis orientation less its yaw) slerped, then the yaw as integrated.
    tilt0 = wxyz(yaw_rotation(yaw(exit_q[3:7])).inv() * rot_from_wxyz(exit_q[3:7]))
    tilt1 = wxyz(yaw_rotation(yaw(entry_q[3:7])).inv() * rot_from_wxyz(entry_q[3:7]))
    tilts = quat_slerp(np.repeat(tilt0[None], k, 0), np.repeat(tilt1[None], k, 0), s)
    quat = wxyz(yaw_rotation(yaws) * rot_from_wxyz(tilts))
    joints = exit_q[7:] + s[:, None] * (entry_q[7:] - exit_q[7:])  # hinge angles are continuous: no wrap
    z = exit_q[2] + s * (entry_q[2] - exit_q[2])
    return np.concatenate([xy, z[:, None], quat, joints], axis=1), (float(y1), p1)


def crossfade(a: MotionClip, t_a: float, placement_a: tuple | None, b: MotionClip, t_b: float,
              seconds: float) -> tuple[np.ndarray, tuple[float, np.ndarray], float]:
    """The bridge frames (K, 35) from leaving ``a`` at ``t_a`` to entering ``b`` at ``t_b``, its last
    frame ``b``'s entry pose; where that entry pose goes (yaw, pelvis x, y); and ``b``'s entry
    time (a cyclic clip entered within the bridge's length of its start is entered a cycle on).

    Both clips play through the bridge, as a motion graph's transitions do: ``a`` on past its
    exit (placed as its frames were, ``placement_a``; a one-shot clip holds its last pose), ``b``
    over the ``seconds`` before its entry (a one-shot clip holds its first pose), turned and
    moved so that the two pelves meet halfway; the pose goes from ``a``'s to ``b``'s with a
    smoothstep weight (joints and pelvis linearly, the pelvis orientation by slerp). Each clip's
    feet step as they do in its own motion, so the bridge walks where a blend of two frozen poses
    would slide its feet over the floor, which no tracker can follow."""
    k = max(2, int(round(seconds * FPS)))
    T = k / FPS
    s = np.arange(1, k + 1) / k
    if b.loop and t_b < T:
        t_b += b.duration  # the same pose a cycle on: the seconds before it are the clip's own

    def clamp(clip: MotionClip, t: np.ndarray) -> np.ndarray:
        return t if clip.loop else np.clip(t, 0.0, clip.duration)

    qa = a.sample_qpos(clamp(a, t_a + s * T))
    a_mid = a.sample_qpos(clamp(a, np.array([t_a + 0.5 * T])))
    if placement_a is not None:
        qa, a_mid = _moved(qa, *placement_a), _moved(a_mid, *placement_a)
    b_mid = b.sample_qpos(clamp(b, np.array([t_b - 0.5 * T])))
    placement_b = (float(yaw(b_mid[0, 3:7])), b_mid[0, :2].copy(), float(yaw(a_mid[0, 3:7])), a_mid[0, :2].copy())
    qb = _moved(b.sample_qpos(clamp(b, t_b - (1.0 - s) * T)), *placement_b)
    w = (3.0 * s**2 - 2.0 * s**3)[:, None]
    quat = quat_slerp(qa[:, 3:7], qb[:, 3:7], w[:, 0])
    out = np.concatenate([(1 - w) * qa[:, :3] + w * qb[:, :3], quat, (1 - w) * qa[:, 7:] + w * qb[:, 7:]], axis=1)
    exit_pose = a.sample_qpos(clamp(a, np.array([t_a])))
    if placement_a is not None:
        exit_pose = _moved(exit_pose, *placement_a)
    out = plant_feet(np.concatenate([exit_pose, out]))[1:]
    return out, (float(yaw(out[-1, 3:7])), out[-1, :2].copy()), float(t_b)


FOOT_CONTACT_M = 0.05
"""A foot whose sole's lowest corner is this close to the floor bears weight."""


def plant_feet(q: np.ndarray) -> np.ndarray:
    """The frames (K, 35) moved in x, y so that the lower foot, while it and the frame before it
    are on the floor (``FOOT_CONTACT_M``), stays where it is: a blend of two clips whose feet are
    at different points of their steps slides the standing foot over the floor (0.9 m/s in the
    median bridge against 0.3 m/s inside clips), which no character can follow."""
    fk = _fk()
    heights = fk.foot_heights(q)
    feet = fk.body_pos(q)[:, FEET, :2]
    steps = np.zeros((len(q), 2))  # the correction each frame adds to the one before
    for i in range(1, len(q)):
        f = int(np.argmin(heights[i]))
        if heights[i, f] < FOOT_CONTACT_M and heights[i - 1, f] < FOOT_CONTACT_M:
            steps[i] = -(feet[i, f] - feet[i - 1, f])
    # Spread each frame's correction over its neighbours (a Hann window of PLANT_SMOOTH frames),
    # the total kept: a foot planted or let go from one frame to the next must not jerk the pelvis.
    width = min(PLANT_SMOOTH, len(q) - 1 + len(q) % 2)  # odd, and no longer than the frames
    kernel = np.hanning(width + 2)[1:-1]
    kernel /= kernel.sum()
    smooth = np.stack([np.convolve(steps[:, k], kernel, mode="same") for k in range(2)], axis=1)
    smooth[1:] += (steps.sum(0) - smooth.sum(0)) / max(1, len(q) - 1)
    smooth[0] = 0.0
    out = q.copy()
    out[:, :2] += np.cumsum(smooth, axis=0)
    return out


PLANT_SMOOTH = 9
"""Frames a foot-planting correction is spread over (0.3 s)."""


@functools.lru_cache(maxsize=1)
def _fk() -> ForwardKinematics:
    return ForwardKinematics()


def _moved(q: np.ndarray, yaw_from: float, xy_from: np.ndarray, yaw_to: float, xy_to: np.ndarray) -> np.ndarray:
    """Frames ``q`` (N, 35) turned about z and moved so that (``xy_from``, ``yaw_from``) lands on
    (``xy_to``, ``yaw_to``)."""
    d = yaw_to - yaw_from
    c, s = np.cos(d), np.sin(d)
    out = q.copy()
    rel = q[:, :2] - xy_from
    out[:, 0] = c * rel[:, 0] - s * rel[:, 1] + xy_to[0]
    out[:, 1] = s * rel[:, 0] + c * rel[:, 1] + xy_to[1]
    out[:, 3:7] = wxyz(yaw_rotation(np.full(len(q), d)) * rot_from_wxyz(q[:, 3:7]))
    return out


@dataclasses.dataclass(frozen=True)
class StitchConfig:
    """How random sequences are made."""

    seconds: float = 30.0
    """Length of the sequence (s); it ends with the clip playing then."""
    segment_s: tuple[float, float] = (2.0, 5.0)
    """How long a cyclic clip plays before the next transition (s), drawn uniformly."""
    search_s: float = 0.5
    """The exit is the cheapest frame within this long of the planned time."""

    def __post_init__(self) -> None:
        if not self.seconds > 0:
            raise ValueError(f"seconds must be positive, got {self.seconds}")
        if not 0 < self.segment_s[0] <= self.segment_s[1]:
            raise ValueError(f"segment_s must be 0 < low <= high, got {self.segment_s}")


def stitch(library: MotionLibrary, plan: list[tuple[str, float]], *, name: str = "sequence",
           search_s: float = 0.5) -> MotionClip:
    """The sequence that plays each (clip, seconds) of ``plan`` in turn, bridged. A one-shot clip
    plays from its entry to its end whatever its seconds; a cyclic clip is left at the cheapest
    frame within ``search_s`` of its planned time. Raises ``ClipError`` for an unknown clip or a
    transition the graph does not allow."""
    if not plan:
        raise ClipError("a sequence needs at least one clip")
    clips = [c for c, _ in plan]
    for a, b in zip(clips, clips[1:]):
        if not allowed(a, b):
            raise ClipError(f"no transition from {a} to {b}: {_why_not(a, b)}")
    graph = MotionGraph(library, list(dict.fromkeys(clips)))
    frames: list[np.ndarray] = []
    segments: list[Segment] = []
    length = 0
    t_in, place = 0.0, None  # the current clip's entry time (its own) and where its entry pose goes
    placement = None  # how the current clip's frames were turned and moved (``_moved``'s last four arguments)
    for k, (c, seconds) in enumerate(plan):
        clip = library.get(c)
        nxt = plan[k + 1][0] if k + 1 < len(plan) else None
        one_shot = played_once(c, clip)
        planned = clip.duration if one_shot else t_in + seconds
        tr = None
        if nxt is not None:
            if one_shot:
                exits = graph.times[c][(graph.times[c] >= clip.duration - ENTRY_WINDOW_S) & (graph.times[c] > t_in)]
                exits = exits if len(exits) else graph.times[c][-1:]  # a clip shorter than two windows
            else:
                exits = np.arange(max(t_in + 1.0 / FPS, planned - search_s), planned + search_s + 1e-9, 1.0 / FPS)
            tr = graph.best(c, nxt, exits)  # features are heading-invariant: a loop's later cycles alike
        t_end = tr.t_a if tr is not None else planned
        q = clip.sample_qpos(np.arange(t_in, t_end + 1e-9, 1.0 / FPS))
        placement = None if place is None else (float(yaw(q[0, 3:7])), q[0, :2].copy(), place[0], place[1])
        if placement is not None:
            q = _moved(q, *placement)
        segments.append(Segment(clip=c, start=length, end=length + len(q), bridge=False, captions=base_name(c)))
        frames.append(q)
        length += len(q)
        if tr is None:
            break
        nxt_clip = library.get(nxt)
        exit_v, entry_q, entry_v = _placed_qvel(clip, t_end, q[-1]), nxt_clip.sample_qpos(tr.t_b), nxt_clip.sample_qvel(tr.t_b)
        seconds = bridge_seconds(tr.cost, np.linalg.norm(entry_v[:2]) - np.linalg.norm(exit_v[:2]),
                                 _turn_rate(entry_q[3:7], entry_v[3:6]) - _turn_rate(q[-1][3:7], exit_v[3:6]))
        t_last = t_in + (len(q) - 1) / FPS  # the clip time of its last frame (t_end, to the frame grid from t_in)
        b, place, t_b = crossfade(clip, t_last, placement, nxt_clip, tr.t_b, seconds)
        # The bridge's last frame is the next clip's entry pose, which the next clip's frames begin with.
        segments.append(Segment(clip=f"{c}->{nxt}", start=length, end=length + len(b) - 1, bridge=True,
                                captions=base_name(nxt)))
        frames.append(b[:-1])
        length += len(b) - 1
        t_in = t_b
    q = np.concatenate(frames)
    return MotionClip(name=name, fps=FPS, root_pos=q[:, :3], root_quat=q[:, 3:7], joints=q[:, 7:], loop=False,
                      source="stitched: " + " -> ".join(clips), segments=tuple(segments))


def _placed_qvel(clip: MotionClip, t: float, placed_q: np.ndarray) -> np.ndarray:
    """The clip's qvel at ``t``, its linear velocity turned as the frame was placed (``placed_q``)."""
    v = clip.sample_qvel(t).copy()
    d = float(yaw(placed_q[3:7]) - yaw(clip.sample_qpos(t)[3:7]))
    v[:2] = [np.cos(d) * v[0] - np.sin(d) * v[1], np.sin(d) * v[0] + np.cos(d) * v[1]]
    return v


def cut(seq: MotionClip, seconds: float) -> MotionClip:
    """The first ``seconds`` of a sequence, its segments cut with it."""
    n = min(seq.num_frames, int(round(seconds * seq.fps)) + 1)
    segments = tuple(dataclasses.replace(s, end=min(s.end, n)) for s in seq.segments if s.start < n)
    return dataclasses.replace(seq, root_pos=seq.root_pos[:n], root_quat=seq.root_quat[:n], joints=seq.joints[:n],
                               segments=segments)


def frame_labels(seq: MotionClip) -> list[Segment]:
    """(T,) the segment of every frame (its clip, whether a bridge, whose captions)."""
    out: list[Segment | None] = [None] * seq.num_frames
    for s in seq.segments:
        out[s.start:s.end] = [s] * (s.end - s.start)
    if any(s is None for s in out):
        raise ClipError(f"{seq.name}: its segments leave frames without a label")
    return out


def _why_not(a: str, b: str) -> str:
    ba, bb = base_name(a), base_name(b)
    if ba in ALONE or bb in ALONE:
        return f"{', '.join(sorted(ALONE))} stitches only with its own mirror"
    if bb in STARTS_ONLY:
        return f"{bb} only starts a sequence (the character lies on the floor there)"
    if ba in ONE_SHOT and bb in ONE_SHOT:
        return "one-shot clips go through a standing motion (walk, run, ...)"
    return f"{a} plays on by itself"


def random_plan(library: MotionLibrary, clips: list[str], config: StitchConfig,
                rng: np.random.Generator) -> list[tuple[str, float]]:
    """A random walk through the allowed transitions of ``clips``: each next clip drawn
    uniformly among those allowed, until the sequence lasts ``config.seconds``."""
    for name in clips:
        library.get(name)
    starts = [c for c in clips if base_name(c) not in ONE_SHOT] or list(clips)
    plan, total = [], 0.0
    current = starts[int(rng.integers(len(starts)))]
    while True:
        clip = library.get(current)
        one_shot = played_once(current, clip)
        seconds = clip.duration if one_shot else float(rng.uniform(*config.segment_s))
        plan.append((current, seconds))
        total += seconds + BRIDGE_S[0]
        if total >= config.seconds:
            break
        options = [c for c in clips if allowed(current, c)]
        if not options:  # nowhere to go (one cyclic clip): it plays on to the end
            if not one_shot:
                plan[-1] = (current, seconds + config.seconds - total + BRIDGE_S[0])
            break
        current = options[int(rng.integers(len(options)))]
    return plan


def random_sequence(library: MotionLibrary, clips: list[str], config: StitchConfig = StitchConfig(), *,
                    seed: int = 0, name: str | None = None) -> MotionClip:
    """A random stitched sequence over ``clips`` (``pdp stitch``), cut to ``config.seconds``."""
    rng = np.random.default_rng(seed)
    seq = stitch(library, random_plan(library, clips, config, rng), name=name or f"sequence_{seed}",
                 search_s=config.search_s)
    return cut(seq, config.seconds)


SEED_STRIDE = 100_000
"""Sequence i of a set with seed S is drawn with seed ``S * SEED_STRIDE + i``."""


def random_sequences(library: MotionLibrary, clips: list[str], count: int, *, seconds: float, seed: int,
                     prefix: str = "seq") -> list[MotionClip]:
    """``count`` random sequences of ``seconds`` over ``clips``, sequence i drawn with seed
    ``seed * SEED_STRIDE + i``: the one scheme of training, collection and evaluation, so a seed
    names one set and sets of different seeds do not share a sequence."""
    config = StitchConfig(seconds=seconds)
    return [random_sequence(library, clips, config, seed=seed * SEED_STRIDE + i, name=f"{prefix}{i}")
            for i in range(count)]


def lead_labels(labels: list[str], lead: int) -> list[str]:
    """``labels`` (one clip name a frame or row, a bridge's the clip it leads into) with the last
    ``lead`` frames of a cyclic motion before a change into another cyclic motion relabelled
    with the next one (``segment_clips``' ``lead_s``); a run never reaches back past the
    change before it."""
    out = list(labels)
    changes = [k for k in range(1, len(labels)) if labels[k] != labels[k - 1]]
    for before, k in zip([0, *changes], changes):
        cyclic_to_cyclic = (base_name(labels[k - 1]) not in ONE_SHOT | STARTS_ONLY
                            and base_name(labels[k]) not in ONE_SHOT)
        if lead > 0 and cyclic_to_cyclic:
            lo = max(before, k - lead)
            out[lo:k] = [labels[k]] * (k - lo)
    return out


def segment_clips(seq: MotionClip, frames: int, lead_s: float = 0.0) -> list[str]:
    """(frames,) the clip each of the first ``frames`` frames stands for (past the end: the
    last frame's): a clip's frames its own, a bridge's the clip it leads into (its captions).
    ``lead_s``: the last seconds of a cyclic clip's segment before a bridge into another cyclic
    clip stand for the clip the bridge leads into too (``lead_labels``). A prompt comes at any
    moment of a walk, while the bridge leaves it at one transition point; labelled so, the data
    shows the walk going on under the new prompt until that point. Not around one-shot clips: a
    kick is done before the next prompt counts, and a kick's prompt lasts just the kick."""
    labels = lead_labels([s.captions for s in frame_labels(seq)], int(round(lead_s * seq.fps)))
    return [labels[min(k, len(labels) - 1)] for k in range(frames)]
