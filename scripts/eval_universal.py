"""Evaluate a universal tracker the way its sittings are compared, and print one table.

    python scripts/eval_universal.py EXPERT OUTDIR [--seed 8] [--episodes 20] [--only entries exits ...]

Each row is one ``pdp eval-expert`` run (its command is printed, its JSON kept in OUTDIR):

- entries: every clip entered from walk (the reference's pelvis anchored 2 s);
- exits: walk entered from kick and from punch (5 s);
- held-out warps: the nine standing clips at x0.8 and x1.25 (timings never trained on);
- files: the CMU walk and each real BVH file under ``../shared/data/bvh`` (those present).

Rows come from measured runs only; a missing file skips its row. Summary in OUTDIR/summary.json.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

STANDING = ["walk", "run", "jump", "kick", "punch", "spin", "spinkick", "dance_a", "dance_b"]
ENTRY_CLIPS = STANDING + ["crawl", "getup_facedown", "getup_faceup"]
DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "bvh"
PDP = str(Path(sys.executable).with_name("pdp"))


def cases(episodes: int) -> dict[str, list[tuple[str, list[str]]]]:
    """Group -> rows of (label, eval-expert arguments)."""
    out: dict[str, list[tuple[str, list[str]]]] = {
        "entries": [(f"walk -> {c}", ["--clips", c, "--entry-from", "walk", "--entry-anchor", "2.0",
                                      "--episodes", str(episodes)]) for c in ENTRY_CLIPS if c != "walk"],
        "exits": [(f"{c} -> walk", ["--clips", "walk", "--entry-from", c, "--entry-anchor", "2.0",
                                    "--episodes", str(episodes), "--seconds", "5"]) for c in ("kick", "punch")],
        "warps": [(f"{c}:{w}", ["--clips", f"{c}:{w}", "--episodes", str(max(5, episodes // 2))])
                  for w in ("x0.8", "x1.25") for c in STANDING],
        "files": [],
    }
    files = [DATA / "cmu_131_01_walk.bvh"] + sorted((DATA / "real").glob("*.bvh"))
    out["files"] = [(f.stem, ["--clips", str(f), "--episodes", str(max(5, episodes // 2))]) for f in files if f.exists()]
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("expert")
    ap.add_argument("outdir", type=Path)
    ap.add_argument("--seed", type=int, default=8)
    ap.add_argument("--episodes", type=int, default=20, help="per entry/exit row (warps and files: half)")
    ap.add_argument("--only", nargs="+", choices=["entries", "exits", "warps", "files"])
    args = ap.parse_args()
    args.outdir.mkdir(parents=True, exist_ok=True)
    summary: dict[str, dict[str, dict]] = {}
    for group, rows in cases(args.episodes).items():
        if args.only and group not in args.only:
            continue
        for label, extra in rows:
            out = args.outdir / f"{group}-{label.replace(' -> ', '-to-').replace(':', '_')}.json"
            if not out.exists():  # resumable: a finished row is kept
                cmd = [PDP, "eval-expert", args.expert, *extra, "--seed", str(args.seed), "--json", str(out)]
                print("$", " ".join(cmd[1:]), flush=True)
                subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)
            r = json.loads(out.read_text())
            summary.setdefault(group, {})[label] = {"success": r["success_rate"], "episodes": r["episodes"],
                                                    "mpjpe_mm": r["mpjpe_mm"]}
            print(f"{group:8s} {label:24s} {100 * r['success_rate']:5.1f} % of {r['episodes']:3d}  "
                  f"MPJPE {r['mpjpe_mm']:.1f} mm", flush=True)
    (args.outdir / "summary.json").write_text(json.dumps(summary, indent=2))
    print("\n| group | mean success | rows |\n|---|---|---|")
    for group, rows in summary.items():
        mean = sum(v["success"] for v in rows.values()) / len(rows)
        print(f"| {group} | {100 * mean:.1f} % | {len(rows)} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
