"""Clips users bring: a BVH or npz file's bytes (the panel's upload button, ``POST /api/clips``)
imported onto our character, under a name no clip of the session has."""

from __future__ import annotations

import dataclasses
import re
import tempfile
from pathlib import Path

from pdp.motion.clip import ClipError, MotionClip
from pdp.motion.io import import_file

MAX_UPLOAD_BYTES = 32 * 1024 * 1024
UPLOAD_SUFFIXES = (".bvh", ".npz")
FILENAME_PATTERN = r"^[A-Za-z0-9][A-Za-z0-9_. -]{0,99}\.(bvh|BVH|npz|NPZ)$"


def clip_name(filename: str, taken: set[str]) -> str:
    """The file's stem as a clip name (letters, digits, ``_`` and ``-``), numbered past ``taken``."""
    stem = re.sub(r"[^A-Za-z0-9_-]+", "_", Path(filename).stem).strip("_") or "upload"
    name, k = stem, 2
    while name in taken:
        name, k = f"{stem}_{k}", k + 1
    return name


def import_upload(filename: str, data: bytes, taken: set[str]) -> tuple[MotionClip, str | None]:
    """The clip of an uploaded file (named by ``clip_name``) and what the importer inferred; a
    ``ClipError`` naming the file for anything else, a file too big or of another kind included."""
    suffix = Path(filename).suffix.lower()
    if suffix not in UPLOAD_SUFFIXES:
        raise ClipError(f"{filename}: upload a .bvh or an .npz clip (pdp import, pdp stitch), not {suffix or 'a file without a suffix'!r}")
    if len(data) > MAX_UPLOAD_BYTES:
        raise ClipError(f"{filename}: {len(data) / 2**20:.1f} MiB; uploads are at most {MAX_UPLOAD_BYTES // 2**20} MiB")
    if not data:
        raise ClipError(f"{filename}: the file is empty")
    with tempfile.TemporaryDirectory(prefix="pdp-upload-") as folder:
        path = Path(folder) / f"upload{suffix}"
        path.write_bytes(data)
        try:
            clip, inferred = import_file(path)
        except ClipError as e:
            raise ClipError(str(e).replace(str(path), filename)) from None
    if clip.num_frames < 2:
        raise ClipError(f"{filename}: {clip.num_frames} frame; a clip to track needs at least 2")
    return dataclasses.replace(clip, name=clip_name(filename, taken)), inferred
