"""The kinematic viewer: a library clip played on the character, with a picker and a timeline.

GUI callbacks only put commands on a queue; the player thread owns the playback state,
applies the commands between frames and redraws the scene (STYLE: the GUI only enqueues).
"""

from __future__ import annotations

import dataclasses
import queue

import mujoco
import numpy as np
import viser

from pdp.character import BODY_NAMES, ModelIds, load_model
from pdp.motion.library import MotionLibrary

from app.loop import PacedPlayer
from app.scene import CharacterView, add_ground

FRAME_RATE = 30.0  # scene updates per second


@dataclasses.dataclass(frozen=True)
class Select:
    clip: str


@dataclasses.dataclass(frozen=True)
class Seek:
    time: float


@dataclasses.dataclass(frozen=True)
class Play:
    playing: bool


@dataclasses.dataclass(frozen=True)
class Speed:
    factor: float


@dataclasses.dataclass
class PlaybackState:
    clip: str
    time: float = 0.0
    playing: bool = True
    speed: float = 1.0


@dataclasses.dataclass(frozen=True)
class GuiHandles:
    clip: viser.GuiDropdownHandle
    playing: viser.GuiCheckboxHandle
    timeline: viser.GuiSliderHandle
    speed: viser.GuiSliderHandle
    info: viser.GuiMarkdownHandle


def build_gui(server: viser.ViserServer, library: MotionLibrary, state: PlaybackState,
              commands: "queue.Queue[object]") -> GuiHandles:
    """The playback panel; every callback only enqueues a command."""
    clip = library.get(state.clip)
    with server.gui.add_folder("Motion"):
        picker = server.gui.add_dropdown("Clip", tuple(library.names()), initial_value=state.clip)
        playing = server.gui.add_checkbox("Play", initial_value=state.playing)
        timeline = server.gui.add_slider("Time (s)", min=0.0, max=round(clip.duration, 3), step=0.01,
                                         initial_value=0.0)
        speed = server.gui.add_slider("Speed", min=0.1, max=2.0, step=0.1, initial_value=1.0)
        info = server.gui.add_markdown("")

    def from_user(fn):
        # Programmatic updates (the player moving the slider) arrive with client None.
        return lambda event: None if event.client is None else fn(event.target.value)

    picker.on_update(from_user(lambda v: commands.put(Select(v))))
    playing.on_update(from_user(lambda v: commands.put(Play(bool(v)))))
    timeline.on_update(from_user(lambda v: commands.put(Seek(float(v)))))
    speed.on_update(from_user(lambda v: commands.put(Speed(float(v)))))
    return GuiHandles(picker, playing, timeline, speed, info)


class KinematicPlayer(PacedPlayer):
    """Plays library clips on the character in a viser scene, in its own thread."""

    period = 1.0 / FRAME_RATE

    def __init__(self, server: viser.ViserServer, library: MotionLibrary, *, clip: str = "walk") -> None:
        library.get(clip)  # a clear error for an unknown name
        super().__init__("kinematic-player")
        self.server = server
        self.library = library
        self.state = PlaybackState(clip=clip)
        self.model = load_model()
        self.data = mujoco.MjData(self.model)
        self.ids = ModelIds.of(self.model)
        add_ground(server)
        self.character = CharacterView.add(server, self.model)
        self.gui = build_gui(server, library, self.state, self.commands)
        self._apply_pose()

    # ----------------------------------------------------------------------------- loop
    def apply(self, cmd) -> None:
        if isinstance(cmd, Select) and cmd.clip in self.library:
            self.state.clip, self.state.time = cmd.clip, 0.0
            self.gui.timeline.max = round(self.library.get(cmd.clip).duration, 3)
        elif isinstance(cmd, Seek):
            self.state.time = float(np.clip(cmd.time, 0.0, self.library.get(self.state.clip).duration))
        elif isinstance(cmd, Play):
            self.state.playing = cmd.playing
        elif isinstance(cmd, Speed):
            self.state.speed = float(np.clip(cmd.factor, 0.05, 4.0))

    def tick(self) -> None:
        if self.state.playing:
            self._advance(self.period * self.state.speed)
        self._apply_pose()

    def _advance(self, dt: float) -> None:
        clip = self.library.get(self.state.clip)
        # The timeline shows one pass of the clip; playback wraps to its start.
        self.state.time = (self.state.time + dt) % clip.duration if clip.duration > 0 else 0.0

    def _apply_pose(self) -> None:
        clip = self.library.get(self.state.clip)
        self.data.qpos[:] = clip.sample_qpos(self.state.time)
        mujoco.mj_kinematics(self.model, self.data)
        xpos = self.data.xpos[self.ids.bodies]
        xquat = self.data.xquat[self.ids.bodies]
        self.character.update(xpos, xquat)
        self.gui.timeline.value = round(self.state.time, 2)
        self.gui.info.content = f"**{clip.name}** — {clip.duration:.2f} s, {'loops' if clip.loop else 'plays once'}"
        self.publish({
                "mode": "kinematic",
                "clip": clip.name,
                "time": self.state.time,
                "duration": clip.duration,
                "playing": self.state.playing,
                "speed": self.state.speed,
                "qpos": self.data.qpos.tolist(),
                "body_names": list(BODY_NAMES),
                "body_pos": xpos.tolist(),
            })
