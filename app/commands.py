"""The commands a session's thread applies between steps, and the checks on user input.

GUI callbacks and HTTP handlers only build one of these and put it on the session's queue;
the session thread is the only one that touches the simulation.
"""

from __future__ import annotations

import dataclasses
import math
from concurrent.futures import Future

MAX_PUSH_FRACTION = 1.0  # of body weight
MAX_PUSH_SECONDS = 2.0
MAX_PROMPT_CHARS = 500
SPEEDS = (0.05, 4.0)  # slowest and fastest playback speed


@dataclasses.dataclass(frozen=True)
class Push:
    direction_deg: float  # yaw the push points to: world, or from the character's facing
    fraction: float  # of body weight
    duration: float  # s
    relative: bool = False  # direction_deg counts from the character's facing (0 forward, 90 left)


@dataclasses.dataclass(frozen=True)
class Reset:
    clip: str | None = None


@dataclasses.dataclass(frozen=True)
class Seek:
    """Put the reference (and, with physics, the character) at this clip time."""
    time: float


@dataclasses.dataclass(frozen=True)
class Pause:
    paused: bool


@dataclasses.dataclass(frozen=True)
class Step:
    """One control step while paused."""


@dataclasses.dataclass(frozen=True)
class Speed:
    factor: float


@dataclasses.dataclass(frozen=True)
class Prompt:
    text: str
    settle: float = 0.0  # apply once no newer prompt arrived for this long (s): typing in the GUI


@dataclasses.dataclass(frozen=True)
class UseCheckpoint:
    name: str


@dataclasses.dataclass(frozen=True)
class Record:
    on: bool
    # Set by the session thread once it applied the command: the summary of the recording it
    # saved (stopping), else None. Lets the HTTP API answer a stop with the saved id.
    reply: Future | None = dataclasses.field(default=None, compare=False, repr=False)


@dataclasses.dataclass(frozen=True)
class ClearContacts:
    pass


@dataclasses.dataclass(frozen=True)
class Upload:
    """A clip file's bytes from the panel's upload button: the session imports it (off the GUI
    callback) and, as ``AddClip``, switches to it."""
    filename: str
    data: bytes = dataclasses.field(repr=False)


@dataclasses.dataclass(frozen=True)
class AddClip:
    """An imported clip for this session's picker (``POST /api/clips``); the session switches to
    it. ``reply`` gets the session's clips then, or the error that refused it."""
    clip: object  # a pdp.motion.clip.MotionClip
    reply: Future | None = dataclasses.field(default=None, compare=False, repr=False)


def _finite(name: str, value: float) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ValueError(f"{name} must be a finite number, got {value!r}")
    return float(value)


def validate_push(direction_deg: float, fraction: float, duration: float, relative: bool = False) -> Push:
    """A push from user input, or ValueError naming the bad value."""
    direction_deg = _finite("direction_deg", direction_deg)
    fraction = _finite("fraction", fraction)
    duration = _finite("duration", duration)
    if not 0.0 < fraction <= MAX_PUSH_FRACTION:
        raise ValueError(f"fraction must be in (0, {MAX_PUSH_FRACTION}] of body weight, got {fraction}")
    if not 0.0 < duration <= MAX_PUSH_SECONDS:
        raise ValueError(f"duration must be in (0, {MAX_PUSH_SECONDS}] s, got {duration}")
    return Push(direction_deg, fraction, duration, bool(relative))


def validate_prompt(text: str) -> Prompt:
    """A prompt from user input (stripped; "" clears it), or ValueError."""
    if not isinstance(text, str):
        raise ValueError(f"prompt must be a string, got {type(text).__name__}")
    if len(text) > MAX_PROMPT_CHARS:
        raise ValueError(f"prompt is {len(text)} characters; at most {MAX_PROMPT_CHARS}")
    if any(ord(c) < 32 and c not in "\t" for c in text):
        raise ValueError("prompt must be one line of printable text")
    return Prompt(" ".join(text.split()))


def validate_speed(factor: float) -> Speed:
    factor = _finite("speed", factor)
    if not SPEEDS[0] <= factor <= SPEEDS[1]:
        raise ValueError(f"speed must be in [{SPEEDS[0]}, {SPEEDS[1]}], got {factor}")
    return Speed(factor)


def validate_seek(time: float) -> Seek:
    time = _finite("time", time)
    if time < 0:
        raise ValueError(f"time must be >= 0 s, got {time}")
    return Seek(time)
