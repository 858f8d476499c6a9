"""Reading and writing clips: our npz format, and one entry point for every importer."""

from __future__ import annotations

import json
import zipfile
from pathlib import Path

import numpy as np

from pdp.character import BODY_NAMES, JOINT_NAMES
from pdp.motion.clip import ClipError, MotionClip, Segment

FORMAT = "pdp-motion-clip"
VERSION = 1


def save_npz(clip: MotionClip, path: str | Path) -> Path:
    """Write ``clip`` (plus its velocities and body positions, for other tools) atomically."""
    path = Path(path)
    meta = {"format": FORMAT, "version": VERSION, "name": clip.name, "fps": clip.fps, "loop": clip.loop,
            "source": clip.source, "joint_names": list(JOINT_NAMES), "body_names": list(BODY_NAMES),
            "frames": "root_pos (T,3) m world z-up; root_quat (T,4) wxyz; joints (T,28) rad",
            "segments": [seg.to_dict() for seg in clip.segments]}
    tmp = path.with_name(path.name + ".tmp.npz")
    np.savez_compressed(tmp, meta=np.array(json.dumps(meta)), root_pos=clip.root_pos, root_quat=clip.root_quat,
                        joints=clip.joints, qvel=clip.qvel, body_pos=clip.body_pos)
    tmp.replace(path)
    return path


def load_npz(path: str | Path) -> MotionClip:
    """Read a clip written by ``save_npz`` (never runs code: no pickle)."""
    path = Path(path)
    try:
        data = np.load(path, allow_pickle=False)
        meta = json.loads(str(data["meta"]))
    except FileNotFoundError:
        raise ClipError(f"{path}: no such file") from None
    except (zipfile.BadZipFile, ValueError, OSError, KeyError, json.JSONDecodeError) as e:
        raise ClipError(f"{path}: not a pdp clip file ({type(e).__name__}: {e})") from None
    if meta.get("format") != FORMAT:
        raise ClipError(f"{path}: not a pdp clip file (format {meta.get('format')!r})")
    if meta.get("version", 0) > VERSION:
        raise ClipError(f"{path}: written by a newer pdp (clip format {meta['version']}); upgrade pdp")
    if meta.get("joint_names") != list(JOINT_NAMES):
        raise ClipError(f"{path}: the clip's joints do not match this character's; re-import it")
    try:
        segments = tuple(Segment(**seg) for seg in meta.get("segments", []))
    except TypeError as e:
        raise ClipError(f"{path}: its segments are not readable ({e})") from None
    return MotionClip(name=meta["name"], fps=float(meta["fps"]), root_pos=data["root_pos"],
                      root_quat=data["root_quat"], joints=data["joints"], loop=bool(meta["loop"]),
                      source=meta.get("source", str(path)), segments=segments)


def load_any(path: str | Path, **kwargs) -> MotionClip:
    """A clip from any supported file, chosen by its suffix and content:
    ``.bvh``; ``.npz`` (ours, or AMASS with ``poses``/``trans``); ``.txt``/``.json`` (DeepMimic)."""
    from pdp.motion.amass import load_amass
    from pdp.motion.bvh import load_bvh
    from pdp.motion.deepmimic import load_deepmimic

    path = Path(path)
    if not path.exists():
        raise ClipError(f"{path}: no such file")
    suffix = path.suffix.lower()
    if suffix == ".bvh":
        return load_bvh(path, **kwargs)
    if suffix == ".npz":
        try:
            keys = set(np.load(path, allow_pickle=False).files)
        except (zipfile.BadZipFile, ValueError, OSError) as e:
            raise ClipError(f"{path}: not a readable .npz file ({e})") from None
        return load_npz(path) if "meta" in keys else load_amass(path, **kwargs)
    if suffix in (".txt", ".json"):
        return load_deepmimic(path, **kwargs)
    raise ClipError(f"{path}: unknown motion format {suffix!r}; use .bvh, .npz (ours or AMASS) or DeepMimic .txt")


def import_file(path: str | Path, *, mapping: dict[str, str] | None = None,
                floor: str = "contacts") -> tuple[MotionClip, str | None]:
    """A clip from any supported file (``load_any``; a BVH through ``pdp.motion.bvh.import_bvh``
    with ``mapping``), and what the BVH importer inferred (its convention, axes and scale; None
    for other files). Whatever the file holds, a failure is one ``ClipError`` naming it: no input
    ends in a traceback (``pdp import``, the sandbox's uploads). ``floor``: where mocap is put
    (``pdp.motion.bvh.import_bvh``'s; a clip of ours or DeepMimic's keeps its heights)."""
    from pdp.motion.bvh import import_bvh

    if mapping is not None and Path(path).suffix.lower() != ".bvh":
        raise ClipError(f"{path}: a joint map applies to .bvh files only")
    try:
        if Path(path).suffix.lower() == ".bvh":
            found = import_bvh(path, mapping=mapping, floor=floor)
            return found.clip, found.describe()
        # An npz is ours (heights kept) or AMASS, which load_any hands the floor to.
        return load_any(path, **({"floor": floor} if Path(path).suffix.lower() == ".npz" else {})), None
    except (ClipError, OSError):
        raise
    except Exception as e:  # noqa: BLE001 -- one line, and what to do
        raise ClipError(f"{path}: cannot be imported ({type(e).__name__}: {e}); please report it with the "
                        "file") from None
