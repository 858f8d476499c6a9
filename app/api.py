"""The HTTP API (FastAPI) beside the viser scene, and the static landing page from web/.

Every route that acts on a character takes ``?session=ID`` (``GET /api/sessions`` lists them;
with exactly one session running it may be left out). Handlers validate their input, then only
enqueue a command for the session's thread: a bad request gets a 4xx naming the bad value and
the simulation keeps stepping.
"""

import threading
from concurrent.futures import Future
from concurrent.futures import TimeoutError as FutureTimeout
from pathlib import Path
from typing import Annotated

import uvicorn
from fastapi import Body, FastAPI, Path as PathParam, Query, Request, Response
from fastapi.responses import FileResponse, HTMLResponse
from starlette.concurrency import run_in_threadpool

from pdp.motion.clip import ClipError

from app import commands as cmd
from app import schemas as sc
from app.errors import ApiProblem, AsciiJSONResponse, install, responses
from app.jobs import Job, submit_mp4
from app.sessions import SessionError, SessionManager
from app.store import RecordingError, UnknownRecording
from app.uploads import FILENAME_PATTERN, MAX_UPLOAD_BYTES, import_upload

WEB_DIR = Path(__file__).resolve().parents[1] / "web"
STOP_TIMEOUT_S = 10.0  # how long a stop waits for the session thread to save the recording

SessionId = Annotated[str | None, Query(alias="session", pattern=sc.SESSION_ID_PATTERN,
                                        description="session id (GET /api/sessions); optional with one session")]
RecordingId = Annotated[str, PathParam(pattern=sc.RECORDING_ID_PATTERN, description="YYYYMMDD-HHMMSS-xxxx")]
JobId = Annotated[str, PathParam(pattern=sc.JOB_ID_PATTERN)]
UploadName = Annotated[str, Query(pattern=FILENAME_PATTERN, description="the file's name: NAME.bvh or NAME.npz")]


def _checked(make, *args):
    """A command built by ``commands.validate_*`` (the same checks the GUI's input gets)."""
    try:
        return make(*args)
    except ValueError as e:
        raise ApiProblem(422, str(e)) from None


def _job_answer(job: Job) -> dict:
    download = f"/api/recordings/{job.key}?format={job.kind}" if job.status == "done" else None
    return {"job": job.id, "kind": job.kind, "recording": job.key, "status": job.status,
            "progress": round(job.progress, 4), "error": job.error, "url": f"/api/jobs/{job.id}",
            "download": download}


def create_api(manager: SessionManager, *, viewer_url: str) -> FastAPI:
    api = FastAPI(title="PDP Sandbox", version="0.3.0", default_response_class=AsciiJSONResponse,
                  description="Drive the sandbox's simulated characters: one session per browser tab or API client. "
                              "Every error answers with the ApiError shape: `detail`, one line naming the bad value "
                              "and what to do. An API session ends after --session-idle seconds without a request.")
    install(api)
    models = sc.request_models(list(manager.checkpoints), list(manager.library.names()))
    ResetRequest, CheckpointRequest = models.reset, models.checkpoint

    def session(session_id: str | None):
        try:
            return manager.get(session_id)
        except SessionError as e:
            raise ApiProblem(e.status, str(e)) from None

    def physics(session_id: str | None):
        s = session(session_id)
        if not s.sim.physics:
            raise ApiProblem(409, "the kinematic viewer has no physics: start pdp-sandbox with "
                                  "--checkpoint EXPERT_OR_POLICY.pt")
        return s

    def queued(s, command) -> dict:
        s.commands.put(command)
        shown = {k: v for k, v in vars(command).items() if k != "reply"}
        return {"session": s.id, "queued": type(command).__name__.lower(), "command": shown}

    on_session = responses(404, 409, 422)
    with_body = responses(400, 404, 409, 422)  # 400: a body that is not JSON at all

    @api.get("/api/health")
    def health() -> dict:
        """Up, and how loaded: sessions, their real-time factors, the machine's cores."""
        return {"status": "ok", "mode": manager.mode, "viewer": viewer_url, "sessions": len(manager.list()),
                "max_sessions": manager.max_sessions, "checkpoints": list(manager.checkpoints), "load": manager.load()}

    @api.get("/api/sessions")
    def sessions() -> list[dict]:
        return manager.list()

    @api.post("/api/sessions", status_code=201, response_model=sc.Created, responses=responses(503))
    def new_session() -> dict:
        """A session without a browser view (counts towards --max-sessions). It ends after
        --session-idle seconds with no request addressed to it (a recording in progress is saved)."""
        try:
            s = manager.create_headless()
        except SessionError as e:
            raise ApiProblem(e.status, str(e), headers={"Retry-After": "10"} if e.status == 503 else None) from None
        return {"session": s.id}

    @api.delete("/api/sessions/{session_id}", response_model=sc.Closed, responses=responses(404, 422))
    def close_session(session_id: Annotated[str, PathParam(pattern=sc.SESSION_ID_PATTERN)]) -> dict:
        """End a session (a recording in progress is saved)."""
        if not manager.close(session_id):
            raise ApiProblem(404, f"no session {session_id!r}; GET /api/sessions lists them")
        return {"closed": session_id}

    @api.get("/api/state", responses=on_session)
    def state(session_id: SessionId = None) -> dict:
        """Time, pose (qpos, world body positions), reference, contacts, prompt, real-time factor
        (``behind_real_time`` when it runs below 0.9 of its speed)."""
        return session(session_id).snapshot()

    @api.get("/api/clips")
    def clips() -> list[dict]:
        lib = manager.library
        return [{"name": n, "duration": lib.get(n).duration, "loop": lib.get(n).loop,
                 "captions": lib.captions(n)} for n in lib.names()]

    @api.post("/api/clips", status_code=201, response_model=sc.ClipAdded, responses=responses(404, 409, 413, 422, 504),
              openapi_extra={"requestBody": {"required": True, "description": "the file's bytes", "content": {
                  "application/octet-stream": {"schema": {"type": "string", "format": "binary"}}}}})
    async def add_clip(request: Request, filename: UploadName, session_id: SessionId = None) -> dict:
        """Bring your own motion: a BVH or npz clip (``pdp import``, ``pdp stitch``) as the
        request body; it is imported onto the character and the session switches to it (its
        checkpoint must track any reference: the universal tracker, a tracking policy, or the
        kinematic viewer). Only this session's picker holds it."""
        s = session(session_id)
        data = bytearray()
        async for chunk in request.stream():
            data += chunk
            if len(data) > MAX_UPLOAD_BYTES:
                raise ApiProblem(413, f"{filename}: larger than {MAX_UPLOAD_BYTES // 2**20} MiB; trim the clip")
        try:
            clip, inferred = await run_in_threadpool(import_upload, filename, bytes(data), set(s.library.names()))
        except ClipError as e:
            raise ApiProblem(422, str(e)) from None
        reply: Future = Future()
        s.commands.put(cmd.AddClip(clip, reply=reply))
        try:
            outcome = await run_in_threadpool(reply.result, STOP_TIMEOUT_S)
        except FutureTimeout:
            raise ApiProblem(504, f"session {s.id!r} did not take the clip within {STOP_TIMEOUT_S:g} s") from None
        if isinstance(outcome, Exception):
            raise ApiProblem(409, str(outcome))
        return {"session": s.id, "clip": clip.name, "frames": clip.num_frames, "fps": clip.fps,
                "duration_s": clip.duration, "inferred": inferred, "clips": outcome}

    @api.post("/api/push", response_model=sc.Queued, responses=with_body)
    def push(request: sc.PushRequest, session_id: SessionId = None) -> dict:
        """Push the pelvis horizontally: direction (deg), fraction of body weight, duration (s)."""
        s = physics(session_id)
        return queued(s, _checked(cmd.validate_push, request.direction_deg, request.fraction, request.duration,
                                  request.relative))

    @api.post("/api/prompt", response_model=sc.Queued, responses=with_body)
    def prompt(request: sc.PromptRequest, session_id: SessionId = None) -> dict:
        """Set the text prompt ("" clears it)."""
        return queued(session(session_id), _checked(cmd.validate_prompt, request.text))

    @api.post("/api/reset", response_model=sc.Queued, responses=with_body)
    def reset(request: Annotated[ResetRequest | None, Body()] = None, session_id: SessionId = None) -> dict:
        """Start the current clip (or ``clip``, one of the session's checkpoint's clips) again."""
        s = session(session_id)
        clip = request.clip if request else None
        if clip is not None and clip not in s.sim.clips:
            raise ApiProblem(409, f"clip {clip!r} is not one of {s.checkpoint}'s clips: {', '.join(s.sim.clips)}; "
                                  "switch the checkpoint (POST /api/checkpoint) or pick one of these")
        return queued(s, cmd.Reset(clip))

    @api.post("/api/seek", response_model=sc.Queued, responses=with_body)
    def seek(request: sc.SeekRequest, session_id: SessionId = None) -> dict:
        """Put the reference (and the character) at this clip time (s)."""
        return queued(session(session_id), _checked(cmd.validate_seek, request.time))

    @api.post("/api/pause", response_model=sc.Queued, responses=with_body)
    def pause(request: sc.PauseRequest, session_id: SessionId = None) -> dict:
        return queued(session(session_id), cmd.Pause(request.paused))

    @api.post("/api/step", response_model=sc.Queued, responses=on_session)
    def step(session_id: SessionId = None) -> dict:
        """One control step (while paused)."""
        return queued(session(session_id), cmd.Step())

    @api.post("/api/speed", response_model=sc.Queued, responses=with_body)
    def speed(request: sc.SpeedRequest, session_id: SessionId = None) -> dict:
        return queued(session(session_id), _checked(cmd.validate_speed, request.factor))

    @api.post("/api/checkpoint", response_model=sc.Queued, responses=with_body)
    def checkpoint(request: CheckpointRequest, session_id: SessionId = None) -> dict:
        """Switch the session to another loaded checkpoint (``checkpoints`` in /api/health)."""
        s = session(session_id)
        if request.name not in manager.checkpoints:
            raise ApiProblem(409, f"checkpoint {request.name!r} is not loaded (the kinematic viewer loads none); "
                                  "start pdp-sandbox with --checkpoint FILE.pt")
        return queued(s, cmd.UseCheckpoint(request.name))

    @api.post("/api/recording", response_model=sc.Queued | sc.Stopped, responses=responses(400, 404, 409, 422, 504))
    def recording(request: sc.RecordRequest, session_id: SessionId = None) -> dict:
        """Start (on: queued) or stop (off: answers once the recording is saved, with its summary;
        it is then listed in /api/recordings) the session's recording."""
        s = session(session_id)
        if request.on:
            return queued(s, cmd.Record(True))
        reply: Future = Future()
        s.commands.put(cmd.Record(False, reply=reply))
        try:
            saved = reply.result(timeout=STOP_TIMEOUT_S)
        except FutureTimeout:
            if not s.closed:
                raise ApiProblem(504, f"session {s.id!r} did not save its recording within {STOP_TIMEOUT_S:g} s "
                                      "(the machine is overloaded); it will be listed in /api/recordings once "
                                      "saved") from None
            saved = s.last_recording  # it ended meanwhile, saving the recording as it stopped
        return {"session": s.id, "saved": saved}

    @api.get("/api/recordings")
    def recordings() -> list[dict]:
        """Every finished recording, newest first."""
        return manager.store.list()

    def recording_path(recording_id: str) -> Path:
        try:
            return manager.store.path(recording_id)
        except UnknownRecording as e:
            raise ApiProblem(404, f"{e}; GET /api/recordings lists them") from None

    @api.get("/api/recordings/{recording_id}", responses={
        200: {"content": {"application/octet-stream": {}, "text/plain": {}, "video/mp4": {}},
              "description": "the file, as an attachment"}, **responses(404, 409, 422, 500)},
        response_class=Response)
    def download(recording_id: RecordingId,
                 format: Annotated[sc.ExportFormat, Query(description="npz, bvh, or mp4 once rendered "
                                                                      "(POST /api/recordings/ID/mp4)")] = "npz"
                 ) -> Response:
        recording_path(recording_id)
        headers = {"content-disposition": f'attachment; filename="{recording_id}.{format}"'}
        if format == "mp4":
            video = manager.store.video(recording_id)
            if video is None:
                job = manager.jobs.latest("mp4", recording_id)
                state = f"its render is {job.status} ({100 * job.progress:.0f} %, GET /api/jobs/{job.id}); " \
                    if job is not None else ""
                raise ApiProblem(409, f"recording {recording_id!r} has no MP4 yet: {state}"
                                      f"POST /api/recordings/{recording_id}/mp4 renders it")
            return FileResponse(video, media_type="video/mp4", headers=headers)
        try:
            content, media_type, _ = manager.store.export(recording_id, format)
        except UnknownRecording as e:
            raise ApiProblem(404, str(e)) from None
        except RecordingError as e:
            raise ApiProblem(500, str(e)) from None
        return Response(content, media_type=media_type, headers=headers)

    @api.post("/api/recordings/{recording_id}/mp4", status_code=202, response_model=sc.Job,
              responses=responses(404, 422))
    def render(recording_id: RecordingId) -> dict:
        """Render the recording as an MP4, in the background: answers at once with the job
        (poll its ``url`` for progress; ``download`` appears when it is done)."""
        recording_path(recording_id)
        return _job_answer(submit_mp4(manager.jobs, manager.store, recording_id))

    @api.get("/api/jobs/{job_id}", response_model=sc.Job, responses=responses(404, 422))
    def job(job_id: JobId) -> dict:
        """A background job's status and progress (0 to 1), and its download once done."""
        found = manager.jobs.get(job_id)
        if found is None:
            raise ApiProblem(404, f"no job {job_id!r} (jobs are kept until the server stops)")
        return _job_answer(found)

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
