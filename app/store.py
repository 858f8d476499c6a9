"""The recordings folder: finished recordings, one ``<id>.npz`` each, and their exports.

A ``RecordingStore`` writes a ``Recorder``'s arrays to a folder atomically under a new id
(``YYYYMMDD-HHMMSS-xxxx``), lists, loads and exports them as the npz itself, a BVH of the
motion, or an H.264 MP4 (rendered offscreen by ``pdp.motion.render``, at most
``MAX_VIDEO_FPS``, kept in ``exports/`` once rendered). ``load_recording`` is the reader of the
file format.

File layout (``np.load(allow_pickle=False)`` reads it; strings are numpy unicode arrays):

    meta          0-d str   JSON: format, version, id, checkpoint, clip, dt, session, created,
                            joint_names, body_names
    time          (T,)      s
    qpos, qvel    (T, 35), (T, 34)   MuJoCo state
    action        (T, 28)   PD targets (rad)
    push_force    (T, 2)    N, world x/y (0 when not pushed)
    prompt_index  (T,)      int into ``prompts``
    prompts       (P,)      the distinct prompts, "" for none
    contact_step  (K,)      step index of each foot contact
    contact_foot  (K,)      0 left, 1 right
    contact_pos   (K, 3)    world position (m)
"""

from __future__ import annotations

import contextlib
import datetime
import json
import logging
import math
import os
import re
import secrets
import tempfile
import threading
import zipfile
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np

from app.recorder import OTHER_ARRAYS, STEP_ARRAYS, Recorder
from pdp.character import BODY_NAMES, JOINT_NAMES
from pdp.motion.render import RenderError, write_mp4

log = logging.getLogger(__name__)

FORMAT = "pdp-recording"
VERSION = 1
ID_PATTERN = re.compile(r"^\d{8}-\d{6}-[0-9a-f]{4}$")
EXPORT_FORMATS = {  # fmt -> media type
    "npz": "application/octet-stream",
    "bvh": "text/plain; charset=utf-8",
    "mp4": "video/mp4",
}
MAX_VIDEO_FPS = 30.0
EXPORTS_DIR = "exports"  # rendered MP4s, beside the recordings they show
# Frames rendered per child process: the progress of an MP4 job moves once per part, and each
# part costs one renderer start (about a second), so parts are a few seconds of video long.
MP4_PART_FRAMES = 150


class RecordingError(ValueError):
    """A recording that cannot be read, written or exported; the message says why."""


class UnknownRecording(KeyError):
    """No recording has this id (or the id is malformed)."""

    def __str__(self) -> str:
        return str(self.args[0])


# ----------------------------------------------------------------------------- reading
@contextlib.contextmanager
def _open_npz(path: Path) -> Iterator[np.lib.npyio.NpzFile]:
    """The open archive; any failure to read it becomes a RecordingError naming the file."""
    try:
        npz = np.load(path, allow_pickle=False)
        if not isinstance(npz, np.lib.npyio.NpzFile):
            raise RecordingError(f"{path}: not a {FORMAT} file (not an npz archive)")
        with npz:
            yield npz
    except RecordingError:
        raise
    except FileNotFoundError:
        raise RecordingError(f"{path}: no such file") from None
    except (OSError, ValueError, KeyError, TypeError, EOFError, zipfile.BadZipFile) as e:
        raise RecordingError(f"{path}: not a readable {FORMAT} file (truncated or corrupt: {e})") from None


def _meta(npz: np.lib.npyio.NpzFile, path: Path) -> dict:
    if "meta" not in npz.files:
        raise RecordingError(f"{path}: not a {FORMAT} file (it has no 'meta' entry)")
    meta = json.loads(str(npz["meta"][()]))
    found = meta.get("format") if isinstance(meta, dict) else None
    if found != FORMAT:
        raise RecordingError(f"{path}: not a {FORMAT} file (meta format {found!r})")
    if meta.get("version") != VERSION:
        raise RecordingError(f"{path}: {FORMAT} version {meta.get('version')!r}; this reader reads version {VERSION}")
    return meta


def _check(rec: dict, path: Path) -> None:
    """Shapes and indices agree with each other and with the layout."""
    t = len(rec["time"])
    for name, shape, _ in STEP_ARRAYS:
        if rec[name].shape != (t, *shape):
            raise RecordingError(f"{path}: {name} has shape {rec[name].shape}, expected {(t, *shape)}")
    k = len(rec["contact_step"])
    if rec["contact_foot"].shape != (k,) or rec["contact_pos"].shape != (k, 3):
        raise RecordingError(f"{path}: the contact arrays disagree in length")
    if t and not (0 <= rec["prompt_index"].min() and rec["prompt_index"].max() < len(rec["prompts"])):
        raise RecordingError(f"{path}: prompt_index points outside prompts")


def load_recording(path: str | Path) -> dict:
    """Read a recording file: its arrays and ``meta`` (a dict). Raises RecordingError, naming
    the file, for a foreign, truncated or inconsistent file."""
    path = Path(path)
    with _open_npz(path) as npz:
        meta = _meta(npz, path)
        missing = [n for n, _, _ in STEP_ARRAYS if n not in npz.files] + [n for n in OTHER_ARRAYS if n not in npz.files]
        if missing:
            raise RecordingError(f"{path}: {FORMAT} file without {', '.join(missing)}")
        rec = {name: npz[name] for name in [n for n, _, _ in STEP_ARRAYS] + list(OTHER_ARRAYS)}
    _check(rec, path)
    return {"meta": meta, **rec}


def _summary(meta: dict, steps: int, prompts: np.ndarray) -> dict:
    return {
        "id": meta["id"], "steps": int(steps), "duration_s": round(steps * float(meta["dt"]), 6),
        "clip": meta["clip"], "checkpoint": meta["checkpoint"], "session": meta["session"],
        "created": meta["created"], "prompts": [str(p) for p in prompts if str(p)],
    }


def read_summary(path: str | Path) -> dict:
    """The listing entry of a file, reading only its meta, time and prompts."""
    path = Path(path)
    with _open_npz(path) as npz:
        meta = _meta(npz, path)
        return _summary(meta, len(npz["time"]), npz["prompts"])


# ----------------------------------------------------------------------------- store
def _write_atomic(path: Path, arrays: dict[str, np.ndarray]) -> None:
    """Write an npz through a hidden temp file in the same folder and ``os.replace``: the
    file either appears whole or not at all."""
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.stem}.", suffix=".part")
    try:
        with os.fdopen(fd, "wb") as f:
            np.savez(f, **arrays)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


class RecordingStore:
    """A folder of finished recordings, one ``<id>.npz`` each."""

    def __init__(self, root: Path) -> None:
        self.root = Path(root)
        self.root.mkdir(parents=True, exist_ok=True)
        self._lock = threading.Lock()

    def path(self, id: str) -> Path:
        """The file of an existing recording; UnknownRecording for a malformed or unknown id."""
        if not isinstance(id, str) or not ID_PATTERN.match(id):
            raise UnknownRecording(f"{id!r} is not a recording id (expected YYYYMMDD-HHMMSS-xxxx)")
        path = self.root / f"{id}.npz"
        if not path.is_file():
            raise UnknownRecording(f"no recording {id!r} in {self.root}")
        return path

    def save(self, rec: Recorder) -> dict:
        """Write ``rec`` as a new recording; returns its summary (as ``list`` gives it)."""
        arrays = rec.arrays()
        if not len(arrays["time"]):
            raise RecordingError("nothing to save: the recording has no step")
        now = datetime.datetime.now(datetime.UTC)
        with self._lock:
            id = self._new_id(now)
            meta = {"format": FORMAT, "version": VERSION, "id": id, "checkpoint": rec.checkpoint, "clip": rec.clip,
                    "dt": rec.dt, "session": rec.session, "created": now.isoformat(timespec="milliseconds"),
                    "joint_names": list(JOINT_NAMES), "body_names": list(BODY_NAMES)}
            _write_atomic(self.root / f"{id}.npz", {"meta": np.array(json.dumps(meta)), **arrays})
        return _summary(meta, len(arrays["time"]), arrays["prompts"])

    def _new_id(self, now: datetime.datetime) -> str:
        while True:
            id = f"{now:%Y%m%d-%H%M%S}-{secrets.token_hex(2)}"
            if not (self.root / f"{id}.npz").exists():
                return id

    def list(self) -> list[dict]:
        """Summaries of every finished recording, newest first; unreadable files are skipped."""
        out = []
        for path in self.root.glob("*.npz"):
            if not ID_PATTERN.match(path.stem):
                continue
            try:
                out.append(read_summary(path))
            except RecordingError as e:
                log.warning("skipping recording: %s", e)
        return sorted(out, key=lambda s: (s["created"], s["id"]), reverse=True)

    def load(self, id: str) -> dict:
        """The arrays and meta of recording ``id`` (see ``load_recording``)."""
        return load_recording(self.path(id))

    def export(self, id: str, fmt: str, *, width: int = 640, height: int = 480) -> tuple[bytes, str, str]:
        """(content, media type, download file name) of recording ``id`` as ``fmt``."""
        if fmt not in EXPORT_FORMATS:
            raise ValueError(f"unknown export format {fmt!r}; allowed: {', '.join(EXPORT_FORMATS)}")
        path = self.path(id)
        if fmt == "npz":
            data = path.read_bytes()
        elif fmt == "bvh":
            data = bvh_bytes(load_recording(path))
        else:
            data = self.render_mp4(id, width=width, height=height).read_bytes()
        return data, EXPORT_FORMATS[fmt], f"{id}.{fmt}"

    def _video_path(self, id: str, width: int, height: int) -> Path:
        return self.root / EXPORTS_DIR / f"{id}-{width}x{height}.mp4"

    def video(self, id: str, *, width: int = 640, height: int = 480) -> Path | None:
        """The MP4 of recording ``id`` at this size if it has been rendered (``render_mp4``), else None."""
        out = self._video_path(id, width, height)
        return out if out.is_file() and out.stat().st_mtime_ns >= self.path(id).stat().st_mtime_ns else None

    def render_mp4(self, id: str, *, width: int = 640, height: int = 480,
                   progress: Callable[[float], None] | None = None) -> Path:
        """The MP4 of recording ``id`` (``<root>/exports/<id>-<width>x<height>.mp4``), rendered now
        unless it was before; ``progress`` hears the fraction done. RecordingError where it cannot
        be rendered here."""
        path = self.path(id)
        done = self.video(id, width=width, height=height)
        if done is None:
            out = self._video_path(id, width, height)
            out.parent.mkdir(exist_ok=True)
            done = render_mp4_file(path, out, width=width, height=height, progress=progress)
        if progress is not None:
            progress(1.0)
        return done


# ----------------------------------------------------------------------------- BVH
def to_motion_clip(rec: dict):
    """The recorded motion as a ``pdp.motion.clip.MotionClip`` (one frame per step)."""
    from pdp.motion.clip import ClipError, MotionClip

    meta, q = rec["meta"], rec["qpos"]
    try:
        return MotionClip(name=meta["id"], fps=1.0 / meta["dt"], root_pos=q[:, :3], root_quat=q[:, 3:7],
                          joints=q[:, 7:], loop=False,
                          source=f"{FORMAT} {meta['id']} (clip {meta['clip']}, checkpoint {meta['checkpoint']})")
    except ClipError as e:
        raise RecordingError(f"recording {meta['id']} cannot be exported as motion: {e}") from None


def bvh_bytes(rec: dict) -> bytes:
    """The recorded motion as a BVH file on our skeleton (``pdp.motion.bvh.write_bvh``)."""
    from pdp.motion.bvh import write_bvh

    with tempfile.TemporaryDirectory() as tmp:
        return write_bvh(to_motion_clip(rec), Path(tmp) / "motion.bvh").read_bytes()


# ----------------------------------------------------------------------------- MP4
def video_timing(dt: float) -> tuple[int, float]:
    """(step stride, video fps): every stride-th step is a frame, at most MAX_VIDEO_FPS."""
    stride = max(1, math.ceil(1.0 / (dt * MAX_VIDEO_FPS) - 1e-6))
    return stride, 1.0 / (dt * stride)


def _chunks(frames: int, size: int) -> list[range]:
    return [range(i, min(i + size, frames)) for i in range(0, frames, size)]


def _concat_mp4(parts: list[Path], out: Path) -> None:
    """Join H.264 MP4 parts of one size and frame rate into ``out`` without re-encoding."""
    import subprocess

    import imageio_ffmpeg

    listing = out.with_suffix(".txt")
    listing.write_text("".join(f"file '{p.resolve()}'\n" for p in parts))
    done = subprocess.run([imageio_ffmpeg.get_ffmpeg_exe(), "-y", "-loglevel", "error", "-f", "concat", "-safe", "0",
                           "-i", str(listing), "-c", "copy", "-movflags", "+faststart", str(out)],
                          capture_output=True, text=True, timeout=120, check=False)
    if done.returncode != 0:
        raise RecordingError(f"joining the MP4 parts failed: {done.stderr.strip()[-300:]}")


def render_mp4_file(path: Path, out: Path, *, width: int = 640, height: int = 480,
                    progress: Callable[[float], None] | None = None) -> Path:
    """A recording file rendered as H.264 MP4 at ``out`` (``pdp.motion.render.write_mp4``), in parts
    of ``MP4_PART_FRAMES`` frames so that ``progress`` hears the fraction done after each; the file
    appears whole or not at all. RecordingError where it cannot be rendered here."""
    rec = load_recording(path)
    stride, fps = video_timing(float(rec["meta"]["dt"]))
    qpos = rec["qpos"][::stride]
    chunks = _chunks(len(qpos), MP4_PART_FRAMES)
    with tempfile.TemporaryDirectory(dir=out.parent, prefix=f".{out.stem}.") as tmp:
        parts = []
        try:
            for i, frames in enumerate(chunks):
                parts.append(write_mp4(qpos[frames.start:frames.stop], fps, Path(tmp) / f"part{i:04d}.mp4",
                                       width=width, height=height))
                if progress is not None:
                    progress(0.95 * (i + 1) / len(chunks))  # the last 5 %: joining the parts
        except RenderError as e:
            raise RecordingError(f"{path}: {e}") from None
        joined = Path(tmp) / "video.mp4"
        if len(parts) == 1:
            parts[0].replace(joined)
        else:
            _concat_mp4(parts, joined)
        os.replace(joined, out)
    return out


def render_mp4(path: Path, *, width: int = 640, height: int = 480) -> bytes:
    """A recording file as H.264 MP4 bytes (see ``render_mp4_file``)."""
    with tempfile.TemporaryDirectory() as tmp:
        return render_mp4_file(Path(path), Path(tmp) / "video.mp4", width=width, height=height).read_bytes()
