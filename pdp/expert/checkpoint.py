"""Expert files: atomic saves, safe loads (``weights_only=True``), and the policy payload."""

from __future__ import annotations

import os
from pathlib import Path

EXPERT_FORMAT = "pdp-expert"
EXPERT_VERSION = 1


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


def load_checkpoint(path: str | Path, *, expect: str) -> dict:
    """Load a checkpoint without running code; check its format tag."""
    import torch

    path = Path(path)
    if not path.exists():
        raise CheckpointError(f"{path}: no such file")
    try:
        obj = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:  # truncated, corrupt, or a pickle that needs code
        raise CheckpointError(f"{path}: not a readable checkpoint ({type(e).__name__}: {str(e)[:200]})") from None
    if not isinstance(obj, dict) or obj.get("format") != expect:
        found = obj.get("format") if isinstance(obj, dict) else type(obj).__name__
        raise CheckpointError(f"{path}: expected a {expect!r} checkpoint, found {found!r}")
    return obj


def checkpoint_format(path: str | Path) -> str:
    """The format tag of a checkpoint file ("pdp-expert", "pdp-policy", ...), loaded safely."""
    import torch

    path = Path(path)
    if not path.exists():
        raise CheckpointError(f"{path}: no such file")
    try:
        obj = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:
        raise CheckpointError(f"{path}: not a readable checkpoint ({type(e).__name__}: {str(e)[:200]})") from None
    if not isinstance(obj, dict) or not isinstance(obj.get("format"), str):
        raise CheckpointError(f"{path}: not a pdp checkpoint (no format tag)")
    return obj["format"]


def expert_payload(model, cfg, obs_size: int, stats: dict) -> dict:
    """What a trained expert ships as: weights (with the normalizer), config, layout, stats."""
    return {"format": EXPERT_FORMAT, "version": EXPERT_VERSION, "config": cfg.to_dict(),
            "model": model.state_dict(), "obs_size": obs_size, "clips": list(cfg.clips), "stats": stats}
