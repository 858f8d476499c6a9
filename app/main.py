"""`pdp-sandbox`: the browser sandbox. Without a checkpoint it is the kinematic viewer."""

from __future__ import annotations

import argparse
import signal
import sys
import threading

from pdp.motion.clip import ClipError


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="pdp-sandbox", description="PDP Sandbox in the browser.")
    p.add_argument("--host", default="127.0.0.1", help="address to bind (default 127.0.0.1, this machine only)")
    p.add_argument("--port", type=int, default=8080, help="port of the 3D view (viser)")
    p.add_argument("--api-port", type=int, default=None, help="port of the HTTP API (default: --port + 1)")
    p.add_argument("--clip", default=None, help="clip shown first (see `pdp clips`; default walk, or the checkpoint's first)")
    p.add_argument("--checkpoint", help="an expert (checkpoints/experts/walk.pt) or a track/push policy: physics "
                                        "in real time instead of the kinematic viewer")
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    import viser

    from app.api import ApiServer, create_api
    from app.kinematic import KinematicPlayer
    from pdp.motion.library import MotionLibrary

    from pdp.expert.checkpoint import CheckpointError

    try:
        library = MotionLibrary.default()
        if args.clip is not None:
            library.get(args.clip)
        if args.checkpoint:
            from app.physics import load_controller

            load_controller(args.checkpoint)  # fail here, before any server starts
    except (ClipError, CheckpointError, ValueError) as e:
        print(f"pdp-sandbox: error: {e}", file=sys.stderr)
        return 2
    api_port = args.api_port or args.port + 1
    try:
        server = viser.ViserServer(host=args.host, port=args.port, label="PDP Sandbox", verbose=False)
    except OSError as e:
        print(f"pdp-sandbox: error: cannot serve on {args.host}:{args.port} ({e}); pick another --port", file=sys.stderr)
        return 2
    if args.checkpoint:
        from app.physics import PhysicsPlayer

        player = PhysicsPlayer(server, library, args.checkpoint, clip=args.clip)
    else:
        player = KinematicPlayer(server, library, clip=args.clip or "walk")
    viewer_url = f"http://{args.host}:{server.get_port()}"
    api = ApiServer(create_api(player, viewer_url=viewer_url), args.host, api_port)
    player.start()
    api.start()
    print(f"PDP Sandbox: 3D view {viewer_url}  API http://{args.host}:{api_port}/api/state  (Ctrl-C to stop)",
          flush=True)
    done = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: done.set())
    done.wait()
    player.stop()
    api.stop()
    server.stop()
    return 0


if __name__ == "__main__":
    sys.exit(main())
