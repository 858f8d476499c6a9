"""MotionClip: a motion on our character, frame by frame.

Frames are evenly spaced at ``fps``; frame 0 is at t = 0 and the last frame at ``duration``.
A cyclic clip (``loop=True``) is stored as one cycle whose last frame equals the first frame
moved by the cycle's heading change (``cycle_transform``): playing past the end repeats the
cycle from where the last one ended, as DeepMimic does, so a walk keeps walking forward.
"""

from __future__ import annotations

import dataclasses
import functools

import mujoco
import numpy as np
from scipy.spatial.transform import Rotation

from pdp.character import JOINT_NAMES, NUM_JOINTS
from pdp.motion.kinematics import ForwardKinematics
from pdp.motion.loops import close_winding_joints
from pdp.motion.rotations import (
    MIRROR,
    continuous,
    mirror_quat,
    quat_slerp,
    rot_from_wxyz,
    wrap_angle,
    wxyz,
    yaw,
    yaw_rotation,
)

# Hinges that change sign under a left/right mirror: rotations about x and z.
FLOOR_WINDOW_S = 1.5
"""Imported mocap's floor follows its contacts over windows this long (s): longer than any
flight of the library's clips (the jump's 0.6 s), shorter than a floor's drift."""
_MIRROR_SIGN = np.array([-1.0 if n.endswith(("_x", "_z")) else 1.0 for n in JOINT_NAMES])
_MIRROR_PERM = np.array([
    JOINT_NAMES.index(n.replace("left_", "@").replace("right_", "left_").replace("@", "right_"))
    for n in JOINT_NAMES
])


class ClipError(ValueError):
    """A motion file or clip that cannot be used; the message names the file and the problem."""


@dataclasses.dataclass(frozen=True)
class PlanarTransform:
    """A rotation about z by ``yaw`` (rad) then a horizontal translation (metres)."""

    yaw: float = 0.0
    xy: tuple[float, float] = (0.0, 0.0)

    def power(self, k: int) -> PlanarTransform:
        out = PlanarTransform()
        for _ in range(abs(k)):
            out = out.then(self if k > 0 else self.inverse())
        return out

    def then(self, other: PlanarTransform) -> PlanarTransform:
        """The transform that applies ``self`` first, then ``other``."""
        c, s = np.cos(other.yaw), np.sin(other.yaw)
        x, y = self.xy
        return PlanarTransform(self.yaw + other.yaw, (c * x - s * y + other.xy[0], s * x + c * y + other.xy[1]))

    def inverse(self) -> PlanarTransform:
        c, s = np.cos(-self.yaw), np.sin(-self.yaw)
        x, y = self.xy
        return PlanarTransform(-self.yaw, (-(c * x - s * y), -(s * x + c * y)))

    def apply_points(self, p: np.ndarray) -> np.ndarray:
        out = np.array(p, dtype=np.float64)
        out[..., :2] = yaw_rotation(self.yaw).apply(np.atleast_2d(out).reshape(-1, 3))[:, :2].reshape(out[..., :2].shape)
        out[..., 0] += self.xy[0]
        out[..., 1] += self.xy[1]
        return out

    def apply_quat(self, q: np.ndarray) -> np.ndarray:
        return wxyz(yaw_rotation(self.yaw) * rot_from_wxyz(q))

    def apply_vectors(self, v: np.ndarray) -> np.ndarray:
        return yaw_rotation(self.yaw).apply(np.atleast_2d(v)).reshape(np.shape(v))


@dataclasses.dataclass(frozen=True)
class Segment:
    """Frames [start, end) of a stitched sequence: which clip they play (``"walk->kick"`` for a
    bridge), whether they are a bridge, and whose captions describe them (a bridge takes those of
    the clip it leads into)."""

    clip: str
    start: int
    end: int
    bridge: bool = False
    captions: str = ""

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


@dataclasses.dataclass
class MotionClip:
    """A motion of our character.

    Attributes:
        name: short name, e.g. "walk".
        fps: frames per second.
        root_pos: (T, 3) pelvis position, world metres, z up.
        root_quat: (T, 4) pelvis orientation (w, x, y, z), world.
        joints: (T, 28) hinge angles (rad) in ``JOINT_NAMES`` order, continuous in time.
        loop: cyclic clip (plays on past its end).
        source: where it came from (file path or description).
        segments: a stitched sequence's labelled frame ranges (``pdp.motion.stitch``); () else.
    """

    name: str
    fps: float
    root_pos: np.ndarray
    root_quat: np.ndarray
    joints: np.ndarray
    loop: bool = False
    source: str = ""
    segments: tuple[Segment, ...] = ()

    def __post_init__(self) -> None:
        self.root_pos = np.asarray(self.root_pos, dtype=np.float64)
        self.root_quat = continuous(np.asarray(self.root_quat, dtype=np.float64))
        self.joints = np.asarray(self.joints, dtype=np.float64)
        t = len(self.root_pos)
        where = self.source or self.name
        if not (self.fps > 0 and np.isfinite(self.fps)):
            raise ClipError(f"{where}: fps must be a positive number, got {self.fps!r}")
        if t < 2:
            raise ClipError(f"{where}: a clip needs at least 2 frames, got {t}")
        shapes = {"root_pos": (t, 3), "root_quat": (t, 4), "joints": (t, NUM_JOINTS)}
        for field, shape in shapes.items():
            if getattr(self, field).shape != shape:
                raise ClipError(f"{where}: {field} has shape {getattr(self, field).shape}, expected {shape}")
            if not np.all(np.isfinite(getattr(self, field))):
                raise ClipError(f"{where}: {field} holds NaN or infinite values")
        self.root_quat /= np.linalg.norm(self.root_quat, axis=1, keepdims=True)

    # ----------------------------------------------------------------------------- shape
    @property
    def num_frames(self) -> int:
        return len(self.root_pos)

    @property
    def duration(self) -> float:
        """Seconds from the first to the last frame."""
        return (self.num_frames - 1) / self.fps

    @functools.cached_property
    def qpos(self) -> np.ndarray:
        """(T, 35) MuJoCo qpos of every frame."""
        return np.concatenate([self.root_pos, self.root_quat, self.joints], axis=1)

    @functools.cached_property
    def cycle_transform(self) -> PlanarTransform:
        """Heading change from the first to the last frame (identity for one-shot clips)."""
        if not self.loop:
            return PlanarTransform()
        y0, y1 = yaw(self.root_quat[[0, -1]])
        start = PlanarTransform(float(y0), tuple(self.root_pos[0, :2]))
        end = PlanarTransform(float(y1), tuple(self.root_pos[-1, :2]))
        return start.inverse().then(end)

    @functools.cached_property
    def qvel(self) -> np.ndarray:
        """(T, 34) MuJoCo qvel (root linear velocity world, angular velocity local, hinges)."""
        model = ForwardKinematics().model
        q = self.qpos
        if self.loop:
            before = self._moved_qpos(q[-2], self.cycle_transform.inverse())
            after = self._moved_qpos(q[1], self.cycle_transform)
        else:
            before, after = q[0], q[-1]
        ext = np.concatenate([before[None], q, after[None]])
        out = np.zeros((self.num_frames, model.nv))
        for i in range(self.num_frames):
            # Central differences; one-sided at the ends of one-shot clips.
            lo, hi = ext[i], ext[i + 2]
            dt = (2.0 if (self.loop or 0 < i < self.num_frames - 1) else 1.0) / self.fps
            mujoco.mj_differentiatePos(model, out[i], dt, lo, hi)
        return out

    @functools.cached_property
    def body_pos(self) -> np.ndarray:
        """(T, 15, 3) world body positions by forward kinematics."""
        return ForwardKinematics().body_pos(self.qpos)

    @staticmethod
    def _moved_qpos(q: np.ndarray, tf: PlanarTransform) -> np.ndarray:
        out = q.copy()
        out[:3] = tf.apply_points(q[:3])
        out[3:7] = tf.apply_quat(q[3:7])
        return out

    # ----------------------------------------------------------------------------- sampling
    def _locate(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Cycle index, frame index and blend weight of each time (s)."""
        t = np.asarray(t, dtype=np.float64)
        if self.loop:
            cycle = np.floor(t / self.duration).astype(int)
            local = t - cycle * self.duration
        else:
            cycle = np.zeros(t.shape, dtype=int)
            local = np.clip(t, 0.0, self.duration)
        f = np.clip(local * self.fps, 0.0, self.num_frames - 1)
        i = np.minimum(np.floor(f).astype(int), self.num_frames - 2)
        return cycle, i, f - i

    def sample_qpos(self, t: np.ndarray | float) -> np.ndarray:
        """(..., 35) qpos at time(s) t (s), interpolated; loops or holds the ends."""
        t = np.asarray(t, dtype=np.float64)
        cycle, i, w = (a.reshape(-1) for a in self._locate(t))
        pos = self.root_pos[i] * (1 - w[:, None]) + self.root_pos[i + 1] * w[:, None]
        joints = self.joints[i] * (1 - w[:, None]) + self.joints[i + 1] * w[:, None]
        quat = quat_slerp(self.root_quat[i], self.root_quat[i + 1], w)
        out = np.concatenate([pos, quat, joints], axis=1)
        for c in np.unique(cycle):
            if c != 0:
                sel = cycle == c
                tf = self.cycle_transform.power(int(c))
                out[sel, :3] = tf.apply_points(out[sel, :3])
                out[sel, 3:7] = tf.apply_quat(out[sel, 3:7])
        return out.reshape(*t.shape, -1)

    def sample_qvel(self, t: np.ndarray | float) -> np.ndarray:
        """(..., 34) qvel at time(s) t, linearly interpolated between frames."""
        t = np.asarray(t, dtype=np.float64)
        cycle, i, w = (a.reshape(-1) for a in self._locate(t))
        out = self.qvel[i] * (1 - w[:, None]) + self.qvel[i + 1] * w[:, None]
        if not self.loop:
            # Holding a one-shot clip's end: the pose is still.
            held = (t.reshape(-1) < 0) | (t.reshape(-1) > self.duration)
            out[held] = 0.0
        for c in np.unique(cycle):
            if c != 0:
                sel = cycle == c
                out[sel, :3] = self.cycle_transform.power(int(c)).apply_vectors(out[sel, :3])
        return out.reshape(*t.shape, -1)

    def sample_body_pos(self, t: np.ndarray | float) -> np.ndarray:
        """(..., 15, 3) body positions at time(s) t."""
        q = self.sample_qpos(t)
        return ForwardKinematics().body_pos(q.reshape(-1, q.shape[-1])).reshape(*np.shape(t), -1, 3)

    # ----------------------------------------------------------------------------- edits
    def resample(self, fps: float) -> MotionClip:
        """The clip at another frame rate. A cyclic clip keeps its period exactly, so its
        rate is rounded to a whole number of frames per cycle."""
        intervals = max(1, int(round(self.duration * fps)))
        if not self.loop:
            intervals = max(1, int(np.floor(self.duration * fps + 1e-9)))
            new_fps = fps
        else:
            new_fps = intervals / self.duration
        t = np.arange(intervals + 1) / new_fps
        q = self.sample_qpos(np.minimum(t, self.duration))
        return dataclasses.replace(
            self, fps=new_fps, root_pos=q[:, :3], root_quat=q[:, 3:7], joints=q[:, 7:]
        )

    def played_at(self, speed: float) -> MotionClip:
        """The same frames played ``speed`` times as fast (``name:xSPEED``)."""
        return dataclasses.replace(self, name=f"{self.name}:x{speed:g}", fps=self.fps * speed)

    def mirrored(self) -> MotionClip:
        """Left/right mirror image (about the x-z plane through the origin)."""
        pos = self.root_pos @ MIRROR
        return dataclasses.replace(
            self,
            name=f"{self.name}_mirror",
            root_pos=pos,
            root_quat=mirror_quat(self.root_quat),
            joints=self.joints[:, _MIRROR_PERM] * _MIRROR_SIGN,
        )

    def shifted(self, dz: float) -> MotionClip:
        """The clip moved up by ``dz`` metres."""
        return dataclasses.replace(self, root_pos=self.root_pos + [0.0, 0.0, dz])

    def lifted_above_floor(self) -> MotionClip:
        """Each frame raised by the depth of its lowest body geom below the floor (z = 0).
        Mocap retargeted to another body often sinks a foot or a hand into the floor at
        landings; starting a simulation from such a frame would launch the character."""
        low = ForwardKinematics().lowest_point(self.qpos)
        return dataclasses.replace(self, root_pos=self.root_pos + np.outer(np.maximum(0.0, -low), [0, 0, 1]))

    def on_floor(self) -> MotionClip:
        """The clip moved vertically so that its lowest body point over all frames is at z = 0."""
        return self.shifted(-float(ForwardKinematics().lowest_point(self.qpos).min()))

    def on_contact_floor(self, window_s: float = FLOOR_WINDOW_S) -> MotionClip:
        """The clip moved vertically, frame by frame, so that the floor follows its contacts:
        the floor under frame k is the lower envelope of the lowest body point (a morphological
        opening over ``window_s``), smoothed over the same window. Mocap whose floor drifts (a capture volume's calibration, or a
        skeleton retargeted at a slightly wrong scale) otherwise walks centimetres above or below
        ours, and a tracker is asked to follow a reference that floats. Flights shorter than
        the window keep their height; a clip shorter than it is moved as ``on_floor`` does."""
        low = ForwardKinematics().lowest_point(self.qpos)
        half = max(1, int(round(window_s * self.fps / 2)))
        if len(low) <= 2 * half + 1:
            return self.on_floor()
        window = lambda a: np.lib.stride_tricks.sliding_window_view(np.pad(a, half, mode="edge"), 2 * half + 1)  # noqa: E731
        floor = window(window(low).min(axis=1)).max(axis=1)  # an opening: the lower envelope, flights cut off
        floor = window(floor).mean(axis=1)
        return dataclasses.replace(self, root_pos=self.root_pos - np.outer(floor, [0.0, 0.0, 1.0]))

    def looped_seamlessly(self) -> MotionClip:
        """A cyclic version whose last frame is exactly the first moved by the cycle's heading
        change: joint angles, root height and root tilt errors at the seam are spread
        linearly over the clip (the heading change and horizontal travel are kept). A ball
        joint that winds a full turn per cycle gets hinge angles that come back round
        (``loops.close_winding_joints``)."""
        n = self.num_frames - 1
        w = (np.arange(self.num_frames) / n)[:, None]
        joints = self.joints + w * wrap_angle(self.joints[0] - self.joints[-1])
        joints, _ = close_winding_joints(joints)
        joints = joints + w * wrap_angle(joints[0] - joints[-1])  # what the closed paths leave
        pos = self.root_pos.copy()
        pos[:, 2] += w[:, 0] * (self.root_pos[0, 2] - self.root_pos[-1, 2])
        heading = yaw_rotation(yaw(self.root_quat))
        tilt = heading.inv() * rot_from_wxyz(self.root_quat)
        fix = (tilt[0] * tilt[-1].inv()).as_rotvec()
        tilt = Rotation.from_rotvec(w * fix) * tilt
        quat = wxyz(heading * tilt)
        return dataclasses.replace(self, root_pos=pos, root_quat=quat, joints=joints, loop=True)
