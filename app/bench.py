"""`pdp bench sandbox`: how fast one session steps, stage by stage, and whether several paced
sessions keep real time together.

One session, unpaced, on one core: ticks back to back (physics, observation, policy, scene
update into a real viser scene) for ``seconds``; the real-time factor is simulated seconds per
wall second. Load: ``sessions`` paced sessions in their threads at once, each drawing into the
scene, for ``load_seconds``; each one's real-time factor over the whole run. Prompt response
(text policies): two characters from the same start and seed, one given a new prompt; how
long until their poses part (mean root-relative body-position distance over a threshold).
"""

from __future__ import annotations

import os
import platform
import tempfile
import time
from pathlib import Path

import numpy as np

STAGES = ("physics", "observation", "policy", "scene")


def throwaway_server():
    """A viser server on a free local port, for sessions nobody watches (benchmarks, probes)."""
    import socket

    import viser

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    return viser.ViserServer(host="127.0.0.1", port=port, verbose=False)


def session_with_view(server, checkpoint: str | None, name: str, store, predictors=None, turns=None):
    """A session drawing its scene on ``server`` (under /NAME), not started: tick it yourself.
    ``turns``: the group's ``app.loop.Turns``, as a server's sessions take them."""
    from pdp.motion.library import MotionLibrary

    from app.session import Session, SessionConfig, checkpoint_names
    from app.view import SessionView

    view = SessionView(server.scene, prefix=f"/{name}", atomic=server.atomic)
    return Session(name, MotionLibrary.default(), checkpoint_names([checkpoint] if checkpoint else []), store,
                   config=SessionConfig(fall_reset_s=0.5), view=view, predictors=predictors, turns=turns)


def prompt_response(checkpoint: str, prompt: str, *, before_s: float = 2.0, after_s: float = 3.0,
                    threshold_m: float = 0.05) -> dict:
    """Simulated seconds from a prompt change until the prompted character's pose parts from an
    unprompted twin's (same start, same sampling seed: identical until then)."""
    import torch

    from pdp.motion.library import MotionLibrary

    from app.sim import PhysicsSim

    torch.set_num_threads(1)
    lib = MotionLibrary.default()
    twins = [PhysicsSim(checkpoint, lib), PhysicsSim(checkpoint, lib)]
    if not twins[0].uses_prompt:
        raise ValueError(f"{checkpoint}: not a text policy; --prompt needs one")
    before = twins[0].prompt

    def gap() -> float:
        a, b = (t.pose().body_pos for t in twins)
        return float(np.linalg.norm((a - a[:1]) - (b - b[:1]), axis=-1).mean())

    for _ in range(int(round(before_s / twins[0].dt))):
        for t in twins:
            t.step()
    twins[0].set_prompt(before)  # both plan anew now (a new prompt drops the queued actions)
    t0 = time.perf_counter()
    twins[1].set_prompt(prompt)
    embed_ms = 1e3 * (time.perf_counter() - t0)
    response, gaps = None, []
    for k in range(int(round(after_s / twins[0].dt))):
        for t in twins:
            t.step()
        gaps.append(gap())
        if response is None and gaps[-1] > threshold_m:
            response = (k + 1) * twins[0].dt
    fallen = [bool(t.pose().fallen) for t in twins]
    for t in twins:
        t.close()
    return {"from": before, "prompt": prompt, "response_s": response, "threshold_m": threshold_m,
            "embed_ms": embed_ms, "gap_end_m": gaps[-1], "fallen": fallen}


def bench_sandbox(checkpoint: str | None, *, seconds: float = 10.0, sessions: int = 0,
                  load_seconds: float = 60.0, prompts: list[str] | None = None, batched: bool = True) -> dict:
    """One session unpaced (its stages' milliseconds), then ``sessions`` paced ones for
    ``load_seconds`` (each one's real-time factor); ``batched``: their policy calls share one
    forward pass per tick, as in the server (``app.inference``)."""
    import torch

    from app.inference import Predictors
    from app.loop import Turns
    from app.sim import checkpoint_contents
    from app.store import RecordingStore

    torch.set_num_threads(1)
    turns = Turns()  # the paced sessions take turns at the interpreter, as the server's do
    predictors = Predictors(checkpoint_contents, turns=turns) if batched else None
    server = throwaway_server()
    store = RecordingStore(Path(tempfile.mkdtemp(prefix="pdp-bench-")))
    out: dict = {"checkpoint": checkpoint, "machine": f"{platform.machine()}, {os.cpu_count()} cores",
                 "load_before": os.getloadavg()[0], "batched": batched}
    try:
        s = session_with_view(server, checkpoint, "bench", store, predictors)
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
            group = [session_with_view(server, checkpoint, f"load{i}", store, predictors, turns)
                     for i in range(sessions)]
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
                           "min_real_time_factor": float(np.min(rtf)), "load_during": os.getloadavg()[0],
                           "batches": predictors.stats() if predictors is not None else None}
        if prompts:
            out["prompts"] = [prompt_response(checkpoint, p) for p in prompts]
    finally:
        server.stop()
        if predictors is not None:
            predictors.close()
    return out


def format_table(r: dict) -> str:
    single = r["single"]
    lines = [f"checkpoint {r['checkpoint'] or '(kinematic viewer)'} · {r['machine']} · load {r['load_before']:.2f} · "
             f"{'batched' if r.get('batched') else 'per-session'} inference",
             "", "| one session, unpaced, 1 core | value |", "|---|---|",
             f"| real-time factor | {single['real_time_factor']:.2f} |",
             f"| ms per control step (all stages) | {single['ms_per_tick']:.2f} |"]
    lines += [f"| {k} (ms) | {v:.2f} |" for k, v in single["stage_ms"].items()]
    if "load" in r:
        load = r["load"]
        lines += ["", f"| {load['sessions']} paced sessions for {load['seconds']:.0f} s | real-time factor |", "|---|---|"]
        lines += [f"| session {i} | {v:.3f} |" for i, v in enumerate(load["real_time_factor"])]
        lines += [f"| load average during | {load['load_during']:.2f} |"]
        for name, b in (load.get("batches") or {}).items():
            lines += [f"| {name}: sessions per forward pass | {b['rows_per_batch']:.2f} |"]
    if "prompts" in r:
        lines += ["", "| prompt change (from the default, 2 s in) | poses part after (s) | embedding (ms) | "
                      "gap after 3 s (m) |", "|---|---|---|---|"]
        lines += [f"| {p['from']!r} -> {p['prompt']!r} | "
                  f"{'never' if p['response_s'] is None else format(p['response_s'], '.2f')} | {p['embed_ms']:.0f} | "
                  f"{p['gap_end_m']:.3f} |" for p in r["prompts"]]
    return "\n".join(lines)
