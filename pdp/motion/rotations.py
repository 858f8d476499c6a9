"""Rotation helpers on top of scipy. Quaternions in this project are (w, x, y, z)."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

# Mirror about the x-z plane (left <-> right): y -> -y.
MIRROR = np.diag([1.0, -1.0, 1.0])


def rot_from_wxyz(q: np.ndarray) -> Rotation:
    q = np.asarray(q, dtype=np.float64)
    return Rotation.from_quat(q[..., [1, 2, 3, 0]])


def wxyz(r: Rotation) -> np.ndarray:
    """(..., 4) quaternions (w, x, y, z) with w >= 0."""
    q = r.as_quat()[..., [3, 0, 1, 2]]
    return np.where(q[..., :1] < 0, -q, q)


def continuous(q: np.ndarray) -> np.ndarray:
    """Flip signs along the first axis so that consecutive quaternions stay close."""
    q = np.array(q, dtype=np.float64)
    for i in range(1, len(q)):
        if np.dot(q[i], q[i - 1]) < 0:
            q[i] = -q[i]
    return q


def yaw(q: np.ndarray) -> np.ndarray:
    """Heading angle (rad) of the body x axis projected on the ground, for (..., 4) wxyz."""
    fwd = rot_from_wxyz(q).apply(np.array([1.0, 0.0, 0.0]))
    return np.arctan2(fwd[..., 1], fwd[..., 0])


def yaw_rotation(angle: np.ndarray | float) -> Rotation:
    angle = np.asarray(angle, dtype=np.float64)
    return Rotation.from_euler("z", angle[..., None] if angle.ndim else angle)


def mirror_quat(q: np.ndarray) -> np.ndarray:
    """M R M for the left/right mirror M: (w, x, y, z) -> (w, -x, y, -z)."""
    q = np.array(q, dtype=np.float64)
    q[..., 1] *= -1
    q[..., 3] *= -1
    return q


def twist_angle(r: Rotation, axis: np.ndarray) -> np.ndarray:
    """Angle (rad) of the twist of ``r`` about the unit ``axis`` (swing-twist split)."""
    q = r.as_quat()  # x y z w
    return 2.0 * np.arctan2(q[..., :3] @ np.asarray(axis, dtype=np.float64), q[..., 3])


def wrap_angle(a: np.ndarray) -> np.ndarray:
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


def align(a: np.ndarray, b: np.ndarray) -> Rotation:
    """The smallest rotation taking unit direction(s) ``a`` onto ``b`` ((3,) or (N, 3))."""
    a = np.atleast_2d(np.asarray(a, dtype=np.float64))
    b = np.atleast_2d(np.asarray(b, dtype=np.float64))
    a = a / np.linalg.norm(a, axis=-1, keepdims=True)
    b = b / np.linalg.norm(b, axis=-1, keepdims=True)
    axis = np.cross(a, b)
    s = np.linalg.norm(axis, axis=-1)
    c = np.sum(a * b, axis=-1)
    angle = np.arctan2(s, c)
    # Opposite directions: any axis normal to a.
    fallback = np.cross(a, np.where(np.abs(a[:, :1]) < 0.9, [[1.0, 0, 0]], [[0, 1.0, 0]]))
    axis = np.where(s[:, None] > 1e-9, axis, fallback)
    axis /= np.linalg.norm(axis, axis=-1, keepdims=True)
    r = Rotation.from_rotvec(axis * angle[:, None])
    return r if len(r) > 1 else r[0]


def quat_to_mat(q: np.ndarray) -> np.ndarray:
    """(..., 3, 3) rotation matrices of (..., 4) unit quaternions (w, x, y, z); plain numpy,
    for batched observation code where scipy's object overhead matters."""
    w, x, y, z = np.moveaxis(np.asarray(q, dtype=np.float64), -1, 0)
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
        np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
        np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
    ], -2)


def _z_rotations(angle: np.ndarray) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    zero, one = np.zeros_like(c), np.ones_like(c)
    return np.stack([np.stack([c, -s, zero], -1), np.stack([s, c, zero], -1), np.stack([zero, zero, one], -1)], -2)


def heading_mat(q: np.ndarray) -> np.ndarray:
    """(..., 3, 3) rotation about z by the heading (yaw of the body x axis) of (..., 4) wxyz.
    Undefined where the x axis points straight up or down (the pelvis pitched 90 deg)."""
    r = quat_to_mat(q)
    return _z_rotations(np.arctan2(r[..., 1, 0], r[..., 0, 0]))


def twist_heading(q: np.ndarray) -> np.ndarray:
    """(...) the angle (rad) of the twist of (..., 4) wxyz about the world z axis (``twist_heading_mat``)."""
    return 2.0 * np.arctan2(q[..., 3], q[..., 0])


def twist_heading_mat(q: np.ndarray) -> np.ndarray:
    """(..., 3, 3) rotation about z by the twist of (..., 4) wxyz about the world z axis: q is
    that twist followed (in the world frame: q = twist * swing) by a swing about a horizontal axis,
    and the twist angle is 2 atan2(q_z, q_w). It equals ``heading_mat`` for a pelvis that only
    pitches or only rolls, and stays defined at every tilt short of upside down."""
    return _z_rotations(twist_heading(q))


def quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product a * b of (..., 4) quaternions (w, x, y, z), plain numpy."""
    aw, av = a[..., :1], a[..., 1:]
    bw, bv = b[..., :1], b[..., 1:]
    return np.concatenate([aw * bw - np.sum(av * bv, axis=-1, keepdims=True),
                           aw * bv + bw * av + np.cross(av, bv)], axis=-1)


def angular_velocity(quat: np.ndarray, prev_quat: np.ndarray, dt: float) -> np.ndarray:
    """(..., 3) world angular velocity (rad/s) taking ``prev_quat`` to ``quat`` in ``dt`` (wxyz)."""
    conj = prev_quat * np.array([1.0, -1.0, -1.0, -1.0])
    d = quat_mul(quat, conj)
    w, v = d[..., :1], d[..., 1:]
    v = np.where(w < 0, -v, v)  # shortest rotation
    s = np.linalg.norm(v, axis=-1, keepdims=True)
    angle = 2.0 * np.arctan2(s, np.abs(w))
    return np.where(s > 1e-12, v / np.maximum(s, 1e-12) * angle, 2.0 * v) / dt


def quat_slerp(q0: np.ndarray, q1: np.ndarray, w: np.ndarray) -> np.ndarray:
    """(N, 4) spherical interpolation from q0 to q1 (N, 4, w x y z) at fractions w (N,)."""
    q0, q1, w = np.asarray(q0, np.float64), np.asarray(q1, np.float64), np.asarray(w, np.float64)[:, None]
    dot = np.sum(q0 * q1, axis=-1, keepdims=True)
    q1 = np.where(dot < 0, -q1, q1)
    dot = np.abs(dot).clip(-1.0, 1.0)
    theta = np.arccos(dot)
    sin = np.sin(theta)
    near = sin < 1e-6
    a = np.where(near, 1.0 - w, np.sin((1.0 - w) * theta) / np.where(near, 1.0, sin))
    b = np.where(near, w, np.sin(w * theta) / np.where(near, 1.0, sin))
    out = a * q0 + b * q1
    return out / np.linalg.norm(out, axis=-1, keepdims=True)
