"""`pdp bench sandbox`: how fast one session steps, stage by stage, and whether several paced
sessions keep real time together.

One session, unpaced, on one core: ticks back to back (physics, observation, policy, scene
update into a real viser scene) for ``seconds``; the real-time factor is simulated seconds per
wall second. Load: ``sessions`` paced sessions in their threads at once, each drawing into the
scene, for ``load_seconds``; each one's real-time factor over the whole run.
"""

from __future__ import annotations

import os
import platform
import tempfile
import time
from pathlib import Path

import numpy as np

STAGES = ("physics", "observation", "policy", "scene")


def _server():
    import socket

    import viser

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    return viser.ViserServer(host="127.0.0.1", port=port, verbose=False)


def _session(server, checkpoint: str | None, name: str, store):
    from pdp.motion.library import MotionLibrary

    from app.session import Session, SessionConfig, checkpoint_names
    from app.view import SessionView

    view = SessionView(server.scene, prefix=f"/{name}", atomic=server.atomic)
    return Session(name, MotionLibrary.default(), checkpoint_names([checkpoint] if checkpoint else []), store,
                   config=SessionConfig(fall_reset_s=0.5), view=view)


def bench_sandbox(checkpoint: str | None, *, seconds: float = 10.0, sessions: int = 0,
                  load_seconds: float = 60.0) -> dict:
    import torch

    from app.recording import RecordingStore

    torch.set_num_threads(1)
    server = _server()
    store = RecordingStore(Path(tempfile.mkdtemp(prefix="pdp-bench-")))
    out: dict = {"checkpoint": checkpoint, "machine": f"{platform.machine()}, {os.cpu_count()} cores",
                 "load_before": os.getloadavg()[0]}
    try:
        s = _session(server, checkpoint, "bench", store)
        for _ in range(30):  # warm up
            s.tick()
        totals = dict.fromkeys(STAGES, 0.0)
        ticks, start = 0, time.perf_counter()
        while time.perf_counter() - start < seconds:
            s.tick()
            for k in STAGES:
                totals[k] += s.stage_ms.get(k, 0.0)
            ticks += 1
        wall = time.perf_counter() - start
        s.stop()
        out["single"] = {"ticks": ticks, "wall_s": wall, "real_time_factor": ticks * s.sim.dt / wall,
                         "ms_per_tick": 1e3 * wall / ticks, "stage_ms": {k: v / ticks for k, v in totals.items()}}
        if sessions:
            group = [_session(server, checkpoint, f"load{i}", store) for i in range(sessions)]
            first = [g.steps for g in group]
            start = time.perf_counter()
            for g in group:
                g.start()
            time.sleep(load_seconds)
            wall = time.perf_counter() - start
            rtf = [(g.steps - f) * g.sim.dt / wall for g, f in zip(group, first)]
            for g in group:
                g.stop()
            out["load"] = {"sessions": sessions, "seconds": wall, "real_time_factor": rtf,
                           "min_real_time_factor": float(np.min(rtf)), "load_during": os.getloadavg()[0]}
    finally:
        server.stop()
    return out


def format_table(r: dict) -> str:
    single = r["single"]
    lines = [f"checkpoint {r['checkpoint'] or '(kinematic viewer)'} · {r['machine']} · load {r['load_before']:.2f}",
             "", "| one session, unpaced, 1 core | value |", "|---|---|",
             f"| real-time factor | {single['real_time_factor']:.2f} |",
             f"| ms per control step (all stages) | {single['ms_per_tick']:.2f} |"]
    lines += [f"| {k} (ms) | {v:.2f} |" for k, v in single["stage_ms"].items()]
    if "load" in r:
        load = r["load"]
        lines += ["", f"| {load['sessions']} paced sessions for {load['seconds']:.0f} s | real-time factor |", "|---|---|"]
        lines += [f"| session {i} | {v:.3f} |" for i, v in enumerate(load["real_time_factor"])]
        lines += [f"| load average during | {load['load_during']:.2f} |"]
    return "\n".join(lines)
