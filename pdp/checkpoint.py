"""Checkpoint files, for every stage: atomic saves and the one safe load.

Every file the pipeline writes with torch (experts, expert runs, policies, demonstrations) is a
dict with a ``format`` tag ("pdp-expert", "pdp-policy", ...) and a ``version``. It is read with
``torch.load(weights_only=True)`` only, so a downloaded file can never run code; the stage
that owns a format checks its tag and migrates older versions, one step per version.
"""

from __future__ import annotations

import os
from pathlib import Path


class CheckpointError(ValueError):
    """A checkpoint that cannot be used; the message names the file and what to do."""


def save_atomic(obj: dict, path: str | Path) -> Path:
    """torch.save to a temporary file beside ``path``, then rename: never a half-written file."""
    import torch

    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    torch.save(obj, tmp)
    with open(tmp, "rb") as f:
        os.fsync(f.fileno())
    os.replace(tmp, path)
    return path


def read_checkpoint(path: str | Path) -> dict:
    """The dict in a checkpoint file, loaded without running code (any format)."""
    import torch

    path = Path(path)
    if not path.exists():
        raise CheckpointError(f"{path}: no such file")
    try:
        obj = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:  # truncated, corrupt, or a pickle that needs code
        raise CheckpointError(f"{path}: not a readable checkpoint ({type(e).__name__}: {str(e)[:200]})") from None
    if not isinstance(obj, dict) or not isinstance(obj.get("format"), str):
        raise CheckpointError(f"{path}: not a pdp checkpoint (no format tag)")
    return obj


def load_checkpoint(path: str | Path, *, expect: str | tuple[str, ...]) -> dict:
    """``read_checkpoint``, checking that its format tag is ``expect`` (or one of them)."""
    obj = read_checkpoint(path)
    wanted = (expect,) if isinstance(expect, str) else expect
    if obj["format"] not in wanted:
        raise CheckpointError(f"{path}: expected a {' or '.join(repr(w) for w in wanted)} checkpoint, "
                              f"found {obj['format']!r}")
    return obj


def checkpoint_format(path: str | Path) -> str:
    """The format tag of a checkpoint file ("pdp-expert", "pdp-policy", ...), loaded safely."""
    return read_checkpoint(path)["format"]


# ----------------------------------------------------------------------------- lineage
def file_digest(path: str | Path) -> str:
    """SHA-256 (hex) of a file's bytes."""
    import hashlib

    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def parent_of(path: str | Path | None) -> dict | None:
    """The lineage's record of the file a checkpoint was made from: its name (no folder, so no
    path of this machine) and SHA-256."""
    if path is None:
        return None
    path = Path(path)
    return {"file": path.name if path.name != "expert.pt" else f"{path.parent.name}/expert.pt",
            "sha256": file_digest(path)}


def lineage_of(ck: dict) -> dict:
    """A checkpoint's lineage, with every field present (files written before lineage: empty).

    parent: ``parent_of`` the file it was warm-started from, or None;
    sittings: one dict per training sitting (date, settings, samples or steps from and to, wall s);
    machine: where it trained, in words; notes: lines for its card;
    evaluation: {"date", "protocol", "runs": [``pdp.eval.cards.evaluation``, ...]}.
    """
    lineage = dict(ck.get("lineage") or {})
    lineage.setdefault("parent", None)
    lineage.setdefault("sittings", [])
    lineage.setdefault("machine", "")
    lineage.setdefault("notes", [])
    lineage["evaluation"] = {"date": "", "protocol": "", "runs": [], **(lineage.get("evaluation") or {})}
    return lineage


def with_sitting(lineage: dict, began: tuple[int, float] | None, config: dict, *, counter: str, count: int,
                 wall_s: float) -> dict:
    """``lineage`` with the sitting in progress added, if one is (``began``: the counter and the
    wall seconds when it began)."""
    if began is None:
        return dict(lineage)
    start, wall = began
    return {**lineage, "sittings": [*lineage["sittings"], sitting(config, counter=counter, start=start, end=count,
                                                                  wall_s=wall_s - wall)]}


def sitting(config: dict, *, counter: str, start: int, end: int, wall_s: float) -> dict:
    """One training sitting: when, with which settings, from and to which ``counter`` value
    ("samples" for experts, "steps" for policies), and how long."""
    import datetime
    import os
    import platform

    return {"date": datetime.date.today().isoformat(), "config": config, "counter": counter, "from": int(start),
            "to": int(end), "wall_s": round(float(wall_s), 1), "machine": f"{os.cpu_count()}-core {platform.machine()}"}
