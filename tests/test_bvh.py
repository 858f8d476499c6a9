import numpy as np
import pytest

from pdp.character import BODY_NAMES, JOINT_NAMES
from pdp.motion.bvh import load_bvh, write_bvh
from pdp.motion.clip import ClipError
from pdp.motion.kinematics import ForwardKinematics
from pdp.motion.library import MotionLibrary

B = {n: i for i, n in enumerate(BODY_NAMES)}
J = {n: i for i, n in enumerate(JOINT_NAMES)}


@pytest.mark.parametrize("name", ["walk", "cartwheel", "dance_a"])
def test_round_trip_through_bvh_within_a_millimetre(tmp_path, name):
    clip = MotionLibrary.default().get(name)
    back = load_bvh(write_bvh(clip, tmp_path / f"{name}.bvh"))
    assert back.num_frames == clip.num_frames and abs(back.fps - clip.fps) < 1e-3
    assert np.abs(back.body_pos - clip.body_pos).max() < 1e-3


def test_cmu_walk_walks(cmu_walk):
    clip = load_bvh(cmu_walk)
    assert abs(clip.fps - 120.0) < 0.1
    travel = clip.root_pos[-1, 0] - clip.root_pos[0, 0]
    assert travel > 1.0  # forward is +x
    feet = ForwardKinematics().foot_heights(clip.qpos)
    assert -0.01 < feet.min() < 0.01  # put on the floor
    # Over the walking part, stance alternates between the feet.
    walking = feet[500:800]
    stance = np.where(walking[:, 0] < walking[:, 1], "L", "R")
    switches = np.count_nonzero(stance[1:] != stance[:-1])
    assert switches >= 4
    assert 0.2 < np.mean(stance == "L") < 0.8


# A CMU-style skeleton (cgspeed naming) in a T-pose, centimetres, Y up, facing +Z.
_JOINTS = [  # name, parent, offset
    ("Hips", None, (0, 0, 0)),
    ("LeftUpLeg", "Hips", (9, -8, 0)), ("LeftLeg", "LeftUpLeg", (0, -42, 0)), ("LeftFoot", "LeftLeg", (0, -40, 0)),
    ("LeftToeBase", "LeftFoot", (0, -5, 12)),
    ("RightUpLeg", "Hips", (-9, -8, 0)), ("RightLeg", "RightUpLeg", (0, -42, 0)), ("RightFoot", "RightLeg", (0, -40, 0)),
    ("RightToeBase", "RightFoot", (0, -5, 12)),
    ("Spine", "Hips", (0, 10, 0)), ("Spine1", "Spine", (0, 15, 0)), ("Neck", "Spine1", (0, 20, 0)),
    ("Head", "Neck", (0, 8, 0)),
    ("LeftShoulder", "Spine1", (5, 17, 0)), ("LeftArm", "LeftShoulder", (12, 0, 0)),
    ("LeftForeArm", "LeftArm", (28, 0, 0)), ("LeftHand", "LeftForeArm", (25, 0, 0)),
    ("RightShoulder", "Spine1", (-5, 17, 0)), ("RightArm", "RightShoulder", (-12, 0, 0)),
    ("RightForeArm", "RightArm", (-28, 0, 0)), ("RightHand", "RightForeArm", (-25, 0, 0)),
]


def _write_cmu_style(path, frames):
    lines = ["HIERARCHY"]
    kids = {}
    for name, parent, _ in _JOINTS:
        kids.setdefault(parent, []).append(name)
    offsets = {n: o for n, _, o in _JOINTS}

    def emit(name, depth):
        pad = "  " * depth
        lines.append(f"{pad}{'ROOT' if depth == 0 else 'JOINT'} {name}")
        lines.append(pad + "{")
        lines.append(f"{pad}  OFFSET {' '.join(map(str, offsets[name]))}")
        lines.append(f"{pad}  CHANNELS " + ("6 Xposition Yposition Zposition " if depth == 0 else "3 ")
                     + "Zrotation Xrotation Yrotation")
        for k in kids.get(name, []):
            emit(k, depth + 1)
        if name not in kids:
            lines.extend([pad + "  End Site", pad + "  {", pad + "    OFFSET 0 -5 0", pad + "  }"])
        lines.append(pad + "}")

    emit("Hips", 0)
    lines += ["MOTION", f"Frames: {len(frames)}", "Frame Time: 0.0333333"]
    lines += [" ".join(f"{v:g}" for v in row) for row in frames]
    path.write_text("\n".join(lines) + "\n")


def test_a_t_pose_cmu_skeleton_retargets(tmp_path):
    n_channels = 6 + 3 * (len(_JOINTS) - 1)
    frames = np.zeros((3, n_channels))
    frames[:, 1] = 95.0  # hips height (cm)
    frames[:, 2] = [0.0, 50.0, 100.0]  # walking 1 m towards +Z (its forward)
    col = {name: 6 + 3 * (i - 1) for i, (name, _, _) in enumerate(_JOINTS) if i > 0}
    frames[2, col["LeftLeg"] + 1] = 60.0  # Xrotation of the left knee: flexion
    path = tmp_path / "cmu_style.bvh"
    _write_cmu_style(path, frames)
    clip = load_bvh(path)
    # Facing: the source's +Z is our +x; scale from the leg length (82 cm -> our 0.83 m).
    step = clip.root_pos[1] - clip.root_pos[0]
    assert step[0] == pytest.approx(0.5 * 0.831416 / 0.82, rel=1e-3) and abs(step[1]) < 1e-9
    assert np.degrees(clip.joints[2, J["left_knee"]]) == pytest.approx(-60.0, abs=0.5)
    assert abs(clip.joints[1, J["left_knee"]]) < 1e-6
    # The T-pose arms come out horizontal, the left hand at +y.
    pos = clip.body_pos[0]
    shoulder, wrist = pos[B["left_shoulder"]], pos[B["left_wrist"]]
    assert abs(wrist[2] - shoulder[2]) < 0.01 and wrist[1] - shoulder[1] > 0.5


def test_unmappable_and_malformed_bvh_give_clear_errors(tmp_path):
    path = tmp_path / "robot.bvh"
    path.write_text("HIERARCHY\nROOT base\n{\n OFFSET 0 0 0\n CHANNELS 3 Xposition Yposition Zposition\n"
                    " End Site\n {\n  OFFSET 0 1 0\n }\n}\nMOTION\nFrames: 2\nFrame Time: 0.1\n0 0 0\n0 0 1\n")
    with pytest.raises(ClipError, match=r"robot.bvh: no skeleton naming.*no joint for .*left_hip.*--map map.json"):
        load_bvh(path)
    bad = tmp_path / "bad.bvh"
    bad.write_text("HIERARCHY\nROOT Hips\n{\n OFFSET 0 0 zero\n}\n")
    with pytest.raises(ClipError, match="bad.bvh:4"):
        load_bvh(bad)
    short = tmp_path / "short.bvh"
    _write_cmu_style(short, np.zeros((2, 6 + 3 * (len(_JOINTS) - 1))))
    short.write_text(short.read_text().replace("Frames: 2", "Frames: 5"))
    with pytest.raises(ClipError, match="short.bvh: .Frames: 5. but the file ends after 2 frames"):
        load_bvh(short)
    (tmp_path / "plain.bvh").write_text("hello")
    with pytest.raises(ClipError, match="plain.bvh: not a BVH"):
        load_bvh(tmp_path / "plain.bvh")
