"""Hinge paths that close for looped clips whose ball joint winds a full turn per cycle.

A ball joint is three hinges composed in a fixed order (``ball_axis_order``). Following a
clip's rotations continuously gives each hinge one path, and when a limb circles round
(dance_a's right arm windmills once per cycle) that path ends a full turn away from where it
started: the loop jumps 360 deg at its seam and the angles leave the joint's range. The same
rotations have a second set of angles, (a + pi, pi - b, c + pi), and the two sets meet where
the middle hinge is at +-90 deg (gimbal lock). A path that changes set there closes. A clip
only passes *near* that point, so ``closed_path`` first picks the set frame by frame (fewest
degrees travelled, inside the ranges, back to the start), then smooths the change by least
squares: the rotations as close to the clip's as the change allows, the accelerations the
clip's own everywhere else. The rotations then differ from the clip's only around the change,
by somewhat more than the clip's closest distance to gimbal lock (dance_a's right shoulder
passes 7 deg from it and changes by up to 11.8 deg).
"""

from __future__ import annotations

import numpy as np
from scipy.optimize import least_squares
from scipy.sparse import lil_matrix
from scipy.spatial.transform import Rotation

from pdp.character import BALL_JOINTS, ball_axis_order
from pdp.motion.kinematics import JOINT_COLUMN, hinge_ranges

_OUT_OF_RANGE_COST = 10.0  # per radian past a limit, against 1 per radian travelled
_SWITCH_STEP = np.radians(60.0)  # a step this large in one frame is a change of angle set
_SMOOTHING = 1.0  # weight of the acceleration residuals against the rotation residuals
# A closed path that changes the rotations more than this bends the motion too far (the clip
# passes far from gimbal lock): the joint keeps its own angles and ``pdp train-expert`` names it.
MAX_CHANGE_DEG = 30.0


def _other_set(e: np.ndarray) -> np.ndarray:
    """The second Euler angles of the same rotations: (a + pi, pi - b, c + pi)."""
    return np.stack([e[:, 0] + np.pi, np.pi - e[:, 1], e[:, 2] + np.pi], axis=1)


def _near(a: np.ndarray, ref: np.ndarray) -> np.ndarray:
    """``a`` moved by whole turns, hinge by hinge, to lie within pi of ``ref``."""
    return a + 2 * np.pi * np.round((ref - a) / (2 * np.pi))


def _outside(a: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    return np.maximum(0.0, np.maximum(a - hi, lo - a))


def _accelerations(p: np.ndarray) -> np.ndarray:
    """(T - 2, 3) second differences along the frames."""
    return p[2:] - 2 * p[1:-1] + p[:-2]


def _set_path(rot: Rotation, order: str, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """(T, 3) hinge angles that take one of the two angle sets per frame, for the least travel
    plus range excess and back to the start: a two-state Viterbi over the sets, each state
    keeping its path's last angles, tried from either set at the first frame."""
    first = rot.as_euler(order)
    sets = (first, _other_set(first))

    def excess(a: np.ndarray) -> float:
        return _OUT_OF_RANGE_COST * _outside(a, lo, hi).sum()

    n = len(first)
    best = (np.inf, None)
    for k0 in (0, 1):
        angles = np.zeros((n, 2, 3))
        cost = np.full((n, 2), np.inf)
        back = np.zeros((n, 2), dtype=int)
        angles[0, k0] = _near(sets[k0][0], (lo + hi) / 2)
        cost[0, k0] = excess(angles[0, k0])
        for t in range(1, n):
            for k in (0, 1):
                for j in np.flatnonzero(np.isfinite(cost[t - 1])):
                    a = _near(sets[k][t], angles[t - 1, j])
                    c = cost[t - 1, j] + np.abs(a - angles[t - 1, j]).sum() + excess(a)
                    if c < cost[t, k]:
                        cost[t, k], back[t, k], angles[t, k] = c, j, a
        for k in (0, 1):
            total = cost[-1, k] + _OUT_OF_RANGE_COST * np.abs(angles[-1, k] - angles[0, k0]).sum()
            if total < best[0]:
                path, j = np.zeros((n, 3)), k
                for t in range(n - 1, -1, -1):
                    path[t], j = angles[t, j], back[t, j]
                best = (total, path)
    return best[1]


def _smoothed(path: np.ndarray, rot: Rotation, order: str, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """``path`` with its changes of angle set spread over the neighbouring frames (see the
    module's docstring), inside [lo, hi]."""
    n = len(path)
    target = _accelerations(path)
    switch = np.flatnonzero(np.abs(np.diff(path, axis=0)).max(axis=1) > _SWITCH_STEP)
    for t in switch:  # the step t -> t+1 enters the accelerations at rows t-1 and t
        target[max(t - 1, 0) : t + 1] = 0.0
    inverse = rot.inv()

    def residuals(flat: np.ndarray) -> np.ndarray:
        p = flat.reshape(n, 3)
        return np.concatenate([
            (Rotation.from_euler(order, p) * inverse).as_rotvec().ravel(),
            _SMOOTHING * (_accelerations(p) - target).ravel(),
        ])

    sparsity = lil_matrix((3 * n + 3 * (n - 2), 3 * n), dtype=np.int8)
    for t in range(n):
        sparsity[3 * t : 3 * t + 3, 3 * t : 3 * t + 3] = 1
    for t in range(n - 2):
        for d in range(3):
            sparsity[3 * n + 3 * t : 3 * n + 3 * t + 3, 3 * (t + d) : 3 * (t + d) + 3] = np.eye(3)
    lower, upper = np.tile(lo, n), np.tile(hi, n)
    margin = 1e-6 * (upper - lower)  # the solver starts strictly inside its bounds
    start = np.clip(path.ravel(), lower + margin, upper - margin)
    return least_squares(residuals, start, jac_sparsity=sparsity, bounds=(lower, upper)).x.reshape(n, 3)


def closed_path(rot: Rotation, order: str, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """(T, 3) hinge angles of one ball joint over a looped clip (its last frame is its first
    again) that follow ``rot`` and end where they started, inside [lo, hi] (radians)."""
    return _smoothed(_set_path(rot, order, lo, hi), rot, order, lo, hi)


def close_winding_joints(joints: np.ndarray) -> tuple[np.ndarray, dict[str, float]]:
    """A looped clip's (T, 28) hinge angles (last frame the first again) with each ball joint
    whose path ends a turn or more from its start replaced by ``closed_path``, unless that
    changes its rotation by more than ``MAX_CHANGE_DEG``; also {ball joint: the largest change
    of its rotation, degrees} for each joint replaced."""
    lo, hi = hinge_ranges()
    joints = joints.copy()
    changed = {}
    for body, names in BALL_JOINTS.items():
        cols = [JOINT_COLUMN[h] for h in names]
        if np.abs(joints[-1, cols] - joints[0, cols]).max() < np.pi:
            continue
        order = ball_axis_order(body).upper()
        rot = Rotation.from_euler(order, joints[:, cols])
        path = closed_path(rot, order, lo[cols], hi[cols])
        change = float(np.degrees((Rotation.from_euler(order, path) * rot.inv()).magnitude().max()))
        if np.abs(path[-1] - path[0]).max() >= np.pi or change > MAX_CHANGE_DEG:
            continue  # keep the clip's own angles; the clip checks name the joint
        joints[:, cols] = path
        changed[body] = change
    return joints, changed
