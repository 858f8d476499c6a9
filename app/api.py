"""The HTTP API (FastAPI) beside the viser scene, and the static landing page from web/."""

from __future__ import annotations

import dataclasses
import threading
from pathlib import Path

import uvicorn
from fastapi import FastAPI, HTTPException
from fastapi.responses import HTMLResponse
from pydantic import BaseModel

WEB_DIR = Path(__file__).resolve().parents[1] / "web"


class PushRequest(BaseModel):
    direction_deg: float = 0.0
    fraction: float = 0.15
    duration: float = 0.3


def _commands(player):
    if not hasattr(player, "controller"):
        raise HTTPException(status_code=409, detail="the kinematic viewer has no physics: start pdp-sandbox "
                                                    "with --checkpoint EXPERT_OR_POLICY.pt")
    return player.commands


def create_api(player, *, viewer_url: str) -> FastAPI:
    """Routes over one player (anything with ``snapshot()`` and a ``library``)."""
    api = FastAPI(title="PDP Sandbox", version="0.1.0")

    @api.get("/api/health")
    def health() -> dict:
        return {"status": "ok", "viewer": viewer_url}

    @api.get("/api/state")
    def state() -> dict:
        """Current clip, time and pose (qpos, world body positions)."""
        return player.snapshot()

    @api.get("/api/clips")
    def clips() -> list[dict]:
        lib = player.library
        return [{"name": n, "duration": lib.get(n).duration, "loop": lib.get(n).loop,
                 "captions": lib.captions(n)} for n in lib.names()]

    @api.post("/api/push")
    def push(request: PushRequest) -> dict:
        """Push the pelvis horizontally: direction (deg, world yaw), fraction of body weight, duration (s)."""
        commands = _commands(player)
        from app.physics import validate_push

        try:
            cmd = validate_push(request.direction_deg, request.fraction, request.duration)
        except ValueError as e:
            raise HTTPException(status_code=422, detail=str(e)) from None
        commands.put(cmd)
        return {"queued": dataclasses.asdict(cmd)}

    @api.post("/api/reset")
    def reset() -> dict:
        """Restart the simulation at the start of the current clip."""
        from app.physics import Reset

        _commands(player).put(Reset())
        return {"queued": "reset"}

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
