"""BVH: import any CMU-style skeleton (retargeted onto our character) and export our clips.

Import: the file's skeleton is mapped onto ours by joint names (``BVH_NAMES`` lists the
names tried for each of our joints; pass ``mapping`` to override), its rest pose is read from
the OFFSETs, its up axis is taken as +Y (the BVH convention), its facing from the hips
(forward = left x up), and its scale from the leg length. Export writes our own skeleton, in
metres, Y up and facing +X; a file we wrote imports back exactly (same names, scale 1).
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from pdp.character import BODIES
from pdp.motion.clip import ClipError, MotionClip
from pdp.motion.kinematics import ROTATING_BODIES, local_from_hinges
from pdp.motion.retarget import PosedSkeleton, our_leg_length, our_rest_positions, retarget
from pdp.motion.rotations import rot_from_wxyz

# Candidate source names for each of our joints, tried in order (case-insensitive, a
# "namespace:" prefix such as Mixamo's is ignored). Covers the CMU conversions (cgspeed's
# Hips/LeftUpLeg/LeftArm and the bvh11 LeftHip/LeftShoulder naming) and Mixamo. A file that
# has all of our own joint names (one we wrote) maps onto itself.


def _side_names(side: str, cap: str) -> dict[str, tuple[str, ...]]:
    return {
        f"{side}_hip": (f"{cap}UpLeg", f"{cap}Hip", f"{cap}Thigh", f"{cap}UpperLeg"),
        f"{side}_knee": (f"{cap}Leg", f"{cap}Knee", f"{cap}Shin", f"{cap}LowerLeg"),
        f"{side}_ankle": (f"{cap}Foot", f"{cap}Ankle"),
        f"{side}_shoulder": (f"{cap}Arm", f"{cap}Shoulder", f"{cap}UpperArm"),
        f"{side}_elbow": (f"{cap}ForeArm", f"{cap}Elbow", f"{cap}LowerArm"),
    }


BVH_NAMES: dict[str, tuple[str, ...]] = {
    "pelvis": ("Hips", "Hip", "root"),
    "chest": ("Spine2", "Chest2", "Spine1", "UpperChest", "Chest", "Spine"),
    "neck": ("Head", "Neck1", "Neck"),
    **_side_names("right", "Right"),
    **_side_names("left", "Left"),
}
# Our exported files: y up, x forward, z right (our (x, y, z) -> (x, z, -y)).
_OURS_TO_BVH = np.array([[1.0, 0, 0], [0, 0, 1.0], [0, -1.0, 0]])
_ROT_CHANNELS = ("Xrotation", "Yrotation", "Zrotation")
_POS_CHANNELS = ("Xposition", "Yposition", "Zposition")


@dataclasses.dataclass
class BvhJoint:
    name: str
    parent: int
    offset: np.ndarray
    channels: list[str]
    end: np.ndarray | None = None  # End Site offset, if any
    children: list[int] = dataclasses.field(default_factory=list)


@dataclasses.dataclass
class BvhFile:
    joints: list[BvhJoint]
    frame_time: float
    motion: np.ndarray  # (T, channels)


def _error(path, line, msg):
    return ClipError(f"{path}:{line}: {msg}")


def parse_bvh(path: str | Path) -> BvhFile:
    """Read the hierarchy and the motion block of a BVH file."""
    path = Path(path)
    try:
        lines = path.read_text(errors="replace").splitlines()
    except FileNotFoundError:
        raise ClipError(f"{path}: no such file") from None
    joints: list[BvhJoint] = []
    stack: list[int] = []
    pending: BvhJoint | None = None
    in_end = False
    i = 0
    tokens = [(n + 1, ln.split()) for n, ln in enumerate(lines)]
    if not tokens or not tokens[0][1] or tokens[0][1][0] != "HIERARCHY":
        raise ClipError(f"{path}: not a BVH file (it must start with HIERARCHY)")
    for i, (n, tok) in enumerate(tokens[1:], start=1):
        if not tok:
            continue
        key = tok[0]
        try:
            if key in ("ROOT", "JOINT"):
                name = " ".join(tok[1:])
                pending = BvhJoint(name, stack[-1] if stack else -1, np.zeros(3), [])
            elif key == "End":
                in_end = True
            elif key == "{":
                if in_end:
                    continue
                if pending is None:
                    raise _error(path, n, "'{' without a joint")
                joints.append(pending)
                if pending.parent >= 0:
                    joints[pending.parent].children.append(len(joints) - 1)
                stack.append(len(joints) - 1)
                pending = None
            elif key == "}":
                if in_end:
                    in_end = False
                elif stack:
                    stack.pop()
            elif key == "OFFSET":
                off = np.array([float(v) for v in tok[1:4]])
                if len(off) != 3:
                    raise _error(path, n, "OFFSET needs 3 numbers")
                if in_end:
                    joints[stack[-1]].end = off
                elif pending is not None:
                    pending.offset = off
                else:
                    joints[stack[-1]].offset = off
            elif key == "CHANNELS":
                target = pending if pending is not None else joints[stack[-1]]
                target.channels = tok[2 : 2 + int(tok[1])]
                bad = [c for c in target.channels if c not in _ROT_CHANNELS + _POS_CHANNELS]
                if bad:
                    raise _error(path, n, f"unknown channel {bad[0]!r}")
            elif key == "MOTION":
                break
        except (ValueError, IndexError):
            raise _error(path, n, f"cannot read {' '.join(tok)!r}") from None
    else:
        raise ClipError(f"{path}: no MOTION section")
    if not joints:
        raise ClipError(f"{path}: the HIERARCHY holds no joint")
    rest = [t for _, t in tokens[i + 1 :] if t]
    try:
        n_frames = int(rest[0][1]) if rest[0][0] == "Frames:" else None
        frame_time = float(rest[1][2]) if rest[1][:2] == ["Frame", "Time:"] else None
    except (IndexError, ValueError):
        n_frames = frame_time = None
    if n_frames is None or frame_time is None or frame_time <= 0:
        raise ClipError(f"{path}: the MOTION section needs 'Frames: N' and a positive 'Frame Time: S'")
    width = sum(len(j.channels) for j in joints)
    try:
        motion = np.array([[float(v) for v in t] for t in rest[2 : 2 + n_frames]])
    except ValueError:
        raise ClipError(f"{path}: the MOTION section holds a value that is not a number") from None
    if motion.shape != (n_frames, width):
        raise ClipError(f"{path}: expected {n_frames} frames of {width} values, got {motion.shape}")
    if n_frames < 2:
        raise ClipError(f"{path}: a clip needs at least 2 frames, got {n_frames}")
    return BvhFile(joints, frame_time, motion)


def _strip(name: str) -> str:
    return name.split(":")[-1].lower()


def default_mapping(bvh: BvhFile, path) -> dict[str, str]:
    """Our joint -> source joint, found by name; an error lists what could not be mapped."""
    by_name = {_strip(j.name): j.name for j in bvh.joints}
    out, missing = {}, []
    for ours, candidates in BVH_NAMES.items():
        found = next((by_name[c.lower()] for c in candidates if c.lower() in by_name), None)
        if found is None:
            missing.append(f"{ours} (tried {', '.join(candidates[:4])})")
        else:
            out[ours] = found
    if "pelvis" not in out:  # the root joint is the pelvis whatever its name
        out["pelvis"] = bvh.joints[0].name
        missing = [m for m in missing if not m.startswith("pelvis")]
    if missing:
        raise ClipError(f"{path}: this BVH skeleton cannot be mapped onto ours; no joint for " + "; ".join(missing)
                        + ". Pass a mapping (our joint -> BVH joint name).")
    return out


def _pose(bvh: BvhFile) -> tuple[list[Rotation], np.ndarray]:
    """World rotations (T per joint) and positions (T, J, 3) of the source, its own frame."""
    t = len(bvh.motion)
    col = 0
    rots: list[Rotation] = []
    pos = np.zeros((t, len(bvh.joints), 3))
    for j, joint in enumerate(bvh.joints):
        vals = bvh.motion[:, col : col + len(joint.channels)]
        col += len(joint.channels)
        rot_axes = "".join(c[0] for c in joint.channels if c in _ROT_CHANNELS)
        rot_vals = vals[:, [k for k, c in enumerate(joint.channels) if c in _ROT_CHANNELS]]
        local = Rotation.from_euler(rot_axes, rot_vals, degrees=True) if rot_axes else Rotation.identity(t)
        trans = np.tile(joint.offset, (t, 1))
        if any(c in _POS_CHANNELS for c in joint.channels):
            trans = np.zeros((t, 3))
            for k, c in enumerate(joint.channels):
                if c in _POS_CHANNELS:
                    trans[:, _POS_CHANNELS.index(c)] = vals[:, k]
        if joint.parent < 0:
            rots.append(local)
            pos[:, j] = trans
        else:
            rots.append(rots[joint.parent] * local)
            pos[:, j] = pos[:, joint.parent] + rots[joint.parent].apply(trans)
    return rots, pos


def _rest_positions(bvh: BvhFile) -> np.ndarray:
    out = np.zeros((len(bvh.joints), 3))
    for j, joint in enumerate(bvh.joints):
        out[j] = (out[joint.parent] if joint.parent >= 0 else 0.0) + joint.offset
    return out


def load_bvh(path: str | Path, *, mapping: dict[str, str] | None = None, scale: float | None = None,
             name: str | None = None) -> MotionClip:
    """Read a BVH file as a clip on our character (see the module docstring)."""
    path = Path(path)
    bvh = parse_bvh(path)
    names = [j.name for j in bvh.joints]
    ours = all(b.name in names for b in BODIES if b.name in ROTATING_BODIES or b.name == "pelvis")
    if mapping is None:
        mapping = {b: b for b in ("pelvis", *ROTATING_BODIES)} if ours else default_mapping(bvh, path)
    unknown = [v for v in mapping.values() if v not in names]
    if unknown:
        raise ClipError(f"{path}: the mapping names joints the file does not have: {', '.join(unknown)}")
    idx = {n: k for k, n in enumerate(names)}
    rest = _rest_positions(bvh)
    lhip, rhip = rest[idx[mapping["left_hip"]]], rest[idx[mapping["right_hip"]]]
    left = lhip - rhip
    up = np.array([0.0, 1.0, 0.0])
    left = left - up * (left @ up)
    if np.linalg.norm(left) < 1e-9:
        raise ClipError(f"{path}: the left and right hips coincide in the rest pose; cannot tell the facing")
    left /= np.linalg.norm(left)
    world = np.stack([np.cross(left, up), left, up])  # rows: source forward, left, up -> ours x, y, z
    rots, pos = _pose(bvh)
    w = Rotation.from_matrix(world)
    rots = [w * r * w.inv() for r in rots]
    pos = pos @ world.T
    rest_w = rest @ world.T

    def first_child_point(j: int) -> np.ndarray:
        joint = bvh.joints[j]
        if joint.children:
            return rest_w[joint.children[0]]
        if joint.end is not None:
            return rest_w[j] + world @ joint.end
        raise ClipError(f"{path}: joint {joint.name} has no child to give its bone direction")

    ends = {
        "chest": mapping["neck"], "right_shoulder": mapping["right_elbow"], "left_shoulder": mapping["left_elbow"],
        "right_hip": mapping["right_knee"], "left_hip": mapping["left_knee"],
        "right_knee": mapping["right_ankle"], "left_knee": mapping["left_ankle"],
    }
    bone_dirs = {}
    for body in ROTATING_BODIES:
        s = idx[mapping[body]]
        end = rest_w[idx[ends[body]]] if body in ends else first_child_point(s)
        v = end - rest_w[s]
        bone_dirs[mapping[body]] = v / max(np.linalg.norm(v), 1e-12)
    if scale is None:
        leg = sum(np.linalg.norm(rest_w[idx[mapping[b]]] - rest_w[idx[mapping[a]]])
                  for a, b in (("left_hip", "left_knee"), ("left_knee", "left_ankle")))
        scale = 1.0 if ours else our_leg_length() / leg
    skel = PosedSkeleton(names=names, rotations=rots, positions=pos, bone_dirs=bone_dirs, fps=1.0 / bvh.frame_time)
    clip = retarget(skel, mapping, scale=scale, name=name or path.stem, source=str(path),
                    hips=(mapping["left_hip"], mapping["right_hip"]))
    # A file of ours keeps its heights; a foreign skeleton's feet differ from ours, so its
    # clip is put on the floor.
    return clip if ours else clip.on_floor()


def _fmt(v: float) -> str:
    return f"{v:.6f}"


def write_bvh(clip: MotionClip, path: str | Path) -> Path:
    """Write ``clip`` as BVH on our skeleton (metres, Y up, facing +X), atomically."""
    path = Path(path)
    rest = our_rest_positions()
    children: dict[str, list[str]] = {}
    for b in BODIES:
        children.setdefault(b.parent, []).append(b.name)
    end_sites = {"neck": np.array([0.0, 0.0, 0.25]), "right_ankle": np.array([0.13, 0.0, -0.045]),
                 "left_ankle": np.array([0.13, 0.0, -0.045])}
    order: list[str] = []
    lines = ["HIERARCHY"]

    def emit(body: str, depth: int) -> None:
        pad = "\t" * depth
        parent = next(b.parent for b in BODIES if b.name == body)
        off = (rest[body] - rest[parent]) if parent else np.zeros(3)
        kids = [c for c in children.get(body, []) if c in ROTATING_BODIES]
        lines.append(f"{pad}{'ROOT' if parent is None else 'JOINT'} {body}")
        lines.append(pad + "{")
        lines.append(f"{pad}\tOFFSET {' '.join(_fmt(v) for v in _OURS_TO_BVH @ off)}")
        chans = "Zrotation Xrotation Yrotation"
        lines.append(f"{pad}\tCHANNELS 6 Xposition Yposition Zposition {chans}" if parent is None
                     else f"{pad}\tCHANNELS 3 {chans}")
        order.append(body)
        for c in kids:
            emit(c, depth + 1)
        tip = end_sites.get(body)
        if tip is None and not kids:
            wrist = next(c for c in children[body])  # elbows end at the (fixed) wrist
            tip = rest[wrist] - rest[body]
        if tip is not None:
            lines.extend([f"{pad}\tEnd Site", pad + "\t{",
                          f"{pad}\t\tOFFSET {' '.join(_fmt(v) for v in _OURS_TO_BVH @ tip)}", pad + "\t}"])
        lines.append(pad + "}")

    emit("pelvis", 0)
    local = local_from_hinges(clip.joints)
    local["pelvis"] = rot_from_wxyz(clip.root_quat)
    c = Rotation.from_matrix(_OURS_TO_BVH)
    cols = [clip.root_pos @ _OURS_TO_BVH.T]
    for body in order:
        euler = (c * local[body] * c.inv()).as_euler("ZXY", degrees=True)
        cols.append(euler)
    motion = np.concatenate(cols, axis=1)
    lines += ["MOTION", f"Frames: {clip.num_frames}", f"Frame Time: {1.0 / clip.fps:.8f}"]
    lines += [" ".join(_fmt(v) for v in row) for row in motion]
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text("\n".join(lines) + "\n")
    tmp.replace(path)
    return path
