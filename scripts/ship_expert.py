"""Copy a trained expert into checkpoints/experts/ with a card of its measured numbers.

    python scripts/ship_expert.py runs/walk walk [--episodes 100] [--noise 0.1] [--push 0.15] [--entry-from walk]
                                                 [--every-start] [--per-clip] [--stitched 100]

Runs `pdp eval-expert` clean and with the collection's action noise (and a push test for a
push expert, an entry test for an expert a text policy switches into, and with --every-start
one clean episode from each start frame: the same starts for every expert, so two cards'
rows differ by the experts alone, not by which random starts they drew), then writes
checkpoints/experts/NAME.pt and NAME.md; an expert below --min-success (clean, default 50 %),
or whose clean plus noisy success (the two bars an expert has to meet) is not above that of
the expert of that name already shipped, is not shipped and its card stays in the run folder.
Shipping NAME removes checkpoints/wip/NAME.*, the expert in training an earlier session left
for the next to go on from (`--dest checkpoints/wip --min-success 0 --replace` writes one).
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import shutil
from pathlib import Path

from pdp.checkpoint import lineage_of, load_checkpoint, save_atomic
from pdp.eval.cards import EVERY_START, EXPERT_PROTOCOL, evaluation, write_card
from pdp.eval.contacts import attach_contacts
from pdp.eval.experts import evaluate_expert
from pdp.eval.stitched import evaluate_stitched
from pdp.expert.checkpoint import EXPERT_FORMAT
from pdp.expert.config import ExpertConfig

ROOT = Path(__file__).resolve().parents[1]


def noise_key(noise: float) -> str:
    """The card's name for the evaluation under action noise ``noise``."""
    return f"noise {noise}"


def score(runs: dict, noise: float) -> float:
    """What a new expert must beat: its clean plus noisy success rate (a card without this
    noise level counts its clean success only)."""
    return runs["clean"]["success_rate"] + runs.get(noise_key(noise), {}).get("success_rate", 0.0)




def _shown(path: Path) -> str:
    """``path`` as the card shows it: relative to the project when inside it."""
    path = path.resolve()
    return str(path.relative_to(ROOT)) if path.is_relative_to(ROOT) else str(path)


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("run", type=Path)
    p.add_argument("name")
    p.add_argument("--episodes", type=int, default=100)
    p.add_argument("--noise", type=float, default=0.1, help="collection action noise (action units)")
    p.add_argument("--push", type=float, default=0.0, help="also test one push of this body-weight fraction")
    p.add_argument("--entry-from", nargs="+", default=[], metavar="CLIP",
                   help="also test entering the motion from poses of these clips, under the noise")
    p.add_argument("--every-start", action="store_true",
                   help="also run one clean episode from every start frame (`pdp eval-expert --every-start`)")
    p.add_argument("--per-clip", action="store_true",
                   help="also evaluate every clip on its own, clean and under the noise (--episodes each)")
    p.add_argument("--stitched", type=int, default=0, metavar="N",
                   help="also track N random stitched sequences of the clips under the noise "
                        "(`pdp eval-expert --stitched`)")
    p.add_argument("--stitched-seconds", type=float, default=20.0)
    p.add_argument("--stitched-seed", type=int, default=7, help="the sequence set (not the one a run trained on)")
    p.add_argument("--clips", nargs="+", metavar="CLIP",
                   help="evaluate on these clips instead of the run's (a run that trained on some of a "
                        "universal expert's clips, its distillation term keeping the others)")
    p.add_argument("--note", default="", help="a line for the card (e.g. what the run was warm-started from)")
    p.add_argument("--min-success", type=float, default=0.5,
                   help="ship only when the clean success rate reaches this; else the card stays in the run folder")
    p.add_argument("--dest", type=Path, default=ROOT / "checkpoints" / "experts", help="where shipped experts live")
    p.add_argument("--replace", action="store_true",
                   help="ship even when an expert of this name already ships with a higher clean success rate")
    args = p.parse_args()
    expert = args.run / "expert.pt"
    ck = load_checkpoint(expert, expect=EXPERT_FORMAT)
    shown = _shown(args.dest / f"{args.name}.pt")
    clips = args.clips  # None: the run's own
    plan = [("clean", dict(episodes=args.episodes, seed=0, clips=clips)),
            (noise_key(args.noise), dict(episodes=args.episodes, action_noise=args.noise, seed=1, clips=clips))]
    if args.push:
        plan.append((f"push {args.push:.0%}", dict(episodes=args.episodes, push_fraction=args.push, seed=2, clips=clips)))
    if args.entry_from:
        plan.append((f"{noise_key(args.noise)}, entering from {', '.join(args.entry_from)}",
                     dict(episodes=args.episodes, action_noise=args.noise, entry_from=args.entry_from, seed=3,
                          clips=clips)))
    if args.every_start:
        plan.append((EVERY_START, dict(every_start=True, clips=clips)))
    asked = {"clips_asked": clips} if args.clips else {}  # the card's commands then name them
    runs = {name: evaluate_expert(expert, **kw) | asked for name, kw in plan}
    if args.per_clip:
        for clip in clips or ck["clips"]:
            for key, kw in ((f"{clip}: clean", dict(seed=0)), (f"{clip}: {noise_key(args.noise)}",
                                                               dict(action_noise=args.noise, seed=1))):
                runs[key] = evaluate_expert(expert, episodes=args.episodes, clips=[clip], **kw) | {"clips_asked": [clip]}
    if args.stitched:
        runs[f"stitched {args.stitched} x {args.stitched_seconds:g} s, {noise_key(args.noise)}"] = evaluate_stitched(
            expert, sequences=args.stitched, seconds=args.stitched_seconds, seed=args.stitched_seed,
            action_noise=args.noise, clips=clips) | asked
    shipped = args.dest / f"{args.name}.json"
    before = score(json.loads(shipped.read_text()), args.noise) if shipped.exists() else None
    better = before is None or args.replace or score(runs, args.noise) > before
    ship = runs["clean"]["success_rate"] >= args.min_success and better
    out = args.dest if ship else args.run
    out.mkdir(parents=True, exist_ok=True)
    shown = shown if ship else _shown(expert)  # the file the card's commands name: the same weights
    for r in runs.values():
        r["checkpoint"] = shown
    evaluations = [evaluation(name, shown, r) for name, r in runs.items()]
    lineage = lineage_of(ck)
    lineage["machine"] = f", envs stepped in {ck['config'].get('threads', 2)} thread(s) on a {os.cpu_count()}-core {platform.machine()}"
    lineage["notes"] = [args.note] if args.note else []
    lineage["evaluation"] = {"date": datetime.date.today().isoformat(), "protocol": EXPERT_PROTOCOL, "runs": evaluations}
    target = out / f"{args.name}.pt"
    save_atomic({**ck, "lineage": lineage}, target)
    if ExpertConfig.from_dict(ck["config"]).tracking.push.enabled:
        attach_contacts(target)  # a push expert carries its landings (the sandbox's contact plot, FPC's truth)
    if ship:
        wip = args.dest.parent / "wip"
        if wip.resolve() != args.dest.resolve() and (wip / f"{args.name}.pt").exists():
            for suffix in (".pt", ".md", ".json"):  # the expert in training that this one supersedes
                (wip / f"{args.name}{suffix}").unlink(missing_ok=True)
            print(f"removed {wip / args.name}.* (an expert in training): {target} supersedes it")
    md_path, _ = write_card(target, shown=shown)
    print(md_path.read_text())
    print(f"machine load during evaluation: {os.getloadavg()[0]:.2f}")
    if not ship:
        why = (f"is below --min-success {100 * args.min_success:.0f} %" if runs["clean"]["success_rate"] < args.min_success
               else f"and noisy success sum to {100 * score(runs, args.noise):.0f} %, which does not beat the shipped "
                    f"expert's {100 * before:.0f} % (--replace ships it anyway)")
        print(f"not shipped: clean success {100 * runs['clean']['success_rate']:.0f} % {why}; the card is in {out} "
              f"(train it on with --resume --out {out})")


if __name__ == "__main__":
    main()
