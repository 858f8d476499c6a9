"""The behaviour-cloned policy's observation spaces, one function per application of the paper.

Each takes dataset-style rows (a dict of batched arrays, fields as in ``pdp.data.dataset``)
and returns (N, D) float32. Rotations are the first two columns of the rotation matrix (6D).

- perturbation: body positions (relative to the pelvis' ground point), rotations, linear and
  angular velocities in world axes, plus the push flag. The paper uses the world frame on a
  treadmill; our character walks on open ground, so positions are taken from the pelvis'
  ground projection to keep the space bounded (orientation stays world).
- tracking: in the character frame (origin at the pelvis, x along its heading, z up): the
  differences to the reference's next frame (positions, rotations, velocities) and the
  reference itself (positions, rotations).
- text: character-frame body positions (from the pelvis' ground point, so with its height), rotations,
  linear and angular velocities.
"""

from __future__ import annotations

import numpy as np

from pdp.character import CONTROL_DT
from pdp.data.dataset import Dataset
from pdp.motion.rotations import angular_velocity, heading_mat, quat_to_mat

TASKS = ("push", "track", "text")


def _rot6d(mats: np.ndarray) -> np.ndarray:
    """(..., 3, 3) -> (..., 6)."""
    return mats[..., :, :2].reshape(*mats.shape[:-2], 6)


def _flat(x: np.ndarray) -> np.ndarray:
    return x.reshape(len(x), -1)


def perturbation_observation(rows: dict[str, np.ndarray]) -> np.ndarray:
    pos = rows["body_pos"].astype(np.float64)
    origin = pos[:, :1].copy()
    origin[..., 2] = 0.0
    parts = [pos - origin, _rot6d(quat_to_mat(rows["body_quat"])), rows["body_vel"], rows["body_angvel"]]
    return np.concatenate([_flat(p) for p in parts] + [rows["push_flag"].reshape(-1, 1)], axis=1).astype(np.float32)


def _character_frame(rows) -> tuple[np.ndarray, np.ndarray]:
    """(N, 3, 3) heading rotation and (N, 1, 3) origin (the pelvis) of each row."""
    heading = heading_mat(rows["qpos"][:, 3:7].astype(np.float64))
    return heading, rows["body_pos"][:, :1].astype(np.float64)


def _local_vec(v: np.ndarray, heading: np.ndarray) -> np.ndarray:
    return np.einsum("nji,nbj->nbi", heading, v)


def _local_rot(quat: np.ndarray, heading: np.ndarray) -> np.ndarray:
    return np.einsum("nji,nbjk->nbik", heading, quat_to_mat(quat))


def text_observation(rows: dict[str, np.ndarray]) -> np.ndarray:
    heading, origin = _character_frame(rows)
    origin = origin.copy()
    origin[..., 2] = 0.0  # from the pelvis' ground point: the body's height above the floor is seen
    parts = [
        _local_vec(rows["body_pos"] - origin, heading),
        _rot6d(_local_rot(rows["body_quat"], heading)),
        _local_vec(rows["body_vel"], heading),
        _local_vec(rows["body_angvel"], heading),
    ]
    return np.concatenate([_flat(p) for p in parts], axis=1).astype(np.float32)


def tracking_observation(rows: dict[str, np.ndarray], dt: float = CONTROL_DT) -> np.ndarray:
    heading, origin = _character_frame(rows)
    ref_pos, ref_quat = rows["ref_body_pos"][:, 0], rows["ref_body_quat"][:, 0]
    ref_vel = (rows["ref_body_pos"][:, 1] - ref_pos) / dt
    ref_angvel = angular_velocity(rows["ref_body_quat"][:, 1], ref_quat, dt)
    rot = _local_rot(rows["body_quat"], heading)
    ref_rot = _local_rot(ref_quat, heading)
    d_rot = np.einsum("nbij,nbkj->nbik", ref_rot, rot)  # R_ref R^T, in the character frame
    parts = [
        _local_vec(ref_pos - rows["body_pos"], heading),
        _rot6d(d_rot),
        _local_vec(ref_vel - rows["body_vel"], heading),
        _local_vec(ref_angvel - rows["body_angvel"], heading),
        _local_vec(ref_pos - origin, heading),
        _rot6d(ref_rot),
    ]
    return np.concatenate([_flat(p) for p in parts], axis=1).astype(np.float32)


FIELDS = {
    "push": ("body_pos", "body_quat", "body_vel", "body_angvel", "push_flag"),
    "track": ("qpos", "body_pos", "body_quat", "body_vel", "body_angvel", "ref_body_pos", "ref_body_quat"),
    "text": ("qpos", "body_pos", "body_quat", "body_vel", "body_angvel"),
}
"""The step fields each task's observation reads."""


def dataset_observation(ds: Dataset, task: str, block: int = 65_536) -> np.ndarray:
    """(N, D) the observation of ``task`` for every committed row of ``ds``, computed ``block``
    rows at a time from only the fields it reads: the float64 intermediates of a whole dataset
    at once (several GB per million rows) never exist together."""
    if task not in FIELDS:
        raise ValueError(f"unknown task {task!r}; use one of {', '.join(TASKS)}")
    out = np.empty((ds.num_steps, OBSERVATION_SIZE[task]), dtype=np.float32)
    for lo in range(0, ds.num_steps, block):
        hi = min(lo + block, ds.num_steps)
        out[lo:hi] = observation(task, ds.load(list(FIELDS[task]), lo, hi))
    return out


def observation(task: str, rows: dict[str, np.ndarray]) -> np.ndarray:
    """The observation of ``task`` ("push", "track" or "text") for dataset rows."""
    if task == "push":
        return perturbation_observation(rows)
    if task == "track":
        return tracking_observation(rows)
    if task == "text":
        return text_observation(rows)
    raise ValueError(f"unknown task {task!r}; use one of {', '.join(TASKS)}")


OBSERVATION_SIZE = {"push": 15 * (3 + 6 + 3 + 3) + 1, "track": 15 * (3 + 6 + 3 + 3 + 3 + 6), "text": 15 * (3 + 6 + 3 + 3)}
