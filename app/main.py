"""`pdp-sandbox`: the browser sandbox. Without a checkpoint it is the kinematic viewer."""

from __future__ import annotations

import argparse
import dataclasses
import math
import signal
import sys
import threading
from pathlib import Path

from pdp.motion.clip import ClipError


ROOT = Path(__file__).resolve().parents[1]
# Shipped with the repository, in the order the GUI offers them: the diffusion policy first.
# The PDP policies first (text, tracking, push recovery), then the walk expert.
DEFAULT_CHECKPOINTS = [ROOT / "checkpoints" / n for n in ("text.pt", "track.pt", "push.pt", "experts/walk.pt")]


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="pdp-sandbox", description="PDP Sandbox in the browser.")
    p.add_argument("--host", default="127.0.0.1", help="address to bind (default 127.0.0.1, this machine only)")
    p.add_argument("--port", type=int, default=8080, help="port of the 3D view (viser)")
    p.add_argument("--api-port", type=int, default=None, help="port of the HTTP API (default: --port + 1)")
    p.add_argument("--clip", default=None, help="clip shown first (see `pdp clips`; default walk, or the checkpoint's first)")
    p.add_argument("--checkpoint", action="append", default=[],
                   help="an expert (checkpoints/experts/walk.pt) or a track/push policy, simulated in real time; "
                        "repeat to switch between several in the GUI (default: the shipped checkpoints)")
    p.add_argument("--clip-file", action="append", default=[], metavar="FILE",
                   help="add a clip file to the clip picker (repeatable): a stitched sequence from `pdp stitch`, "
                        "an imported .npz, a .bvh; a checkpoint that tracks any reference (the universal tracker, "
                        "a tracking policy) follows it, and the kinematic viewer plays it")
    p.add_argument("--unbatched", action="store_true",
                   help="each session runs its policy's forward passes itself, instead of one batch per control "
                        "tick for every session of a checkpoint (to compare)")
    p.add_argument("--kinematic", action="store_true", help="the kinematic viewer: library clips, no physics")
    p.add_argument("--max-sessions", type=int, default=None,
                   help="characters simulated at once, one per browser tab (default: as many as this machine keeps "
                        "at real time, measured at start-up on the first checkpoint)")
    p.add_argument("--session-idle", type=float, default=120.0,
                   help="seconds an API session (POST /api/sessions) lives without a request before it ends and "
                        "frees its slot, saving a recording in progress (default 120; browser tabs end when closed)")
    p.add_argument("--recordings", default="recordings", help="folder of the saved recordings (default ./recordings)")
    p.add_argument("--fall-reset", type=float, default=1.5, help="seconds a fallen character lies before it starts "
                                                                  "again (0: never)")
    return p


def add_clip_files(library, paths: list[str]) -> tuple[str, ...]:
    """Add each clip file to ``library`` under its file's stem; their names. A name the library
    holds already, or a file that does not read, is a ``ClipError`` naming it."""
    from pdp.sim.reference import library_clip

    names = []
    for path in paths:
        clip = library_clip(path)  # .npz (pdp stitch, pdp import), .bvh, .txt, .json; or a clear ClipError
        name = Path(path).stem
        if name in library:
            raise ClipError(f"{path}: the library has a clip named {name!r} already; rename the file")
        library.add(dataclasses.replace(clip, name=name))
        names.append(name)
    return tuple(names)


KINEMATIC_SESSIONS = 16
"""The kinematic viewer's default --max-sessions: it plays clips, no physics or policy."""


def measured_capacity(manager, library) -> int:
    """How many sessions this machine keeps at real time on the first checkpoint (``app.capacity``):
    a probe session with its own view, on a throwaway viser server, ticked unpaced."""
    from app.bench import session_with_view, throwaway_server
    from app.capacity import describe, measure, sessions_for

    if not manager.checkpoints:
        return KINEMATIC_SESSIONS
    server = throwaway_server()
    probe = session_with_view(server, next(iter(manager.checkpoints.values())), "capacity", manager.store,
                              manager.predictors)
    try:
        costs = measure(probe)
    finally:
        probe.stop()
        server.stop()
    n = sessions_for(costs)
    print(f"pdp-sandbox: {describe(costs, n)}", flush=True)
    return n


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    import viser

    from app.api import ApiServer, create_api
    from app.session import SessionConfig, checkpoint_names
    from app.sessions import SessionManager
    from app.store import RecordingStore
    from pdp.checkpoint import CheckpointError
    from pdp.motion.library import MotionLibrary

    import torch

    torch.set_num_threads(1)  # sessions run in threads of their own: one core each, no oversubscription
    if args.max_sessions is not None and args.max_sessions < 1:
        print(f"pdp-sandbox: error: --max-sessions must be >= 1, got {args.max_sessions}", file=sys.stderr)
        return 2
    if not (args.session_idle > 0 and math.isfinite(args.session_idle)):
        print(f"pdp-sandbox: error: --session-idle must be a positive number of seconds, got {args.session_idle}",
              file=sys.stderr)
        return 2
    try:
        library = MotionLibrary.default()
        extra = add_clip_files(library, args.clip_file)
        if args.clip is not None:
            library.get(args.clip)
        paths = [] if args.kinematic else args.checkpoint or [str(p) for p in DEFAULT_CHECKPOINTS if p.exists()]
        checkpoints = checkpoint_names(paths)
        from app.sim import load_controller

        for path in checkpoints.values():
            load_controller(path)  # fail here, before any server starts
        store = RecordingStore(Path(args.recordings))
    except (ClipError, CheckpointError, ValueError, OSError) as e:
        print(f"pdp-sandbox: error: {e}", file=sys.stderr)
        return 2
    api_port = args.api_port or args.port + 1
    try:
        server = viser.ViserServer(host=args.host, port=args.port, verbose=False)
    except OSError as e:
        print(f"pdp-sandbox: error: cannot serve on {args.host}:{args.port} ({e}); pick another --port", file=sys.stderr)
        return 2
    viewer_url = f"http://{args.host}:{server.get_port()}"
    api_url = f"http://{args.host}:{api_port}"
    manager = SessionManager(library, checkpoints, store, max_sessions=args.max_sessions or 1, clip=args.clip,
                             config=SessionConfig(fall_reset_s=args.fall_reset, extra_clips=extra), api_url=api_url,
                             session_idle=args.session_idle, batched=not args.unbatched)
    if args.max_sessions is None:
        manager.max_sessions = measured_capacity(manager, library)
    manager.attach(server)
    api = ApiServer(create_api(manager, viewer_url=viewer_url), args.host, api_port)
    api.start()
    print(f"PDP Sandbox: 3D view {viewer_url}  API {api_url}/docs  ({manager.mode}; Ctrl-C to stop)", flush=True)
    done = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: done.set())
    done.wait()
    manager.close_all()  # saves recordings in progress
    api.stop()
    server.stop()
    return 0


if __name__ == "__main__":
    sys.exit(main())
