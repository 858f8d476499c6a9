"""AMASS ``.npz`` motions (SMPL / SMPL-H / SMPL-X axis-angle ``poses`` and ``trans``).

AMASS stores, per frame, the axis-angle rotation of each SMPL joint relative to its parent
(``poses``: 3 values per joint, the first 22 are the body) and the root translation (``trans``,
metres) in a z-up world. The SMPL rest pose is a T-pose in the body frame (x left, y up,
z forward). No SMPL model file ships here, so the rest skeleton below is an approximate
adult SMPL body written for this project; only its bone directions and leg length are used.
"""

from __future__ import annotations

import zipfile
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from pdp.motion.clip import ClipError, MotionClip
from pdp.motion.retarget import PosedSkeleton, our_leg_length, retarget

SMPL_JOINTS = (
    "pelvis", "l_hip", "r_hip", "spine1", "l_knee", "r_knee", "spine2", "l_ankle", "r_ankle",
    "spine3", "l_foot", "r_foot", "neck", "l_collar", "r_collar", "head", "l_shoulder",
    "r_shoulder", "l_elbow", "r_elbow", "l_wrist", "r_wrist",
)
SMPL_PARENTS = (-1, 0, 0, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 9, 9, 12, 13, 14, 16, 17, 18, 19)
# Approximate rest offsets from the parent joint (metres, SMPL body frame: x left, y up, z fwd).
SMPL_OFFSETS = np.array([
    (0.0, 0.0, 0.0), (0.06, -0.09, -0.01), (-0.06, -0.09, -0.01), (0.0, 0.11, -0.02),
    (0.04, -0.38, 0.0), (-0.04, -0.38, 0.0), (0.0, 0.13, 0.0), (-0.01, -0.40, -0.04),
    (0.01, -0.40, -0.04), (0.0, 0.05, 0.02), (0.03, -0.06, 0.12), (-0.03, -0.06, 0.12),
    (0.0, 0.21, -0.03), (0.08, 0.12, -0.01), (-0.08, 0.12, -0.01), (0.0, 0.09, 0.05),
    (0.12, 0.05, -0.01), (-0.12, 0.05, -0.01), (0.26, -0.01, -0.02), (-0.26, -0.01, -0.02),
    (0.25, 0.01, 0.0), (-0.25, 0.01, 0.0),
])
SMPL_MAPPING = {
    "pelvis": "pelvis", "chest": "spine3", "neck": "head",
    "left_hip": "l_hip", "left_knee": "l_knee", "left_ankle": "l_ankle",
    "right_hip": "r_hip", "right_knee": "r_knee", "right_ankle": "r_ankle",
    "left_shoulder": "l_shoulder", "left_elbow": "l_elbow",
    "right_shoulder": "r_shoulder", "right_elbow": "r_elbow",
}
# The far end of each mapped joint's bone (a joint, or a rest direction in the SMPL frame).
_BONE_END = {
    "spine3": "neck", "head": (0.0, 1.0, 0.0), "l_hip": "l_knee", "l_knee": "l_ankle",
    "l_ankle": "l_foot", "r_hip": "r_knee", "r_knee": "r_ankle", "r_ankle": "r_foot",
    "l_shoulder": "l_elbow", "l_elbow": "l_wrist", "r_shoulder": "r_elbow", "r_elbow": "r_wrist",
}
# Our canonical frame (x forward, y left, z up) -> SMPL body frame (x left, y up, z forward).
OURS_TO_SMPL = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0]])


def _read(path: Path) -> tuple[np.ndarray, np.ndarray, float]:
    try:
        data = np.load(path, allow_pickle=False)
    except FileNotFoundError:
        raise ClipError(f"{path}: no such file") from None
    except (zipfile.BadZipFile, ValueError, OSError) as e:
        raise ClipError(f"{path}: not an AMASS .npz file ({e})") from None
    for key in ("poses", "trans"):
        if key not in data:
            raise ClipError(f"{path}: an AMASS file needs '{key}'; it has {', '.join(data.files) or 'nothing'}")
    poses, trans = np.asarray(data["poses"], dtype=np.float64), np.asarray(data["trans"], dtype=np.float64)
    fps_key = next((k for k in ("mocap_framerate", "mocap_frame_rate", "fps") if k in data), None)
    if fps_key is None:
        raise ClipError(f"{path}: no frame rate ('mocap_framerate' or 'fps')")
    fps = float(data[fps_key])
    if poses.ndim != 2 or poses.shape[1] < 66 or poses.shape[1] % 3:
        raise ClipError(f"{path}: 'poses' must be (T, 3 x joints) with at least 22 joints, got {poses.shape}")
    if trans.shape != (len(poses), 3):
        raise ClipError(f"{path}: 'trans' must be (T, 3) like 'poses', got {trans.shape}")
    if not (np.all(np.isfinite(poses)) and np.all(np.isfinite(trans))):
        raise ClipError(f"{path}: 'poses' or 'trans' holds NaN or infinite values")
    return poses, trans, fps


def load_amass(path: str | Path, *, name: str | None = None, scale: float | None = None,
               floor: str = "contacts") -> MotionClip:
    """Read an AMASS npz as a clip on our character, put on the floor as ``import_bvh``'s
    ``floor`` says ("contacts": under its contacts frame by frame; "lowest": one shift)."""
    path = Path(path)
    if floor not in ("contacts", "lowest"):
        raise ClipError(f"{path}: floor must be 'contacts' or 'lowest', got {floor!r}")
    poses, trans, fps = _read(path)
    t, j = len(poses), len(SMPL_JOINTS)
    local = [Rotation.from_rotvec(poses[:, 3 * k : 3 * k + 3]) for k in range(j)]
    rest = np.zeros((j, 3))
    world_rot: list[Rotation] = []
    pos = np.zeros((t, j, 3))
    for k, parent in enumerate(SMPL_PARENTS):
        if parent < 0:
            world_rot.append(local[k])
            pos[:, k] = trans
        else:
            rest[k] = rest[parent] + SMPL_OFFSETS[k]
            world_rot.append(world_rot[parent] * local[k])
            pos[:, k] = pos[:, parent] + world_rot[parent].apply(SMPL_OFFSETS[k])
    base = Rotation.from_matrix(OURS_TO_SMPL)
    rebased = [r * base for r in world_rot]  # acts on our canonical rest frame
    rest_ours = rest @ OURS_TO_SMPL  # row vectors: OURS_TO_SMPL.T @ p
    bone_dirs = {}
    for s, end in _BONE_END.items():
        k = SMPL_JOINTS.index(s)
        v = rest_ours[SMPL_JOINTS.index(end)] - rest_ours[k] if isinstance(end, str) else np.asarray(end) @ OURS_TO_SMPL
        bone_dirs[s] = v / np.linalg.norm(v)
    if scale is None:
        leg = np.linalg.norm(SMPL_OFFSETS[4]) + np.linalg.norm(SMPL_OFFSETS[7])
        scale = our_leg_length() / leg
    skel = PosedSkeleton(names=list(SMPL_JOINTS), rotations=rebased, positions=pos, bone_dirs=bone_dirs, fps=fps)
    clip = retarget(skel, SMPL_MAPPING, scale=scale, name=name or path.stem, source=str(path), hips=("l_hip", "r_hip"))
    return clip.on_contact_floor() if floor == "contacts" else clip.on_floor()
