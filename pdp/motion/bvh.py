"""BVH: import the skeletons people have (retargeted onto our character) and export our clips.

Import reads what the file says and infers the rest:

- **names**: the file's joints are mapped onto our bodies by the first naming convention of
  ``pdp.motion.skeletons.CONVENTIONS`` that fits (cgspeed, reduced 21-joint, bvh11 and
  Daz-friendly CMU, Mixamo, a generic Hips/Spine/LeftHip naming, our own), or by a user map;
- **up**: the file axis (+-X, +-Y or +-Z) nearest the rest pose's feet-to-head direction;
- **forward**: left x up, where left runs from the right hip joint to the left one;
- **scale**: metres of ours per file unit, from the rest length of the left leg;
- **rest pose**: each of our bones is aligned with the file's bone (``pdp.motion.retarget``). A
  bone of zero length (cgspeed's ``LHipJoint``, ``LowerBack``, ``Neck``; a zero End Site)
  takes its direction from the joints below it, and where they all coincide it folds into
  its parent (keeps our rest pose relative to it).

Channels may come in any order and number per joint (rotations compose in the order listed,
BVH's intrinsic convention; position channels replace the OFFSET on any joint). Every failure
is a ``ClipError`` of one line naming the file and what to do.

Export writes our own skeleton, in metres, Y up and facing +X; a file we wrote imports back
exactly (same names, scale 1, heights kept).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterator
from pathlib import Path
from typing import BinaryIO

import numpy as np
from scipy.spatial.transform import Rotation

from pdp.character import BODIES
from pdp.motion.clip import ClipError, MotionClip
from pdp.motion.kinematics import ROTATING_BODIES, local_from_hinges
from pdp.motion.retarget import BONE_END, PosedSkeleton, our_leg_length, our_rest_positions, retarget
from pdp.motion.rotations import rot_from_wxyz
from pdp.motion.skeletons import Match, apply_map, detect

# Our exported files: y up, x forward, z right (our (x, y, z) -> (x, z, -y)).
_OURS_TO_BVH = np.array([[1.0, 0, 0], [0, 0, 1.0], [0, -1.0, 0]])
_ROT_CHANNELS = ("Xrotation", "Yrotation", "Zrotation")
_POS_CHANNELS = ("Xposition", "Yposition", "Zposition")
_AXES = "XYZ"
# A BVH line is a few hundred bytes (a motion row of a 100-joint skeleton is ~4 KB); a longer
# one is not BVH, and reading it whole would only waste memory on junk.
_MAX_LINE_BYTES = 1 << 20
# Rest-pose points closer than this fraction of the skeleton's size are the same point.
_COINCIDENT = 1e-6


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

    @property
    def names(self) -> list[str]:
        return [j.name for j in self.joints]


# ----------------------------------------------------------------------------- parsing
def _decode(raw: bytes) -> str:
    """A line as text: UTF-8, else Latin-1 (old exporters write joint names in it)."""
    try:
        return raw.decode("utf-8")
    except UnicodeDecodeError:
        return raw.decode("latin-1")


def _lines(f: BinaryIO, path: Path) -> Iterator[tuple[int, list[str]]]:
    """(line number, tokens) of each non-blank line."""
    n = 0
    while True:
        raw = f.readline(_MAX_LINE_BYTES + 1)
        if not raw:
            return
        n += 1
        if len(raw) > _MAX_LINE_BYTES:
            raise ClipError(f"{path}:{n}: a line longer than {_MAX_LINE_BYTES >> 20} MiB; this is not a BVH file")
        tokens = _decode(raw).lstrip("\ufeff").split()
        if tokens:
            yield n, tokens


def _numbers(path: Path, n: int, tokens: list[str], what: str) -> np.ndarray:
    try:
        values = np.array([float(v) for v in tokens])
    except ValueError:
        raise ClipError(f"{path}:{n}: {what} holds {' '.join(tokens)[:60]!r}, which is not all numbers") from None
    if not np.all(np.isfinite(values)):
        raise ClipError(f"{path}:{n}: {what} holds NaN or infinite values; fix or cut that part of the file")
    return values


def _read_hierarchy(lines: Iterator[tuple[int, list[str]]], path: Path) -> list[BvhJoint]:
    first = next(lines, None)
    if first is None or first[1][0] != "HIERARCHY":
        raise ClipError(f"{path}: not a BVH file (it must start with HIERARCHY)")
    joints: list[BvhJoint] = []
    stack: list[int] = []
    pending: BvhJoint | None = None
    in_end = False
    for n, tok in lines:
        key = tok[0]
        if key == "MOTION":
            if not joints:
                raise ClipError(f"{path}: the HIERARCHY holds no joint")
            return joints
        if key in ("ROOT", "JOINT"):
            if key == "ROOT" and joints:
                raise ClipError(f"{path}:{n}: a second ROOT; only files with one skeleton are read")
            if key == "JOINT" and not stack:
                raise ClipError(f"{path}:{n}: JOINT outside the ROOT's braces")
            if len(tok) < 2:
                raise ClipError(f"{path}:{n}: {key} without a name")
            pending = BvhJoint(" ".join(tok[1:]), stack[-1] if stack else -1, np.zeros(3), [])
        elif key == "End":
            in_end = True
        elif key == "{":
            if in_end:
                continue
            if pending is None:
                raise ClipError(f"{path}:{n}: '{{' without a joint")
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
        elif key in ("OFFSET", "CHANNELS"):
            target = pending if pending is not None else (joints[stack[-1]] if stack else None)
            if target is None:
                raise ClipError(f"{path}:{n}: {key} outside a joint")
            if key == "OFFSET":
                off = _numbers(path, n, tok[1:4], "OFFSET")
                if len(off) != 3:
                    raise ClipError(f"{path}:{n}: OFFSET needs 3 numbers")
                if in_end:
                    target.end = off
                else:
                    target.offset = off
            else:
                target.channels = _channels(path, n, tok)
    raise ClipError(f"{path}: no MOTION section (the file may be cut short)")


def _channels(path: Path, n: int, tok: list[str]) -> list[str]:
    try:
        count = int(tok[1])
    except (IndexError, ValueError):
        raise ClipError(f"{path}:{n}: CHANNELS needs a count, then that many channel names") from None
    names = [c.capitalize() for c in tok[2:]]
    if count < 0 or len(names) != count:
        raise ClipError(f"{path}:{n}: CHANNELS says {count} but names {len(names)}")
    bad = [c for c in names if c not in _ROT_CHANNELS + _POS_CHANNELS]
    if bad:
        raise ClipError(f"{path}:{n}: unknown channel {bad[0]!r} (use {', '.join(_POS_CHANNELS + _ROT_CHANNELS)})")
    return names


def _read_motion(lines: Iterator[tuple[int, list[str]]], path: Path, width: int) -> tuple[float, np.ndarray]:
    header = [next(lines, (0, [])) for _ in range(2)]
    (_, frames_tok), (_, time_tok) = header
    try:
        n_frames = int(frames_tok[1]) if frames_tok[:1] == ["Frames:"] else None
        frame_time = float(time_tok[2]) if time_tok[:2] == ["Frame", "Time:"] else None
    except (IndexError, ValueError):
        n_frames = frame_time = None
    if n_frames is None or frame_time is None or not (np.isfinite(frame_time) and frame_time > 0):
        raise ClipError(f"{path}: the MOTION section needs 'Frames: N' and a positive 'Frame Time: S'")
    if n_frames < 2:
        plural = "s" if n_frames != 1 else ""
        raise ClipError(f"{path}: the file holds {n_frames} frame{plural}; a clip needs at least 2")
    if width == 0:
        raise ClipError(f"{path}: no joint has CHANNELS, so the file holds no motion")
    rows = []
    for n, tok in lines:
        if len(tok) != width:
            raise ClipError(f"{path}:{n}: frame {len(rows)} has {len(tok)} values, the hierarchy's channels are {width}"
                            " (the file may be cut short or damaged)")
        rows.append(_numbers(path, n, tok, f"frame {len(rows)}"))
        if len(rows) == n_frames:
            break
    if len(rows) < n_frames:
        raise ClipError(f"{path}: 'Frames: {n_frames}' but the file ends after {len(rows)} frames (it may be cut "
                        f"short); re-export it, or set 'Frames: {len(rows)}' to keep what is there")
    return frame_time, np.stack(rows)


def parse_bvh(path: str | Path) -> BvhFile:
    """Read the hierarchy and the motion block of a BVH file (line by line: a huge file of junk
    is refused at its first line)."""
    path = Path(path)
    try:
        f = path.open("rb")
    except FileNotFoundError:
        raise ClipError(f"{path}: no such file") from None
    except OSError as e:
        raise ClipError(f"{path}: cannot be read ({e.strerror or e})") from None
    with f:
        lines = _lines(f, path)
        joints = _read_hierarchy(lines, path)
        frame_time, motion = _read_motion(lines, path, sum(len(j.channels) for j in joints))
    if 1.0 / frame_time == np.inf:
        raise ClipError(f"{path}: 'Frame Time: {frame_time}' is too small to be a frame time")
    return BvhFile(joints, frame_time, motion)


# ----------------------------------------------------------------------------- the source skeleton
def source_pose(bvh: BvhFile) -> tuple[list[Rotation], np.ndarray]:
    """World rotations (T per joint) and positions (T, J, 3) of the source, its own frame."""
    t = len(bvh.motion)
    col = 0
    rots: list[Rotation] = []
    pos = np.zeros((t, len(bvh.joints), 3))
    for j, joint in enumerate(bvh.joints):
        vals = bvh.motion[:, col : col + len(joint.channels)]
        col += len(joint.channels)
        local = Rotation.identity(t)
        trans = np.tile(joint.offset, (t, 1))
        for k, c in enumerate(joint.channels):
            if c in _ROT_CHANNELS:  # intrinsic: each channel turns the frame the previous ones made
                local = local * Rotation.from_euler(c[0], vals[:, k : k + 1], degrees=True)
            else:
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


def _axis_label(v: np.ndarray) -> str:
    """The signed file axis nearest ``v`` ("+Y"), with how far off it is where that shows."""
    k = int(np.argmax(np.abs(v)))
    off = np.degrees(np.arccos(min(1.0, abs(v[k]) / np.linalg.norm(v))))
    return f"{'+' if v[k] > 0 else '-'}{_AXES[k]}" + (f" ({off:.0f} deg off)" if off >= 0.5 else "")


def _canonical_frame(rest: np.ndarray, at: dict[str, int], eps: float, path: Path) -> np.ndarray:
    """(3, 3) rows: the file's forward, left and up directions (our x, y, z)."""
    feet = 0.5 * (rest[at["left_ankle"]] + rest[at["right_ankle"]])
    tall = rest[at["neck"]] - feet
    if np.linalg.norm(tall) <= eps:
        raise ClipError(f"{path}: the head and the feet coincide in the rest pose (the OFFSETs); cannot tell which "
                        "way is up")
    k = int(np.argmax(np.abs(tall)))
    up = np.zeros(3)
    up[k] = np.sign(tall[k])  # files are authored along an axis: a leaning rest pose must not tilt the clip
    for a, b in (("left_hip", "right_hip"), ("left_knee", "right_knee"), ("left_ankle", "right_ankle")):
        left = rest[at[a]] - rest[at[b]]  # hips at the pelvis (a zero-length link there): the legs below tell
        left = left - up * (left @ up)
        if np.linalg.norm(left) > eps:
            break
    else:
        raise ClipError(f"{path}: the left and right hips coincide across the up axis in the rest pose; cannot tell "
                        "the facing (check the map's hips)")
    left /= np.linalg.norm(left)
    return np.stack([np.cross(left, up), left, up])


def _chain_points(bvh: BvhFile, rest: np.ndarray, j: int) -> Iterator[np.ndarray]:
    """Rest points down a joint's first-child line, End Sites included."""
    while True:
        yield rest[j]
        joint = bvh.joints[j]
        if joint.end is not None:
            yield rest[j] + joint.end
        if not joint.children:
            return
        j = joint.children[0]


def _bone_direction(bvh: BvhFile, rest: np.ndarray, j: int, end: int | None, eps: float) -> np.ndarray | None:
    """Unit rest direction (file frame) of joint ``j``'s bone: towards ``end`` (the joint of our
    next body), else the first point below either that is not at the joint; None where every
    one coincides with it (a zero-length bone, folded into its parent)."""
    points = [] if end is None else [_chain_points(bvh, rest, end)]
    points.append(_chain_points(bvh, rest, j))
    for chain in points:
        for p in chain:
            v = p - rest[j]
            if np.linalg.norm(v) > eps:
                return v / np.linalg.norm(v)
    return None


def _leg_length(rest: np.ndarray, at: dict[str, int]) -> float:
    return float(np.linalg.norm(rest[at["left_knee"]] - rest[at["left_hip"]])
                 + np.linalg.norm(rest[at["left_ankle"]] - rest[at["left_knee"]]))


# ----------------------------------------------------------------------------- import
@dataclasses.dataclass
class BvhImport:
    """A BVH file read onto our character, and what the importer inferred to do it.

    Attributes:
        clip: the motion on our character.
        convention: the naming that mapped it ("cgspeed CMU", "user map", ...).
        mapping: our body -> the file's joint.
        scale: metres of ours per file unit.
        up, forward: the file axes taken as up and forward ("+Y", "+Z").
        leg: the file's left leg length in its rest pose (file units).
    """

    clip: MotionClip
    convention: str
    mapping: dict[str, str]
    scale: float
    up: str
    forward: str
    leg: float

    def describe(self) -> str:
        return (f"{self.convention} skeleton; up {self.up}, forward {self.forward}; scale {self.scale:.6g} m per "
                f"file unit (its leg is {self.leg:.4g} units, ours {our_leg_length():.3f} m)")


def import_bvh(path: str | Path, *, mapping: dict[str, str] | None = None, scale: float | None = None,
               name: str | None = None, floor: str = "contacts") -> BvhImport:
    """Read a BVH file onto our character (see the module docstring).

    Args:
        mapping: our body -> the file's joint (``pdp.motion.skeletons.read_joint_map``); by
            default the first convention of ``CONVENTIONS`` that fits.
        scale: metres per file unit; by default from the leg length (1 for a file of ours).
        floor: where a foreign skeleton's clip is put: "contacts", the floor under its
            contacts frame by frame (``MotionClip.on_contact_floor``: a capture floor that
            drifts is undone); "lowest", one shift that puts its lowest point over the clip on
            the floor (the file's heights kept exactly).
    """
    if floor not in ("contacts", "lowest"):
        raise ClipError(f"{path}: floor must be 'contacts' or 'lowest', got {floor!r}")
    path = Path(path)
    bvh = parse_bvh(path)
    names = bvh.names
    found: Match = apply_map(mapping, names, str(path)) if mapping is not None else detect(names, str(path))
    ours = found.convention.name == "pdp"
    at = {body: names.index(joint) for body, joint in found.mapping.items()}
    rest = _rest_positions(bvh)
    size = float(np.ptp(rest, axis=0).max())
    if size == 0.0:
        raise ClipError(f"{path}: every OFFSET of the hierarchy is zero; the rest pose is needed to retarget")
    eps = _COINCIDENT * size
    world = _canonical_frame(rest, at, eps, path)
    bone_dirs: dict[str, np.ndarray | None] = {}
    for body in ROTATING_BODIES:
        end = BONE_END.get(body)
        end_joint = at.get(end) if isinstance(end, str) else None
        d = _bone_direction(bvh, rest, at[body], end_joint, eps)
        bone_dirs[found.mapping[body]] = None if d is None else world @ d
    leg = _leg_length(rest, at)
    if scale is None:
        if leg <= eps:
            raise ClipError(f"{path}: the left leg has no length in the rest pose; cannot infer the scale "
                            "(check the map's left hip, knee and ankle)")
        scale = 1.0 if ours else our_leg_length() / leg
    elif not (np.isfinite(scale) and scale > 0):
        raise ClipError(f"{path}: scale must be a positive number of metres per file unit, got {scale!r}")
    rots, pos = source_pose(bvh)
    w = Rotation.from_matrix(world)
    skel = PosedSkeleton(names=names, rotations=[w * r * w.inv() for r in rots], positions=pos @ world.T,
                         bone_dirs=bone_dirs, fps=1.0 / bvh.frame_time)
    clip = retarget(skel, found.mapping, scale=scale, name=name or path.stem, source=str(path),
                    hips=(found.mapping["left_hip"], found.mapping["right_hip"]))
    # A file of ours keeps its heights; a foreign skeleton's feet differ from ours, and a
    # capture's floor may drift, so its clip's floor follows its contacts.
    placed = clip.on_contact_floor() if floor == "contacts" else clip.on_floor()
    return BvhImport(clip=clip if ours else placed, convention=found.convention.name,
                     mapping=dict(found.mapping), scale=float(scale), up=_axis_label(world[2]),
                     forward=_axis_label(world[0]), leg=leg)


def load_bvh(path: str | Path, *, mapping: dict[str, str] | None = None, scale: float | None = None,
             name: str | None = None, floor: str = "contacts") -> MotionClip:
    """Read a BVH file as a clip on our character (``import_bvh``'s clip)."""
    return import_bvh(path, mapping=mapping, scale=scale, name=name, floor=floor).clip


# ----------------------------------------------------------------------------- export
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
