"""MP4 video of our character: a qpos sequence rendered offscreen with MuJoCo.

``write_mp4(qpos, fps, out)`` renders (T, 35) qpos frames of ``pdp.character``'s model, on a
checkered floor under a camera that follows the pelvis, to an H.264 MP4 (imageio-ffmpeg,
whose ffmpeg ships libx264), one video frame per row at ``fps``.

The frames are rendered by a child process (``python -m pdp.motion.render render FRAMES.npz
OUT.mp4``) started with ``MUJOCO_GL`` set, because MuJoCo picks its GL backend when it is
imported: the calling process (the sandbox server, ``pdp``) is left as it is. EGL (Debian:
libegl1 libegl-mesa0 libgl1-mesa-dri libopengl0) is tried first, then OSMesa (libosmesa6);
``offscreen_backend`` says which one works here, or why none does.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

from pdp.character import NQ, NUM_JOINTS

GL_BACKENDS = {  # MUJOCO_GL value -> the Debian packages it needs
    "egl": "libegl1 libegl-mesa0 libgl1-mesa-dri libopengl0",
    "osmesa": "libosmesa6",
}
CAMERA = {"distance": 3.0, "azimuth": 90.0, "elevation": -15.0}  # follows the pelvis


class RenderError(RuntimeError):
    """An MP4 that cannot be rendered here; the message says why (and what to install)."""


_backend: str | None = None  # the first GL backend that worked in this process


def _child(args: list[str], backend: str, timeout: float) -> subprocess.CompletedProcess:
    env = {**os.environ, "MUJOCO_GL": backend, "PYOPENGL_PLATFORM": backend}
    return subprocess.run([sys.executable, "-m", "pdp.motion.render", *args], env=env, capture_output=True,
                          text=True, timeout=timeout, check=False)


def _last_line(text: str) -> str:
    lines = [ln for ln in text.strip().splitlines() if ln.strip()]
    return lines[-1] if lines else "(no output)"


def offscreen_backend() -> str:
    """The MUJOCO_GL backend that renders here (probed once in a child process), or a
    RenderError saying what failed and which Debian packages would fix it."""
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
            raise RenderError("MP4 export needs MuJoCo offscreen rendering, and no backend works here: "
                              + "; ".join(failures) + f". On Debian: {fixes}")
    return _backend


def write_mp4(qpos: np.ndarray, fps: float, out: str | Path, *, width: int = 640, height: int = 480) -> Path:
    """Render the (T, 35) qpos frames to an H.264 MP4 at ``fps`` in a child process (see the
    module docstring); the file appears whole or not at all. Raises RenderError."""
    qpos, out = np.asarray(qpos, dtype=np.float64), Path(out)
    if qpos.ndim != 2 or qpos.shape[1] != NQ or not len(qpos):
        raise ValueError(f"qpos has shape {qpos.shape}, expected (T, {NQ}) with T >= 1")
    if not (fps > 0 and math.isfinite(fps)):
        raise ValueError(f"fps must be a positive number, got {fps!r}")
    backend = offscreen_backend()
    # The child writes a hidden file next to ``out`` that is then renamed over it; it must
    # end in .mp4, as ffmpeg picks the container from the name.
    fd, part = tempfile.mkstemp(dir=out.parent, prefix=f".{out.stem}.", suffix=".mp4")
    os.close(fd)
    try:
        with tempfile.TemporaryDirectory() as tmp:
            frames = Path(tmp) / "frames.npz"
            np.savez(frames, qpos=qpos)
            args = ["render", str(frames), part, "--fps", repr(float(fps)), "--width", str(width),
                    "--height", str(height)]
            try:
                done = _child(args, backend, timeout=60 + 1.0 * len(qpos))
            except subprocess.TimeoutExpired:
                raise RenderError(f"rendering the MP4 timed out ({len(qpos)} frames)") from None
        if done.returncode != 0:
            raise RenderError(f"rendering the MP4 with MUJOCO_GL={backend} failed: {_last_line(done.stderr)}")
        os.replace(part, out)
    finally:
        Path(part).unlink(missing_ok=True)
    return out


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


def _render_file(src: Path, dst: Path, fps: float, width: int, height: int) -> None:
    import imageio.v2 as imageio

    with np.load(src, allow_pickle=False) as npz:
        qpos = npz["qpos"]
    scene = _Scene(width, height)
    try:
        with imageio.get_writer(dst, format="FFMPEG", mode="I", fps=fps, codec="libx264", pixelformat="yuv420p",
                                macro_block_size=16, ffmpeg_log_level="error",
                                output_params=["-movflags", "+faststart"]) as writer:
            for q in qpos:
                writer.append_data(scene.frame(q))
    finally:
        scene.close()


def _probe() -> None:
    scene = _Scene(64, 64)
    try:
        scene.frame(np.r_[0.0, 0.0, 1.0, 1.0, 0.0, 0.0, 0.0, np.zeros(NUM_JOINTS)])
    finally:
        scene.close()


def main(argv: list[str] | None = None) -> int:
    """The render child: ``probe`` (can this MUJOCO_GL render?) or ``render FRAMES OUT``."""
    parser = argparse.ArgumentParser(prog="python -m pdp.motion.render")
    sub = parser.add_subparsers(dest="command", required=True)
    sub.add_parser("probe", help="render one small frame with the MUJOCO_GL backend")
    render = sub.add_parser("render", help="render the qpos frames of an npz (key 'qpos') to MP4")
    render.add_argument("src", type=Path)
    render.add_argument("dst", type=Path)
    render.add_argument("--fps", type=float, required=True)
    render.add_argument("--width", type=int, default=640)
    render.add_argument("--height", type=int, default=480)
    args = parser.parse_args(argv)
    try:
        if args.command == "probe":
            _probe()
        else:
            _render_file(args.src, args.dst, args.fps, args.width, args.height)
    except Exception as e:  # noqa: BLE001 -- any failure becomes one line for the parent
        print(f"{type(e).__name__}: {e}".replace("\n", " "), file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
