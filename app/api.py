"""The HTTP API (FastAPI) beside the viser scene, and the static landing page from web/.

Every route that acts on a character takes ``?session=ID`` (``GET /api/sessions`` lists them;
with exactly one session running it may be left out). Handlers validate their input, then only
enqueue a command for the session's thread: a bad request gets a 4xx naming the bad value and
the simulation keeps stepping.
"""

from __future__ import annotations

import threading
from pathlib import Path

import uvicorn
from fastapi import FastAPI, HTTPException, Query, Response
from fastapi.responses import HTMLResponse
from pydantic import BaseModel

from app import commands as cmd
from app.sessions import SessionError, SessionManager
from app.store import RecordingError

WEB_DIR = Path(__file__).resolve().parents[1] / "web"
FORMATS = ("npz", "bvh", "mp4")


class PushRequest(BaseModel):
    direction_deg: float = 0.0
    fraction: float = 0.15
    duration: float = 0.3
    relative: bool = False  # direction from the character's facing (0 forward, 90 left) instead of world yaw


class PromptRequest(BaseModel):
    text: str


class ResetRequest(BaseModel):
    clip: str | None = None


class SeekRequest(BaseModel):
    time: float


class PauseRequest(BaseModel):
    paused: bool


class SpeedRequest(BaseModel):
    factor: float


class CheckpointRequest(BaseModel):
    name: str


class RecordRequest(BaseModel):
    on: bool


def _checked(make, *args):
    try:
        return make(*args)
    except ValueError as e:
        raise HTTPException(status_code=422, detail=str(e)) from None


def create_api(manager: SessionManager, *, viewer_url: str) -> FastAPI:
    api = FastAPI(title="PDP Sandbox", version="0.2.0",
                  description="Drive the sandbox's simulated characters: one session per browser tab or API client.")

    def session(session_id: str | None):
        try:
            return manager.get(session_id)
        except SessionError as e:
            raise HTTPException(status_code=e.status, detail=str(e)) from None

    def physics(session_id: str | None):
        s = session(session_id)
        if not s.sim.physics:
            raise HTTPException(status_code=409, detail="the kinematic viewer has no physics: start pdp-sandbox "
                                                        "with --checkpoint EXPERT_OR_POLICY.pt")
        return s

    def queued(s, command) -> dict:
        s.commands.put(command)
        return {"session": s.id, "queued": type(command).__name__.lower(), "command": vars(command)}

    Session = Query(None, description="session id (GET /api/sessions); optional with one session")

    @api.get("/api/health")
    def health() -> dict:
        return {"status": "ok", "mode": manager.mode, "viewer": viewer_url, "sessions": len(manager.list()),
                "max_sessions": manager.max_sessions, "checkpoints": list(manager.checkpoints)}

    @api.get("/api/sessions")
    def sessions() -> list[dict]:
        return manager.list()

    @api.post("/api/sessions", status_code=201)
    def new_session() -> dict:
        """A session without a browser view (counts towards --max-sessions)."""
        try:
            s = manager.create_headless()
        except SessionError as e:
            raise HTTPException(status_code=e.status, detail=str(e)) from None
        return {"session": s.id}

    @api.delete("/api/sessions/{session_id}")
    def close_session(session_id: str) -> dict:
        """End a session (a recording in progress is saved)."""
        if not manager.close(session_id):
            raise HTTPException(status_code=404, detail=f"no session {session_id!r}; GET /api/sessions lists them")
        return {"closed": session_id}

    @api.get("/api/state")
    def state(session_id: str | None = Session) -> dict:
        """Time, pose (qpos, world body positions), reference, contacts, prompt, real-time factor."""
        return session(session_id).snapshot()

    @api.get("/api/clips")
    def clips() -> list[dict]:
        lib = manager.library
        return [{"name": n, "duration": lib.get(n).duration, "loop": lib.get(n).loop,
                 "captions": lib.captions(n)} for n in lib.names()]

    @api.post("/api/push")
    def push(request: PushRequest, session_id: str | None = Session) -> dict:
        """Push the pelvis horizontally: direction (deg), fraction of body weight, duration (s)."""
        s = physics(session_id)
        return queued(s, _checked(cmd.validate_push, request.direction_deg, request.fraction, request.duration,
                                  request.relative))

    @api.post("/api/prompt")
    def prompt(request: PromptRequest, session_id: str | None = Session) -> dict:
        """Set the text prompt ("" clears it)."""
        return queued(session(session_id), _checked(cmd.validate_prompt, request.text))

    @api.post("/api/reset")
    def reset(request: ResetRequest | None = None, session_id: str | None = Session) -> dict:
        """Start the current clip (or ``clip``) again."""
        s = session(session_id)
        clip = request.clip if request else None
        if clip is not None and clip not in s.sim.clips:
            raise HTTPException(status_code=422, detail=f"clip {clip!r} is not one of {', '.join(s.sim.clips)}")
        return queued(s, cmd.Reset(clip))

    @api.post("/api/seek")
    def seek(request: SeekRequest, session_id: str | None = Session) -> dict:
        """Put the reference (and the character) at this clip time (s)."""
        return queued(session(session_id), _checked(cmd.validate_seek, request.time))

    @api.post("/api/pause")
    def pause(request: PauseRequest, session_id: str | None = Session) -> dict:
        return queued(session(session_id), cmd.Pause(request.paused))

    @api.post("/api/step")
    def step(session_id: str | None = Session) -> dict:
        """One control step (while paused)."""
        return queued(session(session_id), cmd.Step())

    @api.post("/api/speed")
    def speed(request: SpeedRequest, session_id: str | None = Session) -> dict:
        return queued(session(session_id), _checked(cmd.validate_speed, request.factor))

    @api.post("/api/checkpoint")
    def checkpoint(request: CheckpointRequest, session_id: str | None = Session) -> dict:
        """Switch the session to another loaded checkpoint (``checkpoints`` in /api/health)."""
        s = session(session_id)
        if request.name not in manager.checkpoints:
            raise HTTPException(status_code=422, detail=f"checkpoint {request.name!r} is not loaded; loaded: "
                                                        f"{', '.join(manager.checkpoints) or 'none'}")
        return queued(s, cmd.UseCheckpoint(request.name))

    @api.post("/api/recording")
    def recording(request: RecordRequest, session_id: str | None = Session) -> dict:
        """Start (on) or stop (off: saved, listed in /api/recordings) the session's recording."""
        return queued(session(session_id), cmd.Record(request.on))

    @api.get("/api/recordings")
    def recordings() -> list[dict]:
        """Every finished recording, newest first."""
        return manager.store.list()

    @api.get("/api/recordings/{recording_id}")
    def download(recording_id: str, format: str = Query("npz", description="npz, bvh or mp4")) -> Response:
        if format not in FORMATS:
            raise HTTPException(status_code=422, detail=f"format must be one of {', '.join(FORMATS)}, got {format!r}")
        try:
            content, media_type, filename = manager.store.export(recording_id, format)
        except KeyError as e:
            raise HTTPException(status_code=404, detail=str(e.args[0] if e.args else e)) from None
        except RecordingError as e:
            raise HTTPException(status_code=501 if format == "mp4" else 500, detail=str(e)) from None
        return Response(content, media_type=media_type,
                        headers={"content-disposition": f'attachment; filename="{filename}"'})

    @api.get("/", response_class=HTMLResponse)
    def index() -> str:
        page = WEB_DIR / "index.html"
        html = page.read_text() if page.exists() else "<h1>PDP Sandbox</h1><p>3D view: {{VIEWER_URL}}</p>"
        return html.replace("{{VIEWER_URL}}", viewer_url)

    return api


class ApiServer:
    """uvicorn in a background thread, stoppable."""

    def __init__(self, app: FastAPI, host: str, port: int) -> None:
        self.server = uvicorn.Server(uvicorn.Config(app, host=host, port=port, log_level="warning"))
        self.thread = threading.Thread(target=self.server.run, name="api", daemon=True)

    def start(self) -> None:
        self.thread.start()

    def stop(self) -> None:
        self.server.should_exit = True
        self.thread.join(timeout=5.0)
