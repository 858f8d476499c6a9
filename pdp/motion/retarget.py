"""Retargeting a posed source skeleton onto our character by a joint mapping and a scale.

The source is given as the world rotation of each source joint, re-based so that it acts on
vectors of the source's rest pose expressed in our canonical frame (x forward, y left, z up),
plus rest joint positions in that frame. Each mapped joint of ours takes the world rotation of
its source joint times a fixed rest alignment: the smallest rotation taking our rest bone
direction onto the source's rest bone direction (a T-pose source drives our arms-down rest
pose correctly); a source bone of zero length takes its parent's alignment instead, so no
rotation is ever sought between zero vectors. Local rotations follow from the parents; knees and elbows keep the twist
about their hinge axis.
"""

from __future__ import annotations

import dataclasses

import numpy as np
from scipy.spatial.transform import Rotation

from pdp.character import BODIES, JOINT_NAMES
from pdp.motion.clip import ClipError, MotionClip
from pdp.motion.kinematics import ForwardKinematics, ROTATING_BODIES, hinges_from_local, unwrap_joints
from pdp.motion.rotations import align, wxyz

_PARENT = {b.name: b.parent for b in BODIES}
# Where each of our rotating joints' rest bone points: the body at the far end of the bone,
# or a point in the body frame (ankle: the ball of the foot; neck: the top of the head).
BONE_END = {
    "chest": "neck", "neck": (0.0, 0.0, 0.25),
    "right_shoulder": "right_elbow", "left_shoulder": "left_elbow",
    "right_elbow": "right_wrist", "left_elbow": "left_wrist",
    "right_hip": "right_knee", "left_hip": "left_knee",
    "right_knee": "right_ankle", "left_knee": "left_ankle",
    "right_ankle": (0.13, 0.0, -0.045), "left_ankle": (0.13, 0.0, -0.045),
}


def our_rest_positions() -> dict[str, np.ndarray]:
    """World positions of our bodies in the rest pose (pelvis at the origin)."""
    q = np.zeros(7 + len(JOINT_NAMES))
    q[3] = 1.0
    pos = ForwardKinematics().body_pos(q)[0]
    return {b.name: pos[i] for i, b in enumerate(BODIES)}


def our_bone_directions() -> dict[str, np.ndarray]:
    rest = our_rest_positions()
    out = {}
    for body, end in BONE_END.items():
        v = rest[end] - rest[body] if isinstance(end, str) else np.array(end)
        out[body] = v / np.linalg.norm(v)
    return out


def our_leg_length() -> float:
    rest = our_rest_positions()
    return float(np.linalg.norm(rest["left_knee"] - rest["left_hip"]) + np.linalg.norm(rest["left_ankle"] - rest["left_knee"]))


@dataclasses.dataclass
class PosedSkeleton:
    """A source motion, ready to retarget.

    Attributes:
        names: source joint names.
        rotations: (T, J) world rotations re-based to act on our canonical rest frame.
        positions: (T, J, 3) world joint positions, source units, our world frame (z up).
        bone_dirs: {source joint: (3,) rest bone direction in our canonical frame, or None for
            a zero-length bone, which then keeps its parent's rest alignment}.
        fps: frame rate.
    """

    names: list[str]
    rotations: list[Rotation]
    positions: np.ndarray
    bone_dirs: dict[str, np.ndarray | None]
    fps: float

    def index(self, name: str) -> int:
        return self.names.index(name)


def retarget(src: PosedSkeleton, mapping: dict[str, str], *, scale: float, name: str,
             source: str, hips: tuple[str, str]) -> MotionClip:
    """Our clip from a posed source skeleton.

    Args:
        mapping: our rotating body (plus "pelvis") -> source joint name.
        scale: metres of ours per source unit.
        hips: the source's (left, right) thigh joints; our pelvis sits at their midpoint.
    """
    missing = [b for b in ("pelvis", *ROTATING_BODIES) if b not in mapping]
    if missing:
        raise ClipError(f"{source}: the joint mapping has no source joint for {', '.join(missing)}")
    ours = our_bone_directions()
    world: dict[str, Rotation] = {"pelvis": src.rotations[src.index(mapping["pelvis"])]}
    rest_align: dict[str, Rotation] = {"pelvis": Rotation.identity()}
    for body in ROTATING_BODIES:  # parents come first
        s = mapping[body]
        d = src.bone_dirs.get(s)
        if d is None:  # a zero-length source bone: it keeps our rest pose relative to its parent
            rest_align[body] = rest_align[_PARENT[body]]
        elif np.all(np.isfinite(d)) and np.linalg.norm(d) > 0:
            rest_align[body] = align(ours[body], d)
        else:
            raise ClipError(f"{source}: joint {s} has no usable rest direction ({d}); "
                            "pass None for a zero-length bone")
        world[body] = src.rotations[src.index(s)] * rest_align[body]
    local = {b: world[_PARENT[b]].inv() * world[b] for b in ROTATING_BODIES}
    joints = unwrap_joints(hinges_from_local(local))
    mid = 0.5 * (src.positions[:, src.index(hips[0])] + src.positions[:, src.index(hips[1])])
    return MotionClip(name=name, fps=src.fps, root_pos=mid * scale, root_quat=wxyz(world["pelvis"]),
                      joints=joints, loop=False, source=source)
