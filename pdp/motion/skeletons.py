"""Which joint of a foreign skeleton drives which body of ours: the naming conventions we know.

``CONVENTIONS`` is the one table of skeleton namings the importers read. Each convention names,
for each of our bodies, the source joint(s) that drive it; where a tuple lists several, the
first one the file has is taken. Names are compared without case, without a ``namespace:``
prefix (Mixamo's ``mixamorig:``) and without ``_``, ``-``, ``.`` or spaces. A convention's
``markers`` are joints that tell it apart from a look-alike (cgspeed's zero-length ``LHipJoint``
and ``LowerBack``); the first convention whose markers and bodies are all in the file wins.

Conventions known (``{S}`` is ``Left``/``Right``, ``{s}`` is ``l``/``r``):

=========================  ==============================================================
pdp                        our own body names (a file ``pdp export`` wrote)
cgspeed CMU                Hips, LHipJoint, {S}UpLeg, {S}Leg, {S}Foot, LowerBack, Spine1,
                           Neck, Head, {S}Arm, {S}ForeArm, {S}Hand
reduced CMU (21 joints)    the same without LHipJoint, LowerBack and Neck (has Neck1)
Mixamo                     mixamorig:Hips, Spine2, Head, {S}UpLeg, {S}Leg, {S}Foot, {S}Arm,
                           {S}ForeArm, {S}Hand
bvh11 CMU                  Hips, {S}Hip, {S}Knee, {S}Ankle, Chest2, Head, {S}Collar,
                           {S}Shoulder, {S}Elbow, {S}Wrist
Daz-friendly CMU           hip, abdomen, chest, head, {s}Thigh, {s}Shin, {s}Foot, {s}Collar,
                           {s}Shldr, {s}ForeArm, {s}Hand
generic                    Hips (or the root), the top of Spine..Spine3 / Chest, Head or
                           Neck, {S}Hip or {S}UpLeg, {S}Knee or {S}Leg, {S}Ankle or {S}Foot,
                           {S}UpperArm / {S}Arm / {S}Shoulder, {S}Elbow or {S}ForeArm,
                           {S}Wrist or {S}Hand
=========================  ==============================================================

A file none of them fits takes a user map (``pdp import FILE --map map.json``): a JSON object
from our body names to the file's joint names, e.g. ``{"pelvis": "Hips", "chest": "Spine1",
"neck": "Head", "left_hip": "LeftUpLeg", "left_knee": "LeftLeg", "left_ankle": "LeftFoot",
"left_shoulder": "LeftArm", "left_elbow": "LeftForeArm", "left_wrist": "LeftHand", ...}`` with
the right side alike. Every body is required but the wrists (a forearm without a hand joint
points at its End Site).
"""

from __future__ import annotations

import dataclasses
import json
import re
from pathlib import Path

from pdp.character import BODY_NAMES
from pdp.motion.clip import ClipError
from pdp.motion.kinematics import ROTATING_BODIES

REQUIRED: tuple[str, ...] = ("pelvis", *ROTATING_BODIES)
"""Our bodies every mapping must name: the pelvis and every body whose joint rotates."""
OPTIONAL: tuple[str, ...] = tuple(b for b in BODY_NAMES if b not in REQUIRED)
"""Bodies a mapping may name (the wrists: they only give the forearm its direction)."""
MAP_HINT = "pass a mapping: pdp import FILE --map map.json (our body names -> the file's joints; see the README)"


@dataclasses.dataclass(frozen=True)
class Convention:
    """One skeleton naming: our body -> the source joint names that may drive it, in order."""

    name: str
    joints: dict[str, tuple[str, ...]]
    markers: tuple[str, ...] = ()
    root_is_pelvis: bool = False  # the root joint drives the pelvis whatever its name

    def __post_init__(self) -> None:
        missing = [b for b in REQUIRED if b not in self.joints]
        unknown = [b for b in self.joints if b not in BODY_NAMES]
        if missing or unknown:
            raise ValueError(f"convention {self.name!r}: no names for {missing}, not our bodies: {unknown}")


def _sides(parts: dict[str, tuple[str, ...]], left: str, right: str) -> dict[str, tuple[str, ...]]:
    """Left and right entries from templates such as ``{"hip": ("{S}UpLeg",)}``."""
    out = {}
    for side, word in (("left", left), ("right", right)):
        for part, names in parts.items():
            out[f"{side}_{part}"] = tuple(n.replace("{S}", word) for n in names)
    return out


_CGSPEED_LIMBS = {"hip": ("{S}UpLeg",), "knee": ("{S}Leg",), "ankle": ("{S}Foot",),
                  "shoulder": ("{S}Arm",), "elbow": ("{S}ForeArm",), "wrist": ("{S}Hand",)}
_CGSPEED = {"pelvis": ("Hips",), "chest": ("Spine1",), "neck": ("Head",), **_sides(_CGSPEED_LIMBS, "Left", "Right")}

CONVENTIONS: tuple[Convention, ...] = (
    Convention("pdp", {b: (b,) for b in BODY_NAMES if b in REQUIRED}),
    Convention("cgspeed CMU", _CGSPEED, markers=("LHipJoint", "LowerBack")),
    Convention("reduced CMU (21 joints)", _CGSPEED, markers=("Neck1",)),
    Convention("Mixamo", {**_CGSPEED, "chest": ("Spine2",)}, markers=("Spine2",)),
    Convention("bvh11 CMU", {
        "pelvis": ("Hips",), "chest": ("Chest2",), "neck": ("Head",),
        **_sides({"hip": ("{S}Hip",), "knee": ("{S}Knee",), "ankle": ("{S}Ankle",), "shoulder": ("{S}Shoulder",),
                  "elbow": ("{S}Elbow",), "wrist": ("{S}Wrist",)}, "Left", "Right"),
    }, markers=("LeftCollar",)),
    Convention("Daz-friendly CMU", {
        "pelvis": ("hip",), "chest": ("chest",), "neck": ("head",),
        **_sides({"hip": ("{S}Thigh",), "knee": ("{S}Shin",), "ankle": ("{S}Foot",), "shoulder": ("{S}Shldr",),
                  "elbow": ("{S}ForeArm",), "wrist": ("{S}Hand",)}, "l", "r"),
    }),
    Convention("generic", {
        "pelvis": ("Hips", "Hip", "Pelvis", "Root"),
        "chest": ("Spine3", "Spine2", "UpperChest", "Chest2", "Chest", "Spine1", "Spine"),
        "neck": ("Head", "Neck1", "Neck"),
        **_sides({"hip": ("{S}Hip", "{S}UpLeg", "{S}Thigh", "{S}UpperLeg"),
                  "knee": ("{S}Knee", "{S}Leg", "{S}Shin", "{S}LowerLeg"),
                  "ankle": ("{S}Ankle", "{S}Foot"),
                  # {S}Shoulder last: where {S}Arm exists too, {S}Shoulder is the collarbone.
                  "shoulder": ("{S}UpperArm", "{S}Arm", "{S}Shoulder"),
                  "elbow": ("{S}Elbow", "{S}ForeArm", "{S}LowerArm"),
                  "wrist": ("{S}Wrist", "{S}Hand")}, "Left", "Right"),
    }, root_is_pelvis=True),
)


def name_key(name: str) -> str:
    """How joint names are compared: no namespace, no case, no separators."""
    return re.sub(r"[\s_.\-]", "", name.rsplit(":", 1)[-1]).lower()


@dataclasses.dataclass(frozen=True)
class Match:
    """A convention applied to a file: our body -> the file's joint name, and what was missing."""

    convention: Convention
    mapping: dict[str, str]
    missing: dict[str, tuple[str, ...]]  # our required body -> the names tried

    @property
    def complete(self) -> bool:
        return not self.missing


def match(convention: Convention, joint_names: list[str]) -> Match:
    """``convention`` looked up among ``joint_names`` (the first is the root)."""
    by_key: dict[str, str] = {}
    for n in joint_names:
        by_key.setdefault(name_key(n), n)
    mapping, missing = {}, {}
    for body, candidates in convention.joints.items():
        found = next((by_key[name_key(c)] for c in candidates if name_key(c) in by_key), None)
        if found is None and body == "pelvis" and convention.root_is_pelvis and joint_names:
            found = joint_names[0]
        if found is not None:
            mapping[body] = found
        elif body in REQUIRED:
            missing[body] = candidates
    return Match(convention, mapping, missing)


def _markers_present(convention: Convention, joint_names: list[str]) -> bool:
    keys = {name_key(n) for n in joint_names}
    return all(name_key(m) in keys for m in convention.markers)


def detect(joint_names: list[str], where: str) -> Match:
    """The first convention of ``CONVENTIONS`` the file's joints fit; else a one-line
    ClipError naming our bodies the closest convention could not find and how to map them."""
    for convention in CONVENTIONS:
        if _markers_present(convention, joint_names):
            m = match(convention, joint_names)
            if m.complete:
                return m
    closest = max((match(c, joint_names) for c in CONVENTIONS[1:]), key=lambda m: len(m.mapping))
    if len(closest.missing) <= 3:  # a near miss: say which names were looked for
        lacks = "; ".join(f"{body} (tried {', '.join(names)})" for body, names in closest.missing.items())
    else:
        lacks = ", ".join(closest.missing)
    shown = ", ".join(joint_names[:40]) + (f", ... ({len(joint_names)} in all)" if len(joint_names) > 40 else "")
    raise ClipError(f"{where}: no skeleton naming we know fits this file (closest: {closest.convention.name}, "
                    f"which finds no joint for {lacks}); the file's joints are {shown}; "
                    + MAP_HINT.replace("FILE", where))


def read_joint_map(path: str | Path) -> dict[str, str]:
    """A user's map JSON: ``{our body: the file's joint}`` (see the module docstring)."""
    path = Path(path)
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ClipError(f"{path}: no such map file") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise ClipError(f"{path}: not a JSON map ({type(e).__name__}: {e}); "
                        "write an object such as {\"pelvis\": \"Hips\", \"left_knee\": \"LeftLeg\", ...}") from None
    if not isinstance(data, dict) or not all(isinstance(k, str) and isinstance(v, str) for k, v in data.items()):
        raise ClipError(f"{path}: a map must be a JSON object from our body names to the file's joint names (strings)")
    unknown = [k for k in data if k not in BODY_NAMES]
    if unknown:
        raise ClipError(f"{path}: {', '.join(unknown)} {'is' if len(unknown) == 1 else 'are'} not bodies of ours; "
                        f"the map's keys are {', '.join(BODY_NAMES)}")
    return dict(data)


def apply_map(user: dict[str, str], joint_names: list[str], where: str) -> Match:
    """A user's mapping checked against the file: every required body named, every joint found
    (exactly, or by ``name_key``)."""
    missing = [b for b in REQUIRED if b not in user]
    if missing:
        raise ClipError(f"{where}: the map names no joint for {', '.join(missing)}; it needs all of "
                        f"{', '.join(REQUIRED)} (the wrists are optional)")
    exact = set(joint_names)
    by_key = {}
    for n in joint_names:
        by_key.setdefault(name_key(n), n)
    mapping, absent = {}, []
    for body, joint in user.items():
        found = joint if joint in exact else by_key.get(name_key(joint))
        if found is None:
            absent.append(f"{body} -> {joint!r}")
        else:
            mapping[body] = found
    if absent:
        raise ClipError(f"{where}: the map names joints the file does not have: {'; '.join(absent)}; "
                        f"the file's joints are {', '.join(joint_names[:40])}")
    return Match(Convention("user map", {b: (j,) for b, j in mapping.items()}), mapping, {})
