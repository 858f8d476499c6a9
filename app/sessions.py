"""The sessions of one sandbox server: one per browser tab (and per API client that asks),
up to a cap, so one machine's cores are never shared by more characters than it can step.

Browser tabs get ``tab-<client id>`` sessions when they connect and lose them when their
websocket closes; ``POST /api/sessions`` makes ``api-<n>`` sessions without a view, which end
once no request has addressed them for ``session_idle`` seconds (the client went away; its slot
is freed, and a recording in progress is saved first). The HTTP API addresses a session by id
(``?session=ID``); with one session it may be omitted.
"""

from __future__ import annotations

import itertools
import math
import os
import threading
import time
from collections import OrderedDict

import viser

from pdp.motion.library import MotionLibrary

from app.jobs import JobRunner
from app.loop import Turns
from app.inference import Predictors
from app.session import Session, SessionConfig
from app.sim import checkpoint_contents
from app.store import RecordingStore
from app.view import SessionView

DEFAULT_SESSION_IDLE_S = 120.0
KEPT_ENDINGS = 200  # why recently ended sessions ended, to answer a late request with the reason


class SessionError(Exception):
    """A session request that cannot be met; ``status`` is the HTTP code it maps to."""

    def __init__(self, message: str, status: int) -> None:
        super().__init__(message)
        self.status = status


FULL_RATE_SESSIONS = 4
"""Up to this many sessions, each tab's scene is drawn at every control tick (30 Hz); past it,
at every second one (15 Hz), while the physics keeps its 30 Hz. The sessions take turns at one
interpreter, and drawing a tab's scene (30 pose messages a tick, serialised by viser's websocket
thread) is a quarter of the server's work with 8 tabs."""


class SessionManager:
    def __init__(self, library: MotionLibrary, checkpoints: dict[str, str], store: RecordingStore, *,
                 max_sessions: int = 4, clip: str | None = None, config: SessionConfig = SessionConfig(),
                 api_url: str = "", session_idle: float = DEFAULT_SESSION_IDLE_S, batched: bool = True) -> None:
        """``batched``: the sessions of a policy checkpoint share one forward pass per control
        tick (``app.inference``); off, each runs its own."""
        if not (session_idle > 0 and math.isfinite(session_idle)):
            raise ValueError(f"--session-idle must be a positive number of seconds, got {session_idle!r}")
        self.library, self.checkpoints, self.store = library, checkpoints, store
        self.max_sessions, self.clip, self.config, self.api_url = max_sessions, clip, config, api_url
        self.session_idle = float(session_idle)
        self.sessions: dict[str, Session] = {}
        self._lock = threading.Lock()
        self._api_ids = itertools.count(1)
        self._last_request: dict[str, float] = {}  # API session -> time.monotonic() of its last request
        self._endings: OrderedDict[str, str] = OrderedDict()
        self._stopping: set[str] = set()  # ended, saving its recording: listed until saved, refused requests
        self.refused = self.expired = 0
        self.jobs = JobRunner()
        self.turns = Turns()
        self.predictors = Predictors(checkpoint_contents, turns=self.turns) if batched else None
        self._closing = threading.Event()
        self._reaper = threading.Thread(target=self._expire_idle, name="session-reaper", daemon=True)
        self._reaper.start()

    @property
    def mode(self) -> str:
        return "physics" if self.checkpoints else "kinematic"

    def _captions(self) -> list[str]:
        return [cap for name in self.library.names() for cap in self.library.captions(name)[:1]]

    def _create(self, session_id: str, view: SessionView | None) -> Session:
        with self._lock:
            if len(self.sessions) >= self.max_sessions:
                self.refused += 1
                raise SessionError(f"the sandbox is full: {self.max_sessions} sessions run already (--max-sessions); "
                                   "close a tab or try again later", 503)
            self.sessions[session_id] = None  # reserve the slot while the session builds
        try:
            session = Session(session_id, self.library, self.checkpoints, self.store, clip=self.clip,
                              predictors=self.predictors, turns=self.turns,
                              config=self.config, view=view)
        except BaseException:
            with self._lock:
                self.sessions.pop(session_id, None)
            raise
        with self._lock:
            self.sessions[session_id] = session
        session.start()
        self._set_scene_rates()
        return session

    def _set_scene_rates(self) -> None:
        """Past ``FULL_RATE_SESSIONS`` sessions, each tab's scene is drawn at half the control rate."""
        with self._lock:
            live = [s for s in self.sessions.values() if s is not None]
        for s in live:
            if s.view is not None:
                s.view.scene_every = 2 if len(live) > FULL_RATE_SESSIONS else 1

    # ----------------------------------------------------------------------------- browser tabs
    def attach(self, server: viser.ViserServer) -> None:
        server.on_client_connect(self._connect)
        server.on_client_disconnect(lambda client: self.close(f"tab-{client.client_id}"))

    def _connect(self, client: viser.ClientHandle) -> None:
        view = SessionView(client.scene, client.gui, client.camera, api_url=self.api_url, captions=self._captions(),
                           atomic=client.atomic, jobs=self.jobs)
        try:
            self._create(f"tab-{client.client_id}", view)
        except SessionError as e:
            with client.gui.add_modal("PDP Sandbox is full"):
                client.gui.add_markdown(f"{e}. Each tab simulates its own character; this machine runs at most "
                                        f"{self.max_sessions} at once.")

    # ----------------------------------------------------------------------------- API
    def create_headless(self) -> Session:
        session = self._create(f"api-{next(self._api_ids)}", None)
        with self._lock:
            if self.sessions.get(session.id) is session:
                self._last_request[session.id] = time.monotonic()  # idle from when it is ready
        return session

    def get(self, session_id: str | None) -> Session:
        """The session a request addresses (the only one, when ``session_id`` is None); the request
        counts as activity of that session, postponing its idle end."""
        with self._lock:
            live = {k: v for k, v in self.sessions.items() if v is not None and k not in self._stopping}
            ending = self._endings.get(session_id) if session_id is not None else None
        if session_id is not None:
            if session_id not in live:
                why = f" (it ended: {ending})" if ending else ""
                raise SessionError(f"no session {session_id!r}{why}; GET /api/sessions lists them, "
                                   "POST /api/sessions makes one", 404)
            session = live[session_id]
        elif not live:
            raise SessionError("no session yet: open the 3D view in a browser, or POST /api/sessions", 404)
        elif len(live) > 1:
            raise SessionError(f"{len(live)} sessions run ({', '.join(live)}): pass ?session=ID", 409)
        else:
            session = next(iter(live.values()))
        with self._lock:
            if session.id in self._last_request:
                self._last_request[session.id] = time.monotonic()
        return session

    def idle_seconds(self, session_id: str) -> float | None:
        """Seconds since a request last addressed this API session (None for a browser tab's)."""
        with self._lock:
            at = self._last_request.get(session_id)
        return None if at is None else time.monotonic() - at

    def _expire_idle(self) -> None:
        # Checked a few times per idle period: a session ends at most a quarter period late.
        interval = min(1.0, self.session_idle / 4)
        while not self._closing.wait(interval):
            now = time.monotonic()
            with self._lock:
                idle = [sid for sid, at in self._last_request.items()
                        if now - at > self.session_idle and self.sessions.get(sid) is not None]
            for sid in idle:
                if self.close(sid, reason=f"no request for {self.session_idle:g} s (--session-idle)"):
                    self.expired += 1
            with self._lock:
                broken = [(sid, s.fault) for sid, s in self.sessions.items() if s is not None and s.fault]
            for sid, fault in broken:  # its ticks kept failing (logged): free the slot, say why
                self.close(sid, reason=f"its ticks kept failing ({fault}); the server's log has the traceback")

    def list(self) -> list[dict]:
        with self._lock:
            live = [s for s in self.sessions.values() if s is not None]
        return [{"session": s.id, "checkpoint": s.checkpoint, "clip": s.sim.clip, "browser": s.view is not None,
                 "real_time_factor": s.rtf, "behind_real_time": s.behind, "recording": s.recorder is not None,
                 "idle_s": self.idle_seconds(s.id), "failed_ticks": s.failed_ticks} for s in live]

    def load(self) -> dict:
        """How loaded the machine is: its cores and each session's real-time factor."""
        sessions = self.list()
        return {"cpus": os.cpu_count(), "load_average": list(os.getloadavg()) if hasattr(os, "getloadavg") else None,
                "sessions": len(sessions), "max_sessions": self.max_sessions,
                "behind_real_time": [s["session"] for s in sessions if s["behind_real_time"]],
                "real_time_factors": {s["session"]: s["real_time_factor"] for s in sessions},
                "session_idle_s": self.session_idle, "expired": self.expired, "refused": self.refused,
                "batched_inference": self.predictors.stats() if self.predictors is not None else None}

    def close(self, session_id: str, reason: str = "closed") -> bool:
        """End a session (its recording in progress is saved first) and free its slot. It refuses
        requests from now on, and leaves the listing (and its slot) once its recording is saved,
        so a client that sees it gone finds the recording."""
        with self._lock:
            session = self.sessions.get(session_id)
            if session is None or session_id in self._stopping:  # unknown, still being built, or ending
                return False
            self._stopping.add(session_id)
            self._last_request.pop(session_id, None)
            self._endings[session_id] = reason
            while len(self._endings) > KEPT_ENDINGS:
                self._endings.popitem(last=False)
        try:
            session.stop()
        finally:
            with self._lock:
                self.sessions.pop(session_id, None)
                self._stopping.discard(session_id)
        self._set_scene_rates()
        return True

    def close_all(self) -> None:
        self._closing.set()
        self._reaper.join(timeout=5.0)
        for sid in list(self.sessions):
            self.close(sid, reason="the server stopped")
        self.jobs.close()
        if self.predictors is not None:
            self.predictors.close()
