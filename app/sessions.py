"""The sessions of one sandbox server: one per browser tab (and per API client that asks),
up to a cap, so one machine's cores are never shared by more characters than it can step.

Browser tabs get ``tab-<client id>`` sessions when they connect and lose them when they close;
``POST /api/sessions`` makes ``api-<n>`` sessions without a view. The HTTP API addresses a
session by id (``?session=ID``); with one session it may be omitted.
"""

from __future__ import annotations

import itertools
import threading

import viser

from pdp.motion.library import MotionLibrary

from app.session import Session, SessionConfig
from app.store import RecordingStore
from app.view import SessionView


class SessionError(Exception):
    """A session request that cannot be met; ``status`` is the HTTP code it maps to."""

    def __init__(self, message: str, status: int) -> None:
        super().__init__(message)
        self.status = status


class SessionManager:
    def __init__(self, library: MotionLibrary, checkpoints: dict[str, str], store: RecordingStore, *,
                 max_sessions: int = 4, clip: str | None = None, config: SessionConfig = SessionConfig(),
                 api_url: str = "") -> None:
        self.library, self.checkpoints, self.store = library, checkpoints, store
        self.max_sessions, self.clip, self.config, self.api_url = max_sessions, clip, config, api_url
        self.sessions: dict[str, Session] = {}
        self._lock = threading.Lock()
        self._api_ids = itertools.count(1)
        self.refused = 0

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
                              config=self.config, view=view)
        except BaseException:
            with self._lock:
                self.sessions.pop(session_id, None)
            raise
        with self._lock:
            self.sessions[session_id] = session
        session.start()
        return session

    # ----------------------------------------------------------------------------- browser tabs
    def attach(self, server: viser.ViserServer) -> None:
        server.on_client_connect(self._connect)
        server.on_client_disconnect(lambda client: self.close(f"tab-{client.client_id}"))

    def _connect(self, client: viser.ClientHandle) -> None:
        view = SessionView(client.scene, client.gui, client.camera, api_url=self.api_url, captions=self._captions(),
                           atomic=client.atomic)
        try:
            self._create(f"tab-{client.client_id}", view)
        except SessionError as e:
            with client.gui.add_modal("PDP Sandbox is full"):
                client.gui.add_markdown(f"{e}. Each tab simulates its own character; this machine runs at most "
                                        f"{self.max_sessions} at once.")

    # ----------------------------------------------------------------------------- API
    def create_headless(self) -> Session:
        return self._create(f"api-{next(self._api_ids)}", None)

    def get(self, session_id: str | None) -> Session:
        with self._lock:
            live = {k: v for k, v in self.sessions.items() if v is not None}
        if session_id is not None:
            if session_id not in live:
                raise SessionError(f"no session {session_id!r}; GET /api/sessions lists them", 404)
            return live[session_id]
        if not live:
            raise SessionError("no session yet: open the 3D view in a browser, or POST /api/sessions", 404)
        if len(live) > 1:
            raise SessionError(f"{len(live)} sessions run ({', '.join(live)}): pass ?session=ID", 400)
        return next(iter(live.values()))

    def list(self) -> list[dict]:
        with self._lock:
            live = [s for s in self.sessions.values() if s is not None]
        return [{"session": s.id, "checkpoint": s.checkpoint, "clip": s.sim.clip, "browser": s.view is not None,
                 "real_time_factor": s.rtf, "recording": s.recorder is not None} for s in live]

    def close(self, session_id: str) -> bool:
        with self._lock:
            session = self.sessions.pop(session_id, None)
        if session is None:
            return False
        session.stop()
        return True

    def close_all(self) -> None:
        for sid in list(self.sessions):
            self.close(sid)
