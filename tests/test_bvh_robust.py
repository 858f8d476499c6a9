"""No file makes the BVH importer fail with anything but its own one-line error.

A corpus of damaged files (cut short, NaN channels, no frames, 50 MB of junk, a header that is
not UTF-8, ...) goes through ``pdp import``; hypothesis writes random skeletons, humanoid ones
(any known naming, zero-length links, odd channel orders, 6-channel joints, Y or Z up) that must
import, and arbitrary ones that may only be refused with a ``ClipError``.
"""

from __future__ import annotations

import tempfile
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from pdp.cli import main
from pdp.motion.bvh import import_bvh
from pdp.motion.clip import ClipError
from test_bvh import _JOINTS, VARIANTS, _variant, _walk_frames, write_skeleton

JUNK_BYTES = 50 * 1024 * 1024  # the "50 MB file of junk"


def _good(path: Path) -> Path:
    return write_skeleton(path, _JOINTS, _walk_frames(len(_JOINTS)))


def _cut(keep):
    """The file cut after ``keep`` bytes (negative: that many before its end)."""
    def make(path):
        data = _good(path).read_bytes()
        path.write_bytes(data[:keep])
        return path
    return make


def _edit(old, new):
    def make(path):
        path.write_text(_good(path).read_text().replace(old, new, 1))
        return path
    return make


def _nan_channel(path):
    lines = _good(path).read_text().splitlines()
    row = lines[-2].split()
    row[7] = "nan"
    lines[-2] = " ".join(row)
    path.write_text("\n".join(lines) + "\n")
    return path


def _junk(header=b""):
    def make(path):
        rng = np.random.default_rng(0)
        path.write_bytes(header + rng.integers(0, 256, JUNK_BYTES, dtype=np.uint8).tobytes())
        return path
    return make


def _zero_offsets(path):
    return write_skeleton(path, [(n, p, (0, 0, 0)) for n, p, _ in _JOINTS], _walk_frames(len(_JOINTS)))


DAMAGED = {  # name -> (writer, what the one line must say)
    "cut in the last frame": (_cut(-20), "frame 2 has"),
    "cut in the hierarchy": (_cut(400), "no MOTION section"),
    "cut after MOTION": (_edit("Frames: 3", ""), "'Frames: N'"),
    "NaN channel": (_nan_channel, "NaN"),
    "0 frames": (_edit("Frames: 3", "Frames: 0"), "holds 0 frames"),
    "1 frame": (_edit("Frames: 3", "Frames: 1"), "holds 1 frame;"),
    "frames missing": (_edit("Frames: 3", "Frames: 30"), "ends after 3 frames"),
    "zero frame time": (_edit("Frame Time: 0.0333333", "Frame Time: 0"), "positive 'Frame Time"),
    "text in the motion": (_edit("\n0 95 0 ", "\n0 95 zero "), "not all numbers"),
    "channel count": (_edit("CHANNELS 3", "CHANNELS 4"), "CHANNELS says 4"),
    "unknown channel": (_edit("Zrotation", "Wrotation"), "unknown channel"),
    "a second root": (_edit("JOINT RightUpLeg", "ROOT RightUpLeg"), "second ROOT"),
    "every offset zero": (_zero_offsets, "every OFFSET"),
    "empty": (lambda p: (p.write_bytes(b""), p)[1], "not a BVH file"),
    "50 MB of junk": (_junk(), "not a BVH file"),
    "50 MB of junk after HIERARCHY": (_junk(b"HIERARCHY\n"), "damaged.bvh"),
    "UTF-16": (lambda p: (p.write_bytes(_good(p).read_text().encode("utf-16")), p)[1], "not a BVH file"),
}


@pytest.mark.parametrize("case", list(DAMAGED))
def test_a_damaged_file_gets_one_line_and_no_traceback(tmp_path, capsys, case):
    make, says = DAMAGED[case]
    path = make(tmp_path / "damaged.bvh")
    with pytest.raises(ClipError, match="damaged.bvh"):
        import_bvh(path)
    code = main(["import", str(path), "--out", str(tmp_path / "out.npz")])
    err = capsys.readouterr().err
    assert code == 2
    assert err.count("\n") == 1 and err.startswith("pdp import: error: ") and "damaged.bvh" in err
    assert says in err
    assert not (tmp_path / "out.npz").exists()


def test_a_header_that_is_not_utf8_still_imports(tmp_path):
    joints = [(("LeftZeh\u00e9" if n == "LeftToeBase" else n), ("LeftZeh\u00e9" if p == "LeftToeBase" else p), o)
              for n, p, o in _JOINTS]
    path = write_skeleton(tmp_path / "latin1.bvh", joints, _walk_frames(len(joints)), encoding="latin-1")
    with pytest.raises(UnicodeDecodeError):
        path.read_text(encoding="utf-8")
    found = import_bvh(path)
    assert found.convention == "reduced CMU (21 joints)" or found.convention == "generic"
    assert found.clip.num_frames == 3


# ----------------------------------------------------------------------------- property tests
ROTATIONS = ("Xrotation", "Yrotation", "Zrotation")
POSITIONS = ("Xposition", "Yposition", "Zposition")
Z_UP = np.array([[1, 0, 0], [0, 0, -1], [0, 1, 0]])  # +90 degrees about X: Y up -> Z up


@st.composite
def humanoids(draw):
    """A humanoid of a known naming with zero-length links, shuffled channels, 6-channel joints,
    random poses and units, Y or Z up: (joints, frames, channels, End Sites, convention)."""
    convention = draw(st.sampled_from(sorted(VARIANTS)))
    renames, links, prefix, ends = VARIANTS[convention]
    joints = _variant(renames, links, prefix)
    names = [n for n, _, _ in joints]
    extra = draw(st.lists(st.sampled_from(names[1:]), max_size=4, unique=True))
    out = []
    for name, parent, offset in joints:  # a zero-length link above some joints
        if name in extra:
            out.append((f"zlink_{name}", parent, (0, 0, 0)))
            parent = f"zlink_{name}"
        out.append((name, parent, offset))
    unit = draw(st.sampled_from([0.01, 0.3937, 1.0, 10.0]))  # metres, inches, cm, mm
    z_up = draw(st.booleans())
    turn = Z_UP if z_up else np.eye(3)
    joints = [(n, p, turn @ np.asarray(o, dtype=float) * unit) for n, p, o in out]
    channels, columns = {}, []
    for i, (name, _, offset) in enumerate(joints):
        rot = list(draw(st.permutations(ROTATIONS)))
        six = i == 0 or draw(st.integers(0, 5)) == 0
        chans = (list(draw(st.permutations(POSITIONS))) + rot) if six else rot
        channels[name] = chans
        columns += [(name, c, offset) for c in chans]
    t = draw(st.integers(2, 5))
    angles = draw(st.lists(st.floats(-180, 180, allow_nan=False), min_size=t * len(columns),
                           max_size=t * len(columns)))
    frames = np.array(angles).reshape(t, len(columns))
    for k, (name, c, offset) in enumerate(columns):
        if c in POSITIONS:  # a joint's translation channels carry its OFFSET; the root's its height
            frames[:, k] = offset["XYZ".index(c[0])]
            if name == joints[0][0]:
                frames[:, k] = (turn @ np.array([0.0, 95.0, 0.0]) * unit)["XYZ".index(c[0])]
    return joints, frames, channels, {prefix + k: v for k, v in ends.items()}, convention, z_up


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(humanoids())
def test_a_random_humanoid_of_a_known_naming_imports(case):
    joints, frames, channels, ends, convention, z_up = case
    with tempfile.TemporaryDirectory() as d:
        found = import_bvh(write_skeleton(Path(d) / "h.bvh", joints, frames, channels=channels, ends=ends))
    assert found.convention == convention
    assert found.up == ("+Z" if z_up else "+Y")
    assert np.all(np.isfinite(found.clip.qpos)) and found.clip.num_frames == len(frames)


# Every body of ours under the generic naming, so that an arbitrary tree of them maps.
MAPPABLE = ["Hips", "Spine", "Head", *(f"{side}{part}" for side in ("Left", "Right")
                                     for part in ("UpLeg", "Leg", "Foot", "Arm", "ForeArm"))]
OTHER_NAMES = ["hip", "Spine1", "LHipJoint", "LeftHand", "j", "\u00e9t\u00e9 x"]


@st.composite
def arbitrary_skeletons(draw):
    """Any tree of joints: all of our bodies' names (so that it maps) or some, other names,
    offsets zero or not, 0-6 channels in any order (repeats included), any finite values."""
    names = list(MAPPABLE) if draw(st.booleans()) else draw(st.lists(st.sampled_from(MAPPABLE), max_size=6))
    names = ["Hips"] + draw(st.permutations([n for n in names if n != "Hips"]))
    names += draw(st.lists(st.sampled_from(OTHER_NAMES), max_size=4))
    coordinate = st.sampled_from([0.0, 0.0, 1.0, -1.0, 5.0, -20.0, 1e-9])
    joints, channels = [], {}
    for i, base in enumerate(names):
        name = base
        while name in [j[0] for j in joints]:
            name += "_"
        parent = None if i == 0 else joints[draw(st.integers(0, i - 1))][0]
        joints.append((name, parent, tuple(draw(coordinate) for _ in range(3))))
        channels[name] = draw(st.lists(st.sampled_from(ROTATIONS + POSITIONS), max_size=6))
    order = _depth_first(joints)
    width = sum(len(channels[name]) for name, _, _ in order)
    t = draw(st.integers(2, 4))
    values = draw(st.lists(st.floats(-1e4, 1e4, allow_nan=False), min_size=t * width, max_size=t * width))
    return order, np.array(values).reshape(t, width), channels


def _depth_first(joints):
    kids = {}
    for j in joints:
        kids.setdefault(j[1], []).append(j)
    out, stack = [], [joints[0]]
    while stack:
        j = stack.pop()
        out.append(j)
        stack.extend(reversed(kids.get(j[0], [])))
    return out


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(arbitrary_skeletons())
def test_an_arbitrary_skeleton_imports_or_gets_the_importers_own_error(case):
    joints, frames, channels = case
    with tempfile.TemporaryDirectory() as d:
        path = write_skeleton(Path(d) / "any.bvh", joints, frames, channels=channels)
        try:
            found = import_bvh(path)
        except ClipError as e:
            assert "any.bvh" in str(e) and "\n" not in str(e)
        else:
            assert np.all(np.isfinite(found.clip.qpos))
