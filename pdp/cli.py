"""`pdp <command>`: the offline pipeline's command line."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from pdp.motion.clip import ClipError


def _clip_from_name_or_file(ref: str):
    from pdp.motion.io import load_any
    from pdp.motion.library import MotionLibrary

    if Path(ref).suffix and Path(ref).exists():
        return load_any(ref)
    lib = MotionLibrary.default()
    if ref in lib:
        return lib.get(ref)
    if Path(ref).suffix:
        raise ClipError(f"{ref}: no such file")
    return lib.get(ref)  # raises with the list of names


def cmd_clips(args: argparse.Namespace) -> int:
    from pdp.motion.library import MotionLibrary

    lib = MotionLibrary.default()
    rows = []
    for name in lib.names():
        clip = lib.get(name)
        rows.append({"name": name, "duration_s": round(clip.duration, 3), "fps": round(clip.fps, 3),
                     "loop": clip.loop, "captions": lib.captions(name)})
    if args.json:
        print(json.dumps(rows, indent=2))
        return 0
    for r in rows:
        print(f"{r['name']:<16} {r['duration_s']:6.2f} s  {'loop' if r['loop'] else 'once':<4}  {r['captions'][0]}")
        for c in r["captions"][1:]:
            print(f"{'':<16} {'':8}  {'':<4}  {c}")
    return 0


def cmd_import(args: argparse.Namespace) -> int:
    from pdp.motion.io import load_any, save_npz

    clip = load_any(args.file)
    if args.name:
        clip.name = args.name
    if args.fps:
        clip = clip.resample(args.fps)
    save_npz(clip, args.out)
    print(f"{args.out}: {clip.name}, {clip.num_frames} frames at {clip.fps:.2f} fps ({clip.duration:.2f} s)")
    return 0


def cmd_export(args: argparse.Namespace) -> int:
    from pdp.motion.bvh import write_bvh
    from pdp.motion.io import save_npz

    clip = _clip_from_name_or_file(args.clip)
    fmt = args.format or Path(args.out).suffix.lstrip(".").lower()
    if fmt not in ("bvh", "npz"):
        raise ClipError(f"{args.out}: unknown export format {fmt!r}; use --format bvh or npz")
    (write_bvh if fmt == "bvh" else save_npz)(clip, args.out)
    print(f"{args.out}: {clip.name} as {fmt}, {clip.num_frames} frames")
    return 0


def cmd_bench_env(args: argparse.Namespace) -> int:
    from pdp.sim.bench import bench_env, format_table

    result = bench_env(seconds=args.seconds)
    print(format_table(result))
    if args.json:
        Path(args.json).write_text(json.dumps(result, indent=2))
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="pdp", description="PDP Sandbox offline pipeline.")
    sub = p.add_subparsers(dest="command", required=True)

    s = sub.add_parser("clips", help="list the motion library (name, duration, loop, captions)")
    s.add_argument("--json", action="store_true", help="print JSON instead of a table")
    s.set_defaults(func=cmd_clips)

    s = sub.add_parser("import", help="convert a BVH, AMASS npz or DeepMimic file into our clip npz")
    s.add_argument("file", help="motion file: .bvh, .npz (AMASS) or .txt (DeepMimic)")
    s.add_argument("--out", required=True, help="output clip (.npz)")
    s.add_argument("--name", help="clip name (default: the file name)")
    s.add_argument("--fps", type=float, help="resample to this frame rate")
    s.set_defaults(func=cmd_import)

    s = sub.add_parser("export", help="write a library clip or clip file as BVH or npz")
    s.add_argument("clip", help="library clip name (see `pdp clips`) or a clip file")
    s.add_argument("--format", choices=("bvh", "npz"), help="default: from the --out suffix")
    s.add_argument("--out", required=True, help="output file")
    s.set_defaults(func=cmd_export)

    s = sub.add_parser("bench", help="benchmarks")
    bench = s.add_subparsers(dest="what", required=True)
    b = bench.add_parser("env", help="control steps/s of one env and raw mj_step/s, one core")
    b.add_argument("--seconds", type=float, default=3.0, help="time per measurement")
    b.add_argument("--json", metavar="OUT", help="also write the figures as JSON")
    b.set_defaults(func=cmd_bench_env)
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except (ClipError, OSError) as e:
        print(f"pdp {args.command}: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
