"""Copy a trained policy into checkpoints/ without its training state (optimizer, schedule), with
the evaluations it ships with stored in the file and its card written from the file
(`pdp card`): pass the JSON files of `pdp eval --json` runs of it.

    python scripts/ship_policy.py runs/track_walk_nc.pt checkpoints/track_walk.pt runs/eval_nc.json ... [--note TEXT]
"""

from __future__ import annotations

import argparse
import datetime
import json
from pathlib import Path

from pdp.checkpoint import lineage_of, load_checkpoint, save_atomic
from pdp.eval.cards import policy_evaluation, write_card
from pdp.policy.checkpoint import FORMAT

ROOT = Path(__file__).resolve().parents[1]


def _shown(path: Path) -> str:
    """``path`` as the card shows it: relative to the project when inside it."""
    path = path.resolve()
    return str(path.relative_to(ROOT)) if path.is_relative_to(ROOT) else str(path)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("src", type=Path, help="the trained policy (pdp train --out)")
    p.add_argument("dst", type=Path, help="where it ships, e.g. checkpoints/push.pt")
    p.add_argument("evals", nargs="+", type=Path, help="`pdp eval --json` results of it")
    p.add_argument("--note", action="append", default=[], help="a paragraph for the card (repeatable)")
    args = p.parse_args()
    ck = load_checkpoint(args.src, expect=FORMAT)
    train = ck["train"]
    ck["train"] = {"step": train["step"], "config": train["config"]}  # what produced it, not how to resume it
    shown = _shown(args.dst)
    results = [json.loads(path.read_text()) for path in args.evals]
    for r in results:
        r["checkpoint"] = shown  # the same weights, under the name they ship with
    lineage = lineage_of(ck)
    lineage["notes"] = list(args.note)
    lineage["evaluation"] = {"date": datetime.date.today().isoformat(), "protocol": "",
                             "runs": [policy_evaluation(shown, r) for r in results]}
    save_atomic({**ck, "lineage": lineage}, args.dst)
    md, _ = write_card(args.dst, shown=shown)
    print(md.read_text())


if __name__ == "__main__":
    main()
