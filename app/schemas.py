"""The HTTP API's request and response models: every constraint a handler enforces is declared
here, so the OpenAPI spec says what the server accepts.

The names a request may use (checkpoints and clips) are known when the app is created, so
``request_models`` builds their enums then. Requests are strict (a number is a JSON number,
never a string), finite (no NaN or infinity) and closed (an unknown field is an error, not
silently dropped: a typo in ``fraction`` must not push with the default).
"""

from __future__ import annotations

import dataclasses
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, create_model

from app import commands as cmd
from app.store import ID_PATTERN

SESSION_ID_PATTERN = r"^(tab|api)-[0-9]{1,12}$"
RECORDING_ID_PATTERN = ID_PATTERN.pattern
JOB_ID_PATTERN = r"^[0-9a-f]{12}$"
# One line of text: no control character but the tab (``commands.validate_prompt`` says so too).
PROMPT_PATTERN = r"^[^\x00-\x08\x0a-\x1f]*$"
ExportFormat = Literal["npz", "bvh", "mp4"]


class Request(BaseModel):
    model_config = ConfigDict(strict=True, allow_inf_nan=False, extra="forbid")


class PushRequest(Request):
    direction_deg: float = Field(0.0, description="yaw the push points to (deg): world, or from the facing")
    fraction: float = Field(0.15, gt=0.0, le=cmd.MAX_PUSH_FRACTION, description="force, as a fraction of body weight")
    duration: float = Field(0.3, gt=0.0, le=cmd.MAX_PUSH_SECONDS, description="seconds")
    relative: bool = Field(False, description="direction from the character's facing (0 forward, 90 left)")


class PromptRequest(Request):
    text: str = Field(max_length=cmd.MAX_PROMPT_CHARS, pattern=PROMPT_PATTERN,
                      description='one line of text; "" clears the prompt')


class SeekRequest(Request):
    time: float = Field(ge=0.0, description="clip time (s)")


class PauseRequest(Request):
    paused: bool


class SpeedRequest(Request):
    factor: float = Field(ge=cmd.SPEEDS[0], le=cmd.SPEEDS[1], description="playback speed (1: real time)")


class RecordRequest(Request):
    on: bool = Field(description="true starts a recording, false stops and saves it")


@dataclasses.dataclass(frozen=True)
class RequestModels:
    """The models whose fields name what this server has loaded."""

    reset: type[BaseModel]
    checkpoint: type[BaseModel]


def _names(values: list[str], fallback: type) -> type:
    """A Literal of ``values``, or ``fallback`` where there are none (the kinematic viewer loads
    no checkpoint: any name is then answered 409)."""
    return Literal[tuple(values)] if values else fallback  # type: ignore[return-value]


CLIP_NAME_PATTERN = r"^[A-Za-z0-9_.:-]{1,100}$"


def request_models(checkpoints: list[str], clips: list[str]) -> RequestModels:
    """``clips`` (the library's at start-up) are documented; a session may hold more (its
    uploads), so a clip is any name, and one the session's checkpoint does not offer is a 409."""
    shown = ", ".join(clips[:20]) + (", ..." if len(clips) > 20 else "")
    reset = create_model("ResetRequest", __base__=Request,
                         clip=(str | None, Field(None, pattern=CLIP_NAME_PATTERN,
                                                 description=f"a clip of the session (GET /api/state: clips; the "
                                                             f"library: {shown}; or one uploaded with POST "
                                                             "/api/clips); default: the current one")))
    about = "a loaded checkpoint (checkpoints in /api/health)"
    name = (_names(checkpoints, str), Field(description=about) if checkpoints else Field(max_length=200, description=about))
    checkpoint = create_model("CheckpointRequest", __base__=Request, name=name)
    return RequestModels(reset=reset, checkpoint=checkpoint)


# ----------------------------------------------------------------------------- answers
class Queued(BaseModel):
    session: str
    queued: str = Field(description="the command put on the session's queue")
    command: dict


class Created(BaseModel):
    session: str


class ClipAdded(BaseModel):
    session: str
    clip: str = Field(description="its name in the session's clips (the file's stem, numbered if taken)")
    frames: int
    fps: float
    duration_s: float
    inferred: str | None = Field(description="what the BVH importer inferred: convention, axes, scale")
    clips: list[str] = Field(description="the session's clips now; it switched to the new one")


class Closed(BaseModel):
    closed: str


class RecordingSummary(BaseModel):
    id: str
    steps: int
    duration_s: float
    clip: str
    checkpoint: str
    session: str
    created: str
    prompts: list[str]


class Stopped(BaseModel):
    session: str
    saved: RecordingSummary | None = Field(description="the recording saved, listed in /api/recordings "
                                                       "(null: nothing was being recorded)")


class Job(BaseModel):
    job: str
    kind: str
    recording: str
    status: Literal["queued", "running", "done", "failed"]
    progress: float = Field(ge=0.0, le=1.0)
    error: str | None = None
    url: str = Field(description="GET this for the job's progress")
    download: str | None = Field(None, description="the file, once done")
