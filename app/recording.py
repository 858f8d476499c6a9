"""Recordings: what a simulated character did, kept so users can download it.

The simulation thread fills a ``Recorder`` one control step at a time; a ``RecordingStore``
writes finished recordings to a folder, one ``<id>.npz`` each (atomically), lists, loads and
exports them as the npz itself, a BVH of the motion, or an H.264 MP4 rendered offscreen.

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

MP4s are rendered by a child process (``python -m app.recording render IN OUT``) started
with ``MUJOCO_GL`` set, because MuJoCo picks its GL backend when it is imported: the server
process is left as it is. EGL (Debian: libegl1 libegl-mesa0 libgl1-mesa-dri libopengl0) is
tried first, then OSMesa (libosmesa6).
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import datetime
import json
import logging
import math
import os
import re
import secrets
import subprocess
import sys
import tempfile
import threading
import zipfile
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from pdp.character import BODY_NAMES, JOINT_NAMES, NUM_JOINTS

log = logging.getLogger(__name__)

FORMAT = "pdp-recording"
VERSION = 1
ID_PATTERN = re.compile(r"^\d{8}-\d{6}-[0-9a-f]{4}$")
FEET = ("left", "right")
NQ, NV, NU = 7 + NUM_JOINTS, 6 + NUM_JOINTS, NUM_JOINTS
EXPORT_FORMATS = {  # fmt -> media type
    "npz": "application/octet-stream",
    "bvh": "text/plain; charset=utf-8",
    "mp4": "video/mp4",
}
MAX_VIDEO_FPS = 30.0
GL_BACKENDS = {  # MUJOCO_GL value -> the Debian packages it needs
    "egl": "libegl1 libegl-mesa0 libgl1-mesa-dri libopengl0",
    "osmesa": "libosmesa6",
}
CAMERA = {"distance": 3.0, "azimuth": 90.0, "elevation": -15.0}  # follows the pelvis

# (name, per-step shape, dtype) of the arrays stored for every step.
_STEP_ARRAYS = (
    ("time", (), np.float64), ("qpos", (NQ,), np.float64), ("qvel", (NV,), np.float64),
    ("action", (NU,), np.float64), ("push_force", (2,), np.float64), ("prompt_index", (), np.int32),
)
_OTHER_ARRAYS = ("prompts", "contact_step", "contact_foot", "contact_pos")


class RecordingError(ValueError):
    """A recording that cannot be read, written or exported; the message says why."""


class UnknownRecording(KeyError):
    """No recording has this id (or the id is malformed)."""

    def __str__(self) -> str:
        return str(self.args[0])


def _vector(value: np.ndarray, shape: tuple[int, ...], name: str) -> np.ndarray:
    out = np.array(value, dtype=np.float64)
    if out.shape != shape:
        raise ValueError(f"{name} has shape {out.shape}, expected {shape}")
    return out


# ----------------------------------------------------------------------------- recorder
class Recorder:
    """An in-memory recording, filled one control step at a time (thread-safe)."""

    def __init__(self, *, checkpoint: str, clip: str, dt: float, session: str) -> None:
        if not (dt > 0 and math.isfinite(dt)):
            raise ValueError(f"dt must be a positive number, got {dt!r}")
        self.checkpoint, self.clip, self.dt, self.session = str(checkpoint), str(clip), float(dt), str(session)
        self._lock = threading.Lock()
        self._steps: dict[str, list] = {name: [] for name, _, _ in _STEP_ARRAYS}
        self._prompts: dict[str, int] = {}
        self._contacts: list[tuple[int, int, np.ndarray]] = []

    def add(self, *, time: float, qpos: np.ndarray, qvel: np.ndarray, action: np.ndarray,
            contacts: list[tuple[str, np.ndarray]], push_force: np.ndarray, prompt: str) -> None:
        """Append one control step. ``contacts``: (foot "left"/"right", world position)."""
        row = {"time": float(time), "qpos": _vector(qpos, (NQ,), "qpos"), "qvel": _vector(qvel, (NV,), "qvel"),
               "action": _vector(action, (NU,), "action"), "push_force": _vector(push_force, (2,), "push_force")}
        feet = []
        for foot, pos in contacts:
            if foot not in FEET:
                raise ValueError(f"contact foot must be 'left' or 'right', got {foot!r}")
            feet.append((FEET.index(foot), _vector(pos, (3,), "contact position")))
        with self._lock:
            step = len(self._steps["time"])
            row["prompt_index"] = self._prompts.setdefault(str(prompt), len(self._prompts))
            for name, value in row.items():
                self._steps[name].append(value)
            self._contacts += [(step, foot, pos) for foot, pos in feet]

    @property
    def steps(self) -> int:
        return len(self._steps["time"])

    def arrays(self) -> dict[str, np.ndarray]:
        """A snapshot of everything recorded so far, as the file's arrays."""
        with self._lock:
            out = {name: np.array(self._steps[name], dtype=dtype).reshape(-1, *shape)
                   for name, shape, dtype in _STEP_ARRAYS}
            out["prompts"] = np.array(list(self._prompts), dtype=np.str_).reshape(-1)
            contacts = list(self._contacts)
        out["contact_step"] = np.array([c[0] for c in contacts], dtype=np.int32)
        out["contact_foot"] = np.array([c[1] for c in contacts], dtype=np.int8)
        out["contact_pos"] = np.array([c[2] for c in contacts], dtype=np.float64).reshape(-1, 3)
        return out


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
    for name, shape, _ in _STEP_ARRAYS:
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
        missing = [n for n, _, _ in _STEP_ARRAYS if n not in npz.files] + [n for n in _OTHER_ARRAYS if n not in npz.files]
        if missing:
            raise RecordingError(f"{path}: {FORMAT} file without {', '.join(missing)}")
        rec = {name: npz[name] for name in [n for n, _, _ in _STEP_ARRAYS] + list(_OTHER_ARRAYS)}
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
            data = render_mp4(path, width=width, height=height)
        return data, EXPORT_FORMATS[fmt], f"{id}.{fmt}"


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


_backend: str | None = None  # the first GL backend that worked in this process


def _child(args: list[str], backend: str, timeout: float) -> subprocess.CompletedProcess:
    env = {**os.environ, "MUJOCO_GL": backend, "PYOPENGL_PLATFORM": backend}
    return subprocess.run([sys.executable, "-m", "app.recording", *args], env=env, capture_output=True,
                          text=True, timeout=timeout, check=False)


def _last_line(text: str) -> str:
    lines = [ln for ln in text.strip().splitlines() if ln.strip()]
    return lines[-1] if lines else "(no output)"


def offscreen_backend() -> str:
    """The MUJOCO_GL backend that renders here (probed once in a child process), or a
    RecordingError saying what failed and which Debian packages would fix it."""
    global _backend
    if _backend is None:
        failures = []
        for backend in GL_BACKENDS:
            try:
                done = _child(["probe"], backend, timeout=120)
            except subprocess.TimeoutExpired:
                failures.append(f"{backend}: the probe timed out")
                continue
            if done.returncode == 0:
                _backend = backend
                break
            failures.append(f"{backend}: {_last_line(done.stderr)}")
        else:
            fixes = "; ".join(f"apt-get install -y {pkgs} (for {b})" for b, pkgs in GL_BACKENDS.items())
            raise RecordingError("MP4 export needs MuJoCo offscreen rendering, and no backend works here: "
                                 + "; ".join(failures) + f". On Debian: {fixes}")
    return _backend


def render_mp4(path: Path, *, width: int = 640, height: int = 480) -> bytes:
    """Render a recording file to H.264 MP4 bytes in a child process (see the module docstring)."""
    backend = offscreen_backend()
    steps = len(load_recording(path)["time"])
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "video.mp4"
        args = ["render", str(path), str(out), "--width", str(width), "--height", str(height)]
        try:
            done = _child(args, backend, timeout=60 + 1.0 * steps)
        except subprocess.TimeoutExpired:
            raise RecordingError(f"{path}: rendering the MP4 timed out ({steps} steps)") from None
        if done.returncode != 0:
            raise RecordingError(f"{path}: rendering the MP4 with MUJOCO_GL={backend} failed: {_last_line(done.stderr)}")
        return out.read_bytes()


def _video_model():
    """The character's model with a checkered floor (0.5 m squares), so that motion shows
    under a camera that follows the pelvis. Same qpos layout as ``pdp.character.load_model``."""
    import mujoco

    from pdp.character import mjcf

    spec = mujoco.MjSpec.from_string(mjcf())
    spec.add_texture(name="grid", type=mujoco.mjtTexture.mjTEXTURE_2D, builtin=mujoco.mjtBuiltin.mjBUILTIN_CHECKER,
                     width=256, height=256, rgb1=[0.5, 0.55, 0.62], rgb2=[0.34, 0.38, 0.44])
    material = spec.add_material(name="grid", texrepeat=[1, 1], texuniform=True)
    material.textures[mujoco.mjtTextureRole.mjTEXROLE_RGB] = "grid"
    floor = spec.geom("floor")
    floor.material, floor.rgba = "grid", [1, 1, 1, 1]
    model = spec.compile()
    model.vis.headlight.ambient, model.vis.headlight.diffuse = [0.35] * 3, [0.55] * 3
    return model


@dataclasses.dataclass
class _Scene:
    """The character model, its state, an offscreen renderer and a pelvis-following camera.
    Only for the render child: ``mujoco`` must have been imported with MUJOCO_GL set."""

    width: int
    height: int

    def __post_init__(self) -> None:
        import mujoco

        self.mj = mujoco
        self.model = _video_model()
        self.model.vis.global_.offwidth = max(self.model.vis.global_.offwidth, self.width)
        self.model.vis.global_.offheight = max(self.model.vis.global_.offheight, self.height)
        self.data = mujoco.MjData(self.model)
        self.renderer = mujoco.Renderer(self.model, self.height, self.width)
        self.camera = mujoco.MjvCamera()
        self.camera.type = mujoco.mjtCamera.mjCAMERA_FREE
        for key, value in CAMERA.items():
            setattr(self.camera, key, value)

    def frame(self, qpos: np.ndarray) -> np.ndarray:
        """(height, width, 3) uint8 image of the character at ``qpos``."""
        self.data.qpos[:] = qpos
        self.mj.mj_kinematics(self.model, self.data)
        self.camera.lookat[:] = qpos[:3]  # the pelvis: the root of the free joint
        self.renderer.update_scene(self.data, camera=self.camera)
        self.renderer.scene.flags[self.mj.mjtRndFlag.mjRND_SHADOW] = 0  # halves software rendering time
        return self.renderer.render()

    def close(self) -> None:
        self.renderer.close()


def _render_file(src: Path, dst: Path, width: int, height: int) -> None:
    import imageio.v2 as imageio

    rec = load_recording(src)
    stride, fps = video_timing(float(rec["meta"]["dt"]))
    scene = _Scene(width, height)
    try:
        with imageio.get_writer(dst, format="FFMPEG", mode="I", fps=fps, codec="libx264", pixelformat="yuv420p",
                                macro_block_size=16, ffmpeg_log_level="error",
                                output_params=["-movflags", "+faststart"]) as writer:
            for qpos in rec["qpos"][::stride]:
                writer.append_data(scene.frame(qpos))
    finally:
        scene.close()


def _probe() -> None:
    scene = _Scene(64, 64)
    try:
        scene.frame(np.r_[0.0, 0.0, 1.0, 1.0, 0.0, 0.0, 0.0, np.zeros(NUM_JOINTS)])
    finally:
        scene.close()


def main(argv: list[str] | None = None) -> int:
    """The render child: ``probe`` (can this MUJOCO_GL render?) or ``render IN OUT``."""
    parser = argparse.ArgumentParser(prog="python -m app.recording")
    sub = parser.add_subparsers(dest="command", required=True)
    sub.add_parser("probe", help="render one small frame with the MUJOCO_GL backend")
    render = sub.add_parser("render", help="render a recording file to MP4")
    render.add_argument("src", type=Path)
    render.add_argument("dst", type=Path)
    render.add_argument("--width", type=int, default=640)
    render.add_argument("--height", type=int, default=480)
    args = parser.parse_args(argv)
    try:
        if args.command == "probe":
            _probe()
        else:
            _render_file(args.src, args.dst, args.width, args.height)
    except Exception as e:  # noqa: BLE001 -- any failure becomes one line for the parent
        print(f"{type(e).__name__}: {e}".replace("\n", " "), file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
