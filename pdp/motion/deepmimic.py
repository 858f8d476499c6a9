"""DeepMimic ``humanoid3d`` motion files (the default library, shipped in ``pybullet_data``).

A file is JSON ``{"Loop": "wrap"|"none", "Frames": [[44 floats], ...]}``. One frame: duration
(s), root position (3), root quaternion (w x y z), chest, neck, right hip (quaternions), right
knee (angle), right ankle, right shoulder (quaternions), right elbow (angle), then the left
hip, knee, ankle, shoulder and elbow. Y is up and the character faces +x.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from pdp.motion.clip import ClipError, MotionClip
from pdp.motion.kinematics import hinges_from_local, unwrap_joints
from pdp.motion.rotations import rot_from_wxyz, wxyz

FRAME_SIZE = 44
# (body, number of values) in file order after the root.
_LAYOUT = (
    ("chest", 4), ("neck", 4),
    ("right_hip", 4), ("right_knee", 1), ("right_ankle", 4), ("right_shoulder", 4), ("right_elbow", 1),
    ("left_hip", 4), ("left_knee", 1), ("left_ankle", 4), ("left_shoulder", 4), ("left_elbow", 1),
)
# y up -> z up: +90 deg about x, (x, y, z) -> (x, -z, y).
Y_UP_TO_Z_UP = Rotation.from_euler("x", 90, degrees=True)
DEFAULT_CLIPS = (
    "backflip", "cartwheel", "crawl", "dance_a", "dance_b", "getup_facedown", "getup_faceup",
    "jump", "kick", "punch", "roll", "run", "spin", "spinkick", "walk",
)


def default_motion_dir() -> Path:
    """Folder of the DeepMimic clips inside the installed ``pybullet_data`` package."""
    try:
        import pybullet_data
    except ImportError as e:  # pragma: no cover - a dependency of the package
        raise ClipError("the default clips need the 'pybullet' package: pip install pybullet") from e
    return Path(pybullet_data.getDataPath()) / "data" / "motions"


def default_clip_path(name: str) -> Path:
    return default_motion_dir() / f"humanoid3d_{name}.txt"


def _read_frames(path: Path) -> tuple[np.ndarray, bool]:
    try:
        doc = json.loads(Path(path).read_text())
    except FileNotFoundError:
        raise ClipError(f"{path}: no such file") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise ClipError(f"{path}: not a DeepMimic motion file (invalid JSON: {e})") from None
    if not isinstance(doc, dict) or "Frames" not in doc:
        raise ClipError(f"{path}: not a DeepMimic motion file (no 'Frames' list)")
    try:
        frames = np.asarray(doc["Frames"], dtype=np.float64)
    except (TypeError, ValueError):
        raise ClipError(f"{path}: 'Frames' must be a list of lists of numbers") from None
    if frames.ndim != 2 or frames.shape[1] != FRAME_SIZE or len(frames) < 2:
        raise ClipError(f"{path}: expected at least 2 frames of {FRAME_SIZE} numbers, got shape {frames.shape}")
    if not np.all(np.isfinite(frames)):
        raise ClipError(f"{path}: frames hold NaN or infinite values")
    if frames[0, 0] <= 0:
        raise ClipError(f"{path}: the first frame's duration must be positive, got {frames[0, 0]}")
    return frames, doc.get("Loop", "none") == "wrap"


def load_deepmimic(path: str | Path, *, name: str | None = None, lift: bool = True) -> MotionClip:
    """Read a DeepMimic motion file as a clip on our character.

    The clips' root heights fit our skeleton as they are (no global offset); with ``lift``,
    frames whose feet or hands sink into the floor (up to 9 cm at the landings of run, jump
    and spinkick) are raised by the depth they sink (``MotionClip.lifted_above_floor``).
    """
    path = Path(path)
    frames, loop = _read_frames(path)
    fps = 1.0 / frames[0, 0]
    root_pos = frames[:, 1:4] @ Y_UP_TO_Z_UP.as_matrix().T
    convert = lambda q: Y_UP_TO_Z_UP * rot_from_wxyz(q) * Y_UP_TO_Z_UP.inv()  # noqa: E731
    root_quat = wxyz(convert(frames[:, 4:8]))
    local, i = {}, 8
    for body, size in _LAYOUT:
        if size == 4:
            local[body] = convert(frames[:, i : i + 4])
        else:  # knee/elbow angle about DeepMimic's local z, which is our -y hinge axis
            local[body] = Rotation.from_rotvec(np.outer(frames[:, i], [0.0, -1.0, 0.0]))
        i += size
    joints = unwrap_joints(hinges_from_local(local))
    if name is None:
        name = path.stem.removeprefix("humanoid3d_")
    clip = MotionClip(name=name, fps=fps, root_pos=root_pos, root_quat=root_quat, joints=joints,
                      loop=loop, source=str(path))
    if loop:
        clip = clip.looped_seamlessly()
    return clip.lifted_above_floor() if lift else clip
