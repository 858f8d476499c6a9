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
