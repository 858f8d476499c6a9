"""The tracking task's terms: observation, reward terms and termination, each a pure batched function.

Shapes: N envs; qpos (N, 35), qvel (N, 34), body positions (N, 15, 3), world metres. The
character frame ("heading frame") has its origin at the pelvis, z up and x along the pelvis'
heading; vectors are rotated into it with ``heading_mat(root_quat).T``.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from pdp.character import NUM_JOINTS
from pdp.sim.reference import EE_INDEX
from pdp.motion.rotations import heading_mat, quat_to_mat, twist_heading_mat

LOOKAHEAD = (1, 3)  # reference frames shown to the policy: next step and 3 steps ahead
PUSH_DECAY = 0.85  # the push flag decays by this per control step after a push
HEADINGS = {"forward": heading_mat, "twist": twist_heading_mat}


@dataclasses.dataclass(frozen=True)
class RewardWeights:
    """Weights of the reward terms (the defaults sum to 1; ``pdp train-expert --reward`` sets
    any) and the scales inside their exponentials."""

    pose: float = 0.5
    velocity: float = 0.05
    end_effector: float = 0.15
    root: float = 0.2
    com: float = 0.1
    body: float = 0.0
    """Off by default (the shipped experts trained without it): ``body_position_reward``."""
    k_pose: float = 2.0
    k_velocity: float = 0.005
    k_end_effector: float = 40.0
    k_root_pos: float = 20.0
    k_root_rot: float = 5.0
    k_com: float = 10.0
    k_body: float = 100.0


# ----------------------------------------------------------------------------- frames
def to_heading(vectors: np.ndarray, heading: np.ndarray) -> np.ndarray:
    """(N, ..., 3) world vectors in the heading frames (N, 3, 3)."""
    return np.einsum("nji,n...j->n...i", heading, vectors)


def local_body_pos(body_pos: np.ndarray, root_quat: np.ndarray, heading: str = "forward") -> np.ndarray:
    """(N, 15, 3) body positions relative to the pelvis, in the heading frame."""
    return to_heading(body_pos - body_pos[:, :1], HEADINGS[heading](root_quat))


def relative_rot_6d(quat: np.ndarray, ref_quat: np.ndarray, heading: str = "forward") -> np.ndarray:
    """(N, 6) pelvis orientation ``ref_quat`` in the heading frame of ``quat``: first two matrix
    columns (``quat`` itself gives the pelvis' tilt)."""
    rel = np.einsum("nji,njk->nik", HEADINGS[heading](quat), quat_to_mat(ref_quat))
    return rel[:, :, :2].reshape(len(quat), 6)


# ----------------------------------------------------------------------------- observation
def observation(qpos, qvel, body_pos, ref_qpos, ref_body_pos, phase, push_flag=None, heading="forward") -> np.ndarray:
    """(N, D) tracking observation in the character frame of ``heading`` (a ``HEADINGS`` name).

    Args:
        ref_qpos: (N, L, 35) reference qpos at the look-ahead frames.
        ref_body_pos: (N, L, 15, 3) reference body positions at those frames.
        phase: (N,) clip phase in [0, 1], or None: no phase (zeros there; a tracker of stitched
            sequences, whose progress through a clip means nothing).
        push_flag: (N,) or None; appended when the task has pushes.
    """
    n = len(qpos)
    quat = qpos[:, 3:7]
    frame = HEADINGS[heading](quat)
    root_rot = quat_to_mat(quat)
    lin_vel = to_heading(qvel[:, :3], frame)
    ang_vel = to_heading(np.einsum("nij,nj->ni", root_rot, qvel[:, 3:6]), frame)  # local -> world -> heading
    parts = [
        qpos[:, 2:3], relative_rot_6d(quat, quat, heading), lin_vel, ang_vel, qpos[:, 7:], 0.1 * qvel[:, 6:],
        local_body_pos(body_pos, quat, heading)[:, 1:].reshape(n, -1),
        np.zeros((n, 2)) if phase is None else np.stack([np.sin(2 * np.pi * phase), np.cos(2 * np.pi * phase)], axis=1),
    ]
    for k in range(ref_qpos.shape[1]):
        rq, rb = ref_qpos[:, k], ref_body_pos[:, k]
        parts += [
            rq[:, 7:] - qpos[:, 7:],
            to_heading(rq[:, :3] - qpos[:, :3], frame),
            relative_rot_6d(quat, rq[:, 3:7], heading),
            to_heading(rb - body_pos, frame).reshape(n, -1),
        ]
    if push_flag is not None:
        parts.append(push_flag[:, None])
    return np.concatenate(parts, axis=1).astype(np.float32)


def observation_size(lookahead: int = len(LOOKAHEAD), push: bool = False) -> int:
    base = 1 + 6 + 3 + 3 + NUM_JOINTS * 2 + 14 * 3 + 2
    return base + lookahead * (NUM_JOINTS + 3 + 6 + 15 * 3) + int(push)


# ----------------------------------------------------------------------------- rewards
def pose_reward(joints, ref_joints, k):
    """exp(-k * sum of squared hinge-angle errors (rad^2))."""
    return np.exp(-k * np.sum((joints - ref_joints) ** 2, axis=-1))


def velocity_reward(joint_vel, ref_joint_vel, k):
    """exp(-k * sum of squared hinge-velocity errors ((rad/s)^2))."""
    return np.exp(-k * np.sum((joint_vel - ref_joint_vel) ** 2, axis=-1))


def end_effector_reward(ee_local, ref_ee_local, k):
    """exp(-k * sum of squared hand/foot/head position errors (m^2), pelvis-relative in the heading frame)."""
    return np.exp(-k * np.sum((ee_local - ref_ee_local) ** 2, axis=(-1, -2)))


def root_reward(root_pos, ref_root_pos, root_quat, ref_root_quat, k_pos, k_rot):
    """exp(-k_pos |dp|^2 - k_rot angle^2) for the pelvis position (m) and orientation (rad)."""
    dot = np.abs(np.sum(root_quat * ref_root_quat, axis=-1)).clip(0.0, 1.0)
    angle = 2.0 * np.arccos(dot)
    return np.exp(-k_pos * np.sum((root_pos - ref_root_pos) ** 2, axis=-1) - k_rot * angle**2)


def body_position_reward(body_pos, ref_body_pos, k):
    """exp(-k * mean squared error (m^2) of the body positions relative to the pelvis, in the
    world's axes: the root-relative MPJPE's error, in which a pelvis turned away from its
    reference moves every body. The end-effector term, in each pose's own heading frame, does
    not see that turn: a spin expert whose pelvis lagged or led the reference by 14 degrees on
    average tracked at 92 mm."""
    err = (body_pos - body_pos[:, :1]) - (ref_body_pos - ref_body_pos[:, :1])
    return np.exp(-k * np.mean(np.sum(err**2, axis=-1), axis=-1))


def com_reward(com_vel, ref_com_vel, k):
    """exp(-k |v_com - v_com_ref|^2) (m/s)."""
    return np.exp(-k * np.sum((com_vel - ref_com_vel) ** 2, axis=-1))


def tracking_reward(w: RewardWeights, qpos, qvel, body_pos, com_vel, ref_qpos, ref_qvel, ref_body_pos,
                    ref_com_vel, heading: str = "forward") -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """(N,) weighted reward and each term (N,) by name."""
    ee = local_body_pos(body_pos, qpos[:, 3:7], heading)[:, EE_INDEX]
    ref_ee = local_body_pos(ref_body_pos, ref_qpos[:, 3:7], heading)[:, EE_INDEX]
    terms = {
        "pose": pose_reward(qpos[:, 7:], ref_qpos[:, 7:], w.k_pose),
        "velocity": velocity_reward(qvel[:, 6:], ref_qvel[:, 6:], w.k_velocity),
        "end_effector": end_effector_reward(ee, ref_ee, w.k_end_effector),
        "root": root_reward(qpos[:, :3], ref_qpos[:, :3], qpos[:, 3:7], ref_qpos[:, 3:7], w.k_root_pos, w.k_root_rot),
        "com": com_reward(com_vel, ref_com_vel, w.k_com),
    }
    if w.body > 0:  # logged only where it counts, so the logs of runs without it keep their columns
        terms["body"] = body_position_reward(body_pos, ref_body_pos, w.k_body)
    total = sum(getattr(w, name) * value for name, value in terms.items())
    return total, terms


# ----------------------------------------------------------------------------- termination
def body_distance(body_pos, ref_body_pos) -> tuple[np.ndarray, np.ndarray]:
    """(N,) mean and (N,) max distance (m) between the bodies and their reference."""
    d = np.linalg.norm(body_pos - ref_body_pos, axis=-1)
    return d.mean(axis=-1), d.max(axis=-1)
