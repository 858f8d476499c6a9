import json

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from pdp.character import BALL_JOINTS, BODY_NAMES, JOINT_NAMES, ball_axis_order
from pdp.cli import main
from pdp.motion.bvh import import_bvh, load_bvh, write_bvh
from pdp.motion.io import load_npz
from pdp.motion.skeletons import read_joint_map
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
ROOT_CHANNELS = ("Xposition", "Yposition", "Zposition", "Zrotation", "Xrotation", "Yrotation")
JOINT_CHANNELS = ("Zrotation", "Xrotation", "Yrotation")


def write_skeleton(path, joints, frames, *, channels=None, ends=None, frame_time="0.0333333", encoding="utf-8"):
    """A BVH file of ``joints`` ((name, parent, offset), parents first, depth-first order) with
    ``frames`` (T, channels) in that order. ``channels``: {joint: channel names} (default: 6 on
    the root, 3 rotations elsewhere); ``ends``: {leaf joint: End Site offset} (default: 5 units
    on along the leaf's own bone)."""
    channels, ends = channels or {}, ends or {}
    kids = {}
    for name, parent, _ in joints:
        kids.setdefault(parent, []).append(name)
    offsets = {n: o for n, _, o in joints}
    lines = ["HIERARCHY"]

    def emit(name, depth):
        pad = "  " * depth
        chans = channels.get(name, ROOT_CHANNELS if depth == 0 else JOINT_CHANNELS)
        lines.append(f"{pad}{'ROOT' if depth == 0 else 'JOINT'} {name}")
        lines.append(pad + "{")
        lines.append(f"{pad}  OFFSET {' '.join(f'{v:g}' for v in offsets[name])}")
        lines.append(f"{pad}  CHANNELS {len(chans)} {' '.join(chans)}")
        for k in kids.get(name, []):
            emit(k, depth + 1)
        if name not in kids:
            end = ends.get(name, 5.0 * np.asarray(offsets[name]) / max(np.linalg.norm(offsets[name]), 1e-9))
            offset = " ".join(f"{v:g}" for v in end)
            lines.extend([pad + "  End Site", pad + "  {", f"{pad}    OFFSET {offset}", pad + "  }"])
        lines.append(pad + "}")

    emit(joints[0][0], 0)
    lines += ["MOTION", f"Frames: {len(frames)}", f"Frame Time: {frame_time}"]
    lines += [" ".join(f"{v:g}" for v in row) for row in frames]
    path.write_bytes(("\n".join(lines) + "\n").encode(encoding))
    return path


def _write_cmu_style(path, frames):
    return write_skeleton(path, _JOINTS, frames)


def _sided(renames):
    """Left-side renames of ``_JOINTS`` names, with their right-side twins: in a value, {S} is
    Left/Right and {s} is l/r."""
    out = {}
    for old, new in renames.items():
        for side, s in (("Left", "l"), ("Right", "r")):
            out[old.replace("Left", side)] = new.replace("{S}", side).replace("{s}", s)
    return out


def _variant(renames, links=(), prefix=""):
    """``_JOINTS`` renamed, with zero-length links inserted above some joints ({joint: link})."""
    links = dict(links)
    out = []
    for name, parent, offset in _JOINTS:
        name, parent = renames.get(name, name), renames.get(parent, parent)
        if name in links:
            out.append((links[name], parent, (0, 0, 0)))
            parent = links[name]
        out.append((name, parent, offset))
    return [(prefix + n, None if p is None else prefix + p, o) for n, p, o in out]


CGSPEED_LINKS = {"LeftUpLeg": "LHipJoint", "RightUpLeg": "RHipJoint", "Spine": "LowerBack", "Neck1": "Neck"}
# convention -> (renames of _JOINTS, zero-length links, namespace prefix, End Sites)
VARIANTS = {
    "cgspeed CMU": ({"Neck": "Neck1"}, CGSPEED_LINKS, "", {"Head": (0, 0, 0), "LeftHand": (0, 0, 0)}),
    "reduced CMU (21 joints)": ({"Neck": "Neck1"}, {}, "", {"Head": (0, 0, 0)}),
    "Mixamo": ({"Spine": "Spine1", "Spine1": "Spine2"}, {}, "mixamorig:", {}),
    "bvh11 CMU": ({"Spine": "Chest", "Spine1": "Chest2", **_sided({
        "LeftUpLeg": "{S}Hip", "LeftLeg": "{S}Knee", "LeftFoot": "{S}Ankle", "LeftToeBase": "{S}Toe",
        "LeftShoulder": "{S}Collar", "LeftArm": "{S}Shoulder", "LeftForeArm": "{S}Elbow", "LeftHand": "{S}Wrist"})},
        {"LeftHip": "LHipJoint", "RightHip": "RHipJoint"}, "", {}),
    "Daz-friendly CMU": ({"Hips": "hip", "Spine": "abdomen", "Spine1": "chest", "Neck": "neck", "Head": "head",
                          **_sided({"LeftUpLeg": "{s}Thigh", "LeftLeg": "{s}Shin", "LeftFoot": "{s}Foot",
                                    "LeftToeBase": "{s}Toe", "LeftShoulder": "{s}Collar", "LeftArm": "{s}Shldr",
                                    "LeftForeArm": "{s}ForeArm", "LeftHand": "{s}Hand"})}, {}, "", {}),
    "generic": ({"Spine1": "Spine3", **_sided({
        "LeftUpLeg": "{S}Hip", "LeftLeg": "{S}Knee", "LeftFoot": "{S}Ankle", "LeftShoulder": "{S}Clavicle",
        "LeftArm": "{S}Shoulder", "LeftForeArm": "{S}Elbow", "LeftHand": "{S}Wrist"})},
        {"Spine3": "Spine2", "Spine": "Spine1"}, "", {}),
}


def _walk_frames(n_joints):
    """3 frames: hips 95 cm up walking 1 m towards +Z (the file's forward), all joints at rest."""
    frames = np.zeros((3, 6 + 3 * (n_joints - 1)))
    frames[:, 1] = 95.0
    frames[:, 2] = [0.0, 50.0, 100.0]
    return frames


@pytest.mark.parametrize("convention", list(VARIANTS))
def test_a_t_pose_skeleton_of_each_convention_retargets(tmp_path, convention):
    renames, links, prefix, ends = VARIANTS[convention]
    joints = _variant(renames, links, prefix)
    names = [n for n, _, _ in joints]
    frames = _walk_frames(len(joints))
    knee = prefix + renames.get("LeftLeg", "LeftLeg")
    frames[2, 6 + 3 * (names.index(knee) - 1) + 1] = 60.0  # Xrotation of the left knee: flexion
    ends = {prefix + k: v for k, v in ends.items()}
    found = import_bvh(write_skeleton(tmp_path / "t_pose.bvh", joints, frames, ends=ends))
    assert found.convention == convention
    assert (found.up, found.forward) == ("+Y", "+Z")
    clip = found.clip
    # Facing: the source's +Z is our +x; scale from the leg length (82 cm -> our 0.83 m).
    step = clip.root_pos[1] - clip.root_pos[0]
    assert step[0] == pytest.approx(0.5 * 0.831416 / 0.82, rel=1e-3) and abs(step[1]) < 1e-9
    assert found.scale == pytest.approx(0.831416 / 82, rel=1e-3)
    assert np.degrees(clip.joints[2, J["left_knee"]]) == pytest.approx(-60.0, abs=0.5)
    assert abs(clip.joints[1, J["left_knee"]]) < 1e-6
    # The T-pose arms come out horizontal, the left hand at +y; the head stays upright.
    pos = clip.body_pos[0]
    shoulder, wrist = pos[B["left_shoulder"]], pos[B["left_wrist"]]
    assert abs(wrist[2] - shoulder[2]) < 0.01 and wrist[1] - shoulder[1] > 0.5
    assert np.abs(clip.joints[0, [J[n] for n in JOINT_NAMES if n.startswith("neck")]]).max() < 1e-6


def test_a_zero_length_bone_folds_into_its_parent(tmp_path):
    """cgspeed's Head ends in a zero End Site: it keeps our rest pose relative to the chest, so a
    turn of the file's head turns ours by the same angle."""
    renames, links, _, ends = VARIANTS["cgspeed CMU"]
    joints = _variant(renames, links)
    frames = np.zeros((2, 6 + 3 * (len(joints) - 1)))
    frames[:, 1] = 95.0
    head = [n for n, _, _ in joints].index("Head")
    frames[1, 6 + 3 * (head - 1) + 2] = 30.0  # Yrotation: the head turns left about the vertical
    clip = load_bvh(write_skeleton(tmp_path / "head.bvh", joints, frames, ends=ends))
    turned = Rotation.from_euler(ball_axis_order("neck").upper(), clip.joints[1, [J[n] for n in BALL_JOINTS["neck"]]])
    assert np.degrees(turned.magnitude()) == pytest.approx(30.0, abs=0.1)
    assert turned.as_rotvec()[2] == pytest.approx(np.radians(30.0), abs=1e-3)


def test_a_z_up_file_imports_like_its_y_up_twin(tmp_path):
    frames = _walk_frames(len(_JOINTS))
    frames[2, 6 + 3 * 1 + 1] = 60.0  # the left knee's Xrotation (an X turn is the same in both frames)
    y_up = import_bvh(write_skeleton(tmp_path / "y.bvh", _JOINTS, frames))
    # Turned +90 degrees about X: Y up becomes Z up, +Z forward becomes -Y.
    turn = np.array([[1, 0, 0], [0, 0, -1], [0, 1, 0]])
    z_frames = frames.copy()
    z_frames[:, :3] = frames[:, :3] @ turn.T
    z_up = import_bvh(write_skeleton(tmp_path / "z.bvh", [(n, p, turn @ o) for n, p, o in _JOINTS], z_frames))
    assert (z_up.up, z_up.forward) == ("+Z", "-Y")
    np.testing.assert_allclose(z_up.clip.body_pos, y_up.clip.body_pos, atol=1e-9)


def test_a_user_map_drives_a_skeleton_no_convention_knows(tmp_path, capsys):
    odd = {n: f"jnt_{i:02d}" for i, (n, _, _) in enumerate(_JOINTS)}
    joints = _variant(odd)
    frames = _walk_frames(len(_JOINTS))
    frames[1, 6 + 3 * 1 + 1] = 40.0
    path = write_skeleton(tmp_path / "odd.bvh", joints, frames)
    code = main(["import", str(path), "--out", str(tmp_path / "odd.npz")])
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1
    assert "odd.bvh" in err and "no joint for" in err and "left_knee" in err and "--map map.json" in err
    limbs = {"hip": "UpLeg", "knee": "Leg", "ankle": "Foot", "shoulder": "Arm", "elbow": "ForeArm", "wrist": "Hand"}
    ours = {"pelvis": "Hips", "chest": "Spine1", "neck": "Head",
            **{f"{side}_{b}": f"{side.capitalize()}{j}" for side in ("left", "right") for b, j in limbs.items()}}
    (tmp_path / "map.json").write_text(json.dumps({body: odd[joint] for body, joint in ours.items()}))
    code = main(["import", str(path), "--out", str(tmp_path / "odd.npz"), "--map", str(tmp_path / "map.json"),
                 "--preview", str(tmp_path / "preview.bvh")])
    out = capsys.readouterr().out
    assert code == 0
    assert "user map skeleton; up +Y, forward +Z; scale 0.0101" in out and "preview.bvh" in out
    clip = load_npz(tmp_path / "odd.npz")
    twin = load_bvh(write_skeleton(tmp_path / "named.bvh", _JOINTS, frames))
    np.testing.assert_allclose(clip.body_pos, twin.body_pos, atol=1e-9)
    preview = load_bvh(tmp_path / "preview.bvh")
    assert np.abs(preview.body_pos - clip.body_pos).max() < 1e-3


def test_a_bad_map_says_what_is_wrong(tmp_path):
    frames = _walk_frames(len(_JOINTS))
    path = write_skeleton(tmp_path / "cmu.bvh", _JOINTS, frames)
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"pelvis": "Hips", "tail": "Spine"}))
    with pytest.raises(ClipError, match=r"bad.json: tail is not bodies? of ours"):
        import_bvh(path, mapping=read_joint_map(bad))
    bad.write_text(json.dumps({"pelvis": "Hips"}))
    with pytest.raises(ClipError, match="cmu.bvh: the map names no joint for chest"):
        import_bvh(path, mapping=read_joint_map(bad))
    full = {b: "Hips" for b in BODY_NAMES}
    full["left_knee"] = "Knee_L"
    with pytest.raises(ClipError, match=r"cmu.bvh: the map names joints the file does not have: left_knee -> 'Knee_L'"):
        import_bvh(path, mapping=full)
    bad.write_text("{not json")
    with pytest.raises(ClipError, match="bad.json: not a JSON map"):
        read_joint_map(bad)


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
