"""The physics sandbox: the character simulated in real time, driven by a loaded expert.

The simulation thread owns the environment. It steps physics and the policy at the control
rate, paced to the wall clock; when the machine is too slow it runs as fast as it can and
reports the real-time factor, never building a backlog. GUI callbacks and HTTP requests only
enqueue commands (push, reset, pause, clip), which the thread applies between steps.
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np
import torch
import viser

from pdp.character import BODY_NAMES, TOTAL_MASS
from pdp.expert.reference import ReferenceTable
from pdp.expert.vecenv import VecTrackingEnv
from pdp.motion.library import MotionLibrary
from pdp.sim.env import GRAVITY

from app.loop import PacedPlayer
from app.scene import CharacterView, add_ground, add_world, follow

SESSION_SECONDS = 600.0  # the reference runs this long, then the character starts the clip again
MAX_PUSH_FRACTION = 1.0  # of body weight
MAX_PUSH_SECONDS = 2.0


@dataclasses.dataclass(frozen=True)
class Push:
    direction_deg: float  # world yaw the push points to
    fraction: float  # of body weight
    duration: float  # s


@dataclasses.dataclass(frozen=True)
class Reset:
    clip: str | None = None


@dataclasses.dataclass(frozen=True)
class Pause:
    paused: bool


def validate_push(direction_deg: float, fraction: float, duration: float) -> Push:
    """A push from user input, or ValueError naming the bad value."""
    for name, v in (("direction_deg", direction_deg), ("fraction", fraction), ("duration", duration)):
        if not np.isfinite(v):
            raise ValueError(f"{name} must be a finite number, got {v}")
    if not 0.0 < fraction <= MAX_PUSH_FRACTION:
        raise ValueError(f"fraction must be in (0, {MAX_PUSH_FRACTION}] of body weight, got {fraction}")
    if not 0.0 < duration <= MAX_PUSH_SECONDS:
        raise ValueError(f"duration must be in (0, {MAX_PUSH_SECONDS}] s, got {duration}")
    return Push(float(direction_deg), float(fraction), float(duration))


def load_controller(path: str):
    """The controller of an expert file or a track/push policy checkpoint (the evaluator's actors,
    with a fast sampler for policies: DDIM in 3 steps)."""
    from pdp.eval.runner import load_actor

    actor = load_actor(path, steps=3, sampler="ddim")
    actor.reset(1, 0)
    return actor


class PhysicsPlayer(PacedPlayer):
    """One simulated character tracking a library clip with an expert or a policy, in its own
    thread, one control step per tick."""

    def __init__(self, server: viser.ViserServer, library: MotionLibrary, checkpoint: str, *,
                 clip: str | None = None, fall_reset_s: float = 1.5) -> None:
        super().__init__("physics")
        self.server, self.library = server, library
        self.controller = load_controller(checkpoint)
        torch.set_num_threads(1)
        self.clips = self.controller.clips
        self.clip = clip or self.clips[0]
        if self.clip not in self.clips:
            raise ValueError(f"{checkpoint} tracks {', '.join(self.clips)}, not {self.clip!r}")
        task = dataclasses.replace(self.controller.task, terminate_distance=np.inf, horizon_s=SESSION_SECONDS)
        tables = [ReferenceTable.build(library.get(c), 1.0 / 30.0, horizon_s=SESSION_SECONDS) for c in self.clips]
        self.venv = VecTrackingEnv(tables, 1, config=task, threads=1)
        self.env = self.venv.envs[0]
        self.dt = self.period = self.venv.dt
        self.fall_reset_s = fall_reset_s
        self.world = add_world(server)
        add_ground(server, prefix="/world")
        self.character = CharacterView.add(server, self.env.model, prefix="/world/character")
        self.ghost = CharacterView.add(server, self.env.model, prefix="/world/reference", ghost=True)
        self.gui = self._build_gui()
        self.paused, self.fallen_since = False, None
        self.rtf, self.policy_ms, self.steps = 0.0, 0.0, 0
        self.pushes = 0
        self._window = (time.perf_counter(), 0)  # start and steps of the real-time-factor window
        self._reset(self.clip)

    # ----------------------------------------------------------------------------- GUI
    def _build_gui(self) -> dict:
        gui = self.server.gui
        with gui.add_folder("Simulation"):
            clip = gui.add_dropdown("Clip", tuple(self.clips), initial_value=self.clip)
            paused = gui.add_checkbox("Pause", initial_value=False)
            follow_box = gui.add_checkbox("Follow the character", initial_value=True)
            reset = gui.add_button("Reset")
            info = gui.add_markdown("")
        with gui.add_folder("Push"):
            direction = gui.add_slider("Direction (deg)", min=-180, max=180, step=15, initial_value=90)
            fraction = gui.add_slider("Force (% body weight)", min=5, max=40, step=1, initial_value=15)
            duration = gui.add_slider("Duration (s)", min=0.1, max=1.0, step=0.05, initial_value=0.3)
            push = gui.add_button("Push the pelvis")
        clip.on_update(lambda e: None if e.client is None else self.commands.put(Reset(e.target.value)))
        paused.on_update(lambda e: None if e.client is None else self.commands.put(Pause(bool(e.target.value))))
        reset.on_click(lambda _: self.commands.put(Reset()))
        push.on_click(lambda _: self.commands.put(
            Push(float(direction.value), fraction.value / 100.0, float(duration.value))))
        return {"info": info, "clip": clip, "follow": follow_box}

    # ----------------------------------------------------------------------------- lifecycle
    def stop(self) -> None:
        super().stop()
        self.venv.close()

    # ----------------------------------------------------------------------------- loop
    def _reset(self, clip: str | None) -> None:
        if clip is not None and clip in self.clips:
            self.clip = clip
        c = self.clips.index(self.clip)
        self.venv.reset(np.ones(1, dtype=bool), clip=np.array([c]), start=np.array([0]))
        self.venv.next_push[:] = np.inf
        self.controller.reset(1, 0)
        self.fallen_since = None

    def apply(self, cmd) -> None:
        if isinstance(cmd, Push):
            f = cmd.fraction * TOTAL_MASS * GRAVITY
            a = np.radians(cmd.direction_deg)
            self.env.push(f * np.array([np.cos(a), np.sin(a)]), cmd.duration)
            self.pushes += 1
        elif isinstance(cmd, Reset):
            self._reset(cmd.clip)
        elif isinstance(cmd, Pause):
            self.paused = cmd.paused

    def _step(self) -> None:
        t0 = time.perf_counter()
        action = self.controller.act(self.venv)
        self.policy_ms = 1000.0 * (time.perf_counter() - t0)
        self.venv.step(action)
        self.steps += 1
        if self.env.fallen:
            self.fallen_since = self.fallen_since or time.perf_counter()
            if time.perf_counter() - self.fallen_since > self.fall_reset_s:
                self._reset(None)
        else:
            self.fallen_since = None

    def tick(self) -> None:
        start, steps = self._window
        if not self.paused:
            self._step()
            steps += 1
        self._draw()
        now = time.perf_counter()
        if now - start > 1.0:
            self.rtf = steps * self.dt / (now - start)
            start, steps = now, 0
        self._window = (start, steps)

    def _draw(self) -> None:
        d = self.env.data
        body = d.xpos[self.env.ids.bodies]
        if self.gui["follow"].value:
            follow(self.world, body[0])
        else:
            follow(self.world, np.zeros(3))
        self.character.update(body, d.xquat[self.env.ids.bodies])
        ref_q = self.venv._ref("qpos")[0]
        self.ghost.update(self.venv._ref("body_pos")[0], self.venv._ref("body_quat")[0])
        self.gui["info"].content = (f"real-time factor {self.rtf:.2f} · policy {self.policy_ms:.1f} ms · "
                                    f"{1 / self.dt:.0f} Hz control{' · fallen' if self.env.fallen else ''}")
        self.publish({
                "mode": "physics", "clip": self.clip, "time": float(self.venv.step_count[0] * self.dt),
                "paused": self.paused, "real_time_factor": self.rtf, "policy_ms": self.policy_ms,
                "control_hz": 1.0 / self.dt, "pushing": self.env.pushing, "pushes": self.pushes,
                "fallen": self.env.fallen, "qpos": d.qpos.tolist(), "reference_qpos": ref_q.tolist(),
                "body_names": list(BODY_NAMES), "body_pos": body.tolist(),
                "contacts": [{"foot": c.foot, "pos": c.pos.tolist()} for c in self.env.contacts()],
            })
