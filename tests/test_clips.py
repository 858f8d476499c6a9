import json

import numpy as np
import pytest

from pdp.character import BODY_NAMES
from pdp.motion.clip import ClipError, MotionClip
from pdp.motion.deepmimic import DEFAULT_CLIPS, default_clip_path, load_deepmimic
from pdp.motion.io import load_npz, save_npz
from pdp.motion.kinematics import ForwardKinematics
from pdp.motion.library import MotionLibrary

B = {n: i for i, n in enumerate(BODY_NAMES)}


@pytest.fixture(scope="module")
def library():
    return MotionLibrary.default()


def test_all_fifteen_default_clips_load(library):
    assert sorted(library.names()) == sorted(DEFAULT_CLIPS) and len(library) == 15
    for name in library.names():
        clip = library.get(name)
        assert clip.duration > 0.5 and clip.body_pos.shape == (clip.num_frames, 15, 3)
        # Standing clips start with the head above the pelvis.
        if name not in ("crawl", "getup_facedown", "getup_faceup"):
            assert clip.body_pos[0, B["neck"], 2] > clip.body_pos[0, B["pelvis"], 2] + 0.15, name


@pytest.mark.parametrize("name", ["walk", "run", "jump", "kick", "dance_a"])
def test_feet_touch_the_floor(name, library):
    clip = library.get(name)
    feet = ForwardKinematics().foot_heights(clip.qpos)
    assert -0.03 <= feet.min() <= 0.03
    # The only height change is lifting frames out of the floor, by a few cm at most.
    raw = load_deepmimic(default_clip_path(name), lift=False)
    lift = clip.root_pos[:, 2] - raw.root_pos[:, 2]
    assert lift.min() >= 0 and lift.max() < 0.1


def test_walk_loops_forward_without_a_seam(library):
    walk = library.get("walk")
    assert walk.loop
    d = walk.duration
    a, b = walk.sample_qpos(d - 1e-4), walk.sample_qpos(d + 1e-4)
    assert np.abs(a - b).max() < 0.01  # continuous across the cycle boundary
    travel = walk.sample_qpos(10.0)[0] - walk.sample_qpos(0.0)[0]
    assert travel > 7.0  # ~1.2 m per 1.27 s cycle
    # Velocities agree with the motion.
    v = walk.sample_qvel(0.5)[:3]
    dp = (walk.sample_qpos(0.51)[:3] - walk.sample_qpos(0.49)[:3]) / 0.02
    assert np.allclose(v, dp, atol=0.15)


def test_one_shot_clips_hold_their_ends(library):
    kick = library.get("kick")
    assert not kick.loop
    assert np.allclose(kick.sample_qpos(kick.duration + 5.0), kick.qpos[-1])
    assert np.allclose(kick.sample_qvel(kick.duration + 5.0), 0.0)


def test_resample_keeps_the_motion(library):
    walk = library.get("walk")
    r = walk.resample(60.0)
    assert abs(r.duration - walk.duration) < 1e-9 and abs(r.fps - 60.0) < 1.0
    t = np.linspace(0.0, walk.duration, 17)
    err = np.abs(r.sample_body_pos(t) - walk.sample_body_pos(t)).max()
    assert err < 0.01
    kick = library.get("kick").resample(30.0)
    assert kick.fps == 30.0


def test_mirror_swaps_left_and_right(library):
    kick = library.get("kick")
    m = kick.mirrored()
    pos, mpos = kick.body_pos, m.body_pos
    swap = [B[n.replace("left_", "@").replace("right_", "left_").replace("@", "right_")] for n in BODY_NAMES]
    flipped = mpos[:, swap] * [1, -1, 1]
    assert np.abs(flipped - pos).max() < 1e-6
    back = m.mirrored()
    assert np.allclose(back.joints, kick.joints) and np.allclose(back.root_pos, kick.root_pos)


def test_npz_round_trip(tmp_path, library):
    clip = library.get("spin")
    path = save_npz(clip, tmp_path / "spin.npz")
    back = load_npz(path)
    assert back.name == "spin" and back.loop and np.allclose(back.qpos, clip.qpos)


def test_bad_clip_files_give_one_clear_error(tmp_path):
    bad = tmp_path / "bad.txt"
    bad.write_text("{not json")
    with pytest.raises(ClipError, match="bad.txt.*invalid JSON"):
        load_deepmimic(bad)
    short = tmp_path / "short.txt"
    short.write_text(json.dumps({"Loop": "none", "Frames": [[0.1] * 10, [0.1] * 10]}))
    with pytest.raises(ClipError, match="short.txt.*44 numbers"):
        load_deepmimic(short)
    with pytest.raises(ClipError, match="no such file"):
        load_deepmimic(tmp_path / "missing.txt")
    with pytest.raises(ClipError, match="not a pdp clip"):
        load_npz(bad)
    with pytest.raises(ClipError, match="NaN"):
        MotionClip("x", 30.0, np.full((3, 3), np.nan), np.tile([1.0, 0, 0, 0], (3, 1)), np.zeros((3, 28)))


def test_unknown_clip_name_lists_the_library(library):
    with pytest.raises(ClipError, match="unknown clip 'moonwalk'.*walk"):
        library.get("moonwalk")


def _played_for(clip: MotionClip, seconds: float) -> MotionClip:
    """A one-shot clip of a cyclic one carried on for ``seconds`` (an imported capture's shape)."""
    q = clip.sample_qpos(np.arange(0.0, seconds, 1.0 / 30.0))
    return MotionClip(name=f"{clip.name}_long", fps=30.0, root_pos=q[:, :3], root_quat=q[:, 3:7], joints=q[:, 7:])


def test_a_drifting_floor_is_brought_back_under_the_feet_and_flights_keep_their_height(library):
    fk = ForwardKinematics()
    walk = _played_for(library.get("walk"), 6.0)
    ramp = np.linspace(0.0, 0.06, walk.num_frames)  # a capture floor that rises 6 cm over 6 s
    drifting = walk.shifted(0.0)
    drifting.root_pos[:, 2] += ramp
    per_second = lambda c: fk.lowest_point(c.qpos).reshape(6, 30).min(axis=1)  # noqa: E731
    assert per_second(drifting.on_floor()).max() > 0.05  # one shift for the whole clip leaves it floating
    assert np.abs(per_second(drifting.on_contact_floor())).max() < 0.006
    jump = _played_for(library.get("jump"), 5.31)  # three jumps; each flight is shorter than the window
    low, kept = fk.lowest_point(jump.qpos), fk.lowest_point(jump.on_contact_floor().qpos)
    assert low.max() > 0.15 and abs(kept.max() - low.max()) < 0.01
