"""Forward kinematics on the character and the hinge <-> joint-rotation conversion.

qpos layout (MuJoCo's): root position (3, world metres), root quaternion (4, w x y z), then
the 28 hinge angles (rad) in ``JOINT_NAMES`` order.
"""

from __future__ import annotations

import functools

import mujoco
import numpy as np
from scipy.spatial.transform import Rotation

from pdp.character import (
    BALL_JOINTS,
    BODY_NAMES,
    HINGE_JOINTS,
    JOINT_NAMES,
    ModelIds,
    ball_axis_order,
    load_model,
)
from pdp.character.humanoid import KNEE_ELBOW_AXIS
from pdp.motion.rotations import twist_angle

JOINT_COLUMN = {n: i for i, n in enumerate(JOINT_NAMES)}
"""Column of each hinge in a (T, 28) joint array."""
# Bodies whose joint rotates (ball or hinge), i.e. what a retargeter must fill.
ROTATING_BODIES: tuple[str, ...] = tuple(n for n in BODY_NAMES if n in BALL_JOINTS or n in HINGE_JOINTS)


def hinges_from_local(local: dict[str, Rotation]) -> np.ndarray:
    """(T, 28) hinge angles from each rotating body's local rotation (parent frame)."""
    n = len(next(iter(local.values())))
    out = np.zeros((n, len(JOINT_NAMES)))
    for body, names in BALL_JOINTS.items():
        angles = local[body].as_euler(ball_axis_order(body).upper())  # intrinsic order
        out[:, [JOINT_COLUMN[h] for h in names]] = angles
    for body in HINGE_JOINTS:
        out[:, JOINT_COLUMN[body]] = twist_angle(local[body], np.array(KNEE_ELBOW_AXIS))
    return out


def local_from_hinges(joints: np.ndarray) -> dict[str, Rotation]:
    """Each rotating body's local rotation from (T, 28) hinge angles."""
    joints = np.atleast_2d(joints)
    out = {}
    for body, names in BALL_JOINTS.items():
        out[body] = Rotation.from_euler(ball_axis_order(body).upper(), joints[:, [JOINT_COLUMN[h] for h in names]])
    for body in HINGE_JOINTS:
        out[body] = Rotation.from_rotvec(np.outer(joints[:, JOINT_COLUMN[body]], KNEE_ELBOW_AXIS))
    return out


def hinge_ranges() -> tuple[np.ndarray, np.ndarray]:
    """(28,) lower and (28,) upper limits (rad) of the hinges, in ``JOINT_NAMES`` order."""
    model, _ = _fk_model()
    lo, hi = model.jnt_range[1:].T  # joint 0 is the free root
    return lo.copy(), hi.copy()


def unwrap_joints(joints: np.ndarray) -> np.ndarray:
    """Remove 2 pi jumps of each hinge along time, then move each hinge's whole trajectory by
    the multiple of 2 pi that brings its mean closest to the middle of the joint's range."""
    joints = np.unwrap(joints, axis=0)
    middle = np.mean(hinge_ranges(), axis=0)
    turns = np.round((middle - joints.mean(axis=0)) / (2 * np.pi))
    return joints + 2 * np.pi * turns


@functools.lru_cache(maxsize=1)
def _fk_model() -> tuple[mujoco.MjModel, ModelIds]:
    model = load_model()
    return model, ModelIds.of(model)


class ForwardKinematics:
    """Body and geom poses for a batch of qpos, computed with ``mj_kinematics``."""

    def __init__(self) -> None:
        self.model, self.ids = _fk_model()
        self.data = mujoco.MjData(self.model)
        self.foot_geoms = np.array([self.ids.foot_geoms[s] for s in ("left", "right")])

    def _frames(self, qpos: np.ndarray):
        for q in np.atleast_2d(qpos):
            self.data.qpos[:] = q
            mujoco.mj_kinematics(self.model, self.data)
            yield self.data

    def body_pos(self, qpos: np.ndarray) -> np.ndarray:
        """(T, 15, 3) world positions of the bodies in BODY_NAMES order."""
        return np.stack([d.xpos[self.ids.bodies].copy() for d in self._frames(qpos)])

    def body_quat(self, qpos: np.ndarray) -> np.ndarray:
        """(T, 15, 4) world orientations (w x y z) of the bodies in BODY_NAMES order."""
        return np.stack([d.xquat[self.ids.bodies].copy() for d in self._frames(qpos)])

    def com(self, qpos: np.ndarray) -> np.ndarray:
        """(T, 3) world position of the whole body's centre of mass."""
        out = []
        for d in self._frames(qpos):
            mujoco.mj_comPos(self.model, d)
            out.append(d.subtree_com[self.ids.root].copy())
        return np.array(out)

    def foot_heights(self, qpos: np.ndarray) -> np.ndarray:
        """(T, 2) height of the lowest corner of the (left, right) foot boxes."""
        size = self.model.geom_size[self.foot_geoms]  # (2, 3) half sizes
        out = []
        for d in self._frames(qpos):
            zrow = d.geom_xmat[self.foot_geoms].reshape(2, 3, 3)[:, 2, :]  # world z of box axes
            out.append(d.geom_xpos[self.foot_geoms, 2] - np.sum(np.abs(zrow) * size, axis=1))
        return np.array(out)

    def lowest_point(self, qpos: np.ndarray) -> np.ndarray:
        """(T,) height of the lowest point of any body geom (capsules, spheres, boxes)."""
        m = self.model
        body_geoms = np.array([g for g in range(m.ngeom) if m.geom_bodyid[g] != 0])
        out = []
        for d in self._frames(qpos):
            lows = []
            for g in body_geoms:
                z, size = d.geom_xpos[g, 2], m.geom_size[g]
                kind = m.geom_type[g]
                if kind == mujoco.mjtGeom.mjGEOM_BOX:
                    lows.append(z - np.abs(d.geom_xmat[g].reshape(3, 3)[2]) @ size)
                elif kind == mujoco.mjtGeom.mjGEOM_CAPSULE:
                    lows.append(z - abs(d.geom_xmat[g][8]) * size[1] - size[0])
                else:
                    lows.append(z - size[0])
            out.append(min(lows))
        return np.array(out)

