"""Every BVH file under ../shared/data/bvh imports onto our character and keeps its motion.

The files are public mocap releases (cgspeed, reduced 21-joint and bvh11 CMU); they live
outside the project and are never committed, so each test skips where the folder is absent.
"Root height" is the hips' median height above the floor over the clip, in the file (floor: its
lowest joint over the clip) and in our clip (floor: z = 0).
"""

from __future__ import annotations

import numpy as np
import pytest

from conftest import SHARED
from pdp.character import BODY_NAMES, NQ
from pdp.motion.bvh import import_bvh, load_bvh, parse_bvh, source_pose, write_bvh
from pdp.motion.kinematics import ForwardKinematics

BVH_DIR = SHARED / "data" / "bvh"
FILES = sorted(BVH_DIR.rglob("*.bvh")) if BVH_DIR.is_dir() else []
TOLERANCE = 0.10  # the bar: travel and vertical range within 10 % of the file's own


def _file_param():
    if not FILES:
        return [pytest.param(None, marks=pytest.mark.skip(reason=f"{BVH_DIR} is absent (it lives in ../shared)"))]
    return [pytest.param(f, id=str(f.relative_to(BVH_DIR))) for f in FILES]


def test_the_corpus_holds_the_eight_real_files():
    if not (BVH_DIR / "real").is_dir():
        pytest.skip(f"{BVH_DIR / 'real'} is absent")
    assert len(list((BVH_DIR / "real").glob("*.bvh"))) == 8


def _axis(label: str) -> np.ndarray:
    """A signed file axis ("-Z") as a unit vector."""
    v = np.zeros(3)
    v["XYZ".index(label[1])] = 1.0 if label[0] == "+" else -1.0
    return v


def _file_hips(path, mapping):
    """(T, 3) midpoint of the file's hip joints, in its own frame and units."""
    bvh = parse_bvh(path)
    _, pos = source_pose(bvh)
    hips = [bvh.names.index(mapping[b]) for b in ("left_hip", "right_hip")]
    return pos[:, hips].mean(axis=1), pos


def _leg(bvh, mapping) -> float:
    """The file's left leg length (hip to knee to ankle) in its rest pose, from the OFFSETs."""
    rest = np.zeros((len(bvh.joints), 3))
    for j, joint in enumerate(bvh.joints):
        rest[j] = (rest[joint.parent] if joint.parent >= 0 else 0.0) + joint.offset
    hip, knee, ankle = (rest[bvh.names.index(mapping[f"left_{b}"])] for b in ("hip", "knee", "ankle"))
    return float(np.linalg.norm(knee - hip) + np.linalg.norm(ankle - knee))


def _our_leg() -> float:
    pos = ForwardKinematics().body_pos(np.r_[np.zeros(3), 1.0, np.zeros(NQ - 4)])[0]
    hip, knee, ankle = (pos[BODY_NAMES.index(f"left_{b}")] for b in ("hip", "knee", "ankle"))
    return float(np.linalg.norm(knee - hip) + np.linalg.norm(ankle - knee))


@pytest.mark.parametrize("path", _file_param())
def test_a_real_file_imports_with_its_motion_kept(path, tmp_path):
    found = import_bvh(path, floor="lowest")  # the file's heights kept exactly, its floor's drift too
    clip, bvh = found.clip, parse_bvh(path)
    assert clip.num_frames == len(bvh.motion)
    assert clip.fps == pytest.approx(1.0 / bvh.frame_time, rel=1e-9)

    feet = ForwardKinematics().foot_heights(clip.qpos)
    assert abs(feet.min()) < 0.03  # a foot touches the floor at its lowest

    up, forward = _axis(found.up), _axis(found.forward)
    left = np.cross(up, forward)
    hips, joints = _file_hips(path, found.mapping)
    floor = (joints @ up).min()
    height_file = np.median(hips @ up - floor)
    height_ours = np.median(clip.root_pos[:, 2])
    # The hips' path over the ground, in root heights: (forward, left) of the file, our (x, y).
    path_file = np.stack([(hips - hips[0]) @ forward, (hips - hips[0]) @ left], axis=1) / height_file
    path_ours = (clip.root_pos[:, :2] - clip.root_pos[0, :2]) / height_ours
    reach = np.linalg.norm(path_file, axis=1).max()
    assert np.linalg.norm(path_ours - path_file, axis=1).max() <= TOLERANCE * reach
    net = path_file[-1, 0]
    assert abs(path_ours[-1, 0] - net) <= TOLERANCE * max(abs(net), reach)
    # The scale: the hips stand as high over the leg length as the file's do, and (the scale
    # being leg over leg) they travel exactly as many leg lengths.
    leg_file = _leg(bvh, found.mapping)
    assert height_ours / _our_leg() == pytest.approx(height_file / leg_file, rel=TOLERANCE)
    strides = (hips - hips[0]) @ np.stack([forward, left], axis=1) / leg_file
    np.testing.assert_allclose((clip.root_pos[:, :2] - clip.root_pos[0, :2]) / _our_leg(), strides, atol=1e-6)
    vertical_file = np.ptp(hips @ up) / height_file
    vertical_ours = np.ptp(clip.root_pos[:, 2]) / height_ours
    assert vertical_ours == pytest.approx(vertical_file, rel=TOLERANCE)

    back = load_bvh(write_bvh(clip, tmp_path / "export.bvh"))
    assert back.num_frames == clip.num_frames
    assert np.abs(back.body_pos - clip.body_pos).max() < 1e-3


@pytest.mark.parametrize(("name", "convention"), [
    ("real/cmu_02_01_walk.bvh", "cgspeed CMU"), ("real/z_walk.bvh", "reduced CMU (21 joints)"),
    ("cmu_131_01_walk.bvh", "bvh11 CMU"),
])
def test_each_release_is_read_as_its_own_convention(name, convention):
    path = BVH_DIR / name
    if not path.exists():
        pytest.skip(f"{path} is absent (it lives in ../shared)")
    found = import_bvh(path)
    assert found.convention == convention
    assert (found.up, found.forward) == ("+Y", "+Z")
    # cgspeed's Head ends in a zero-length End Site; the import gives it its parent's alignment.
    assert np.all(np.isfinite(found.clip.joints))


def test_the_sandbox_plays_every_real_file_in_its_kinematic_viewer(tmp_path):
    """The visual check: each file, added with --clip-file, plays in the kinematic viewer: the
    clip picker holds it, its time runs, and the character stands on the floor as it moves."""
    if not FILES:
        pytest.skip(f"{BVH_DIR} is absent (it lives in ../shared)")
    from conftest import Sandbox

    args = [a for f in FILES for a in ("--clip-file", str(f))]
    box = Sandbox("--kinematic", *args, recordings=tmp_path)
    try:
        names = [c["name"] for c in box.api.get("/api/clips").json()]
        assert all(f.stem in names for f in FILES)
        sid = box.api.post("/api/sessions").json()["session"]
        for f in FILES:
            assert box.api.post("/api/reset", params={"session": sid}, json={"clip": f.stem}).status_code == 200
            first = box.wait_for(lambda: (lambda s: s if s["clip"] == f.stem and s["clip_time"] > 0.2 else None)(
                box.api.get("/api/state", params={"session": sid}).json()), what=f"{f.name} to play")
            body = np.array(first["body_pos"])
            assert np.isfinite(body).all() and 0.4 < body[0, 2] < 1.3, f.name  # the pelvis at a person's height
            feet = body[[BODY_NAMES.index("left_ankle"), BODY_NAMES.index("right_ankle")], 2]
            assert feet.min() < 0.2, f.name  # a foot near the floor
    finally:
        box.close()


def test_a_capture_whose_floor_drifts_is_imported_with_no_flight_it_does_not_have():
    """CMU 02_01 is a plain walk whose capture floor rises about 5 cm; one shift for the whole
    clip left it 1.3 s 'airborne'."""
    from pdp.expert.train import flight_problems

    path = BVH_DIR / "real" / "cmu_02_01_walk.bvh"
    if not path.exists():
        pytest.skip(f"{path} is absent")
    assert flight_problems(load_bvh(path)) == []
    assert len(flight_problems(load_bvh(path, floor="lowest"))) >= 1
