"""Copy a trained expert into checkpoints/experts/ with a card of its measured numbers.

    python scripts/ship_expert.py runs/walk walk [--episodes 100] [--noise 0.1] [--push 0.15] [--entry-from walk]
                                                 [--every-start]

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
import dataclasses
import datetime
import json
import os
import platform
import shutil
from pathlib import Path

from pdp.checkpoint import load_checkpoint
from pdp.expert.checkpoint import EXPERT_FORMAT
from pdp.expert.config import migrate
from pdp.sim.terms import RewardWeights
from pdp.eval.experts import evaluate_expert, failure_summary

ROOT = Path(__file__).resolve().parents[1]


def noise_key(noise: float) -> str:
    """The card's name for the evaluation under action noise ``noise``."""
    return f"noise {noise}"


def score(runs: dict, noise: float) -> float:
    """What a new expert must beat: its clean plus noisy success rate (a card without this
    noise level counts its clean success only)."""
    return runs["clean"]["success_rate"] + runs.get(noise_key(noise), {}).get("success_rate", 0.0)


EVERY_START = "clean, every start frame"


def reward_text(cfg: dict) -> str:
    """The reward settings that differ from the defaults ('' for none)."""
    default = dataclasses.asdict(RewardWeights())
    changed = [f"{k} {v:g}" for k, v in cfg.get("rewards", {}).items() if default.get(k) != v]
    return f"; rewards changed from the defaults: {', '.join(changed)}" if changed else ""


def focus_text(task: dict) -> str:
    """The curriculum's failure focus and blended starts ('' for none)."""
    f = task.get("focus_fraction", 0.0)
    if not f:
        return ""
    where = "the starts of recent failed episodes" if task.get("focus_on") == "start" else "recent failures"
    blend = task.get("blend_starts", 0.0)
    blend = (f", {100 * blend:.0f} % of those between the reference's state and one the expert reached there"
             if blend else "")
    when = f"up to {task['focus_lead_s']} s before" if task.get("focus_lead_s") else "at"
    return f"; {100 * f:.0f} % of the training episodes started {when} {where}{blend}"


def demo_text(cfg: dict) -> str:
    demos = cfg.get("demos", ())
    return (f"; behaviour cloning (weight {cfg['ppo']['demo_coef']:g}) of {len(demos)} corrected episodes "
            f"from starts it failed ({', '.join(Path(d).stem for d in demos)}; scripts/start_feasibility.py --demos)"
            if demos else "")


def every_start_text(runs: dict) -> str:
    r = runs.get(EVERY_START)
    return (f"; the every-start row: `--every-start`, one episode from each of the {r['episodes']} start frames"
            if r else "")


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
    p.add_argument("--note", default="", help="a line for the card (e.g. what the run was warm-started from)")
    p.add_argument("--min-success", type=float, default=0.5,
                   help="ship only when the clean success rate reaches this; else the card stays in the run folder")
    p.add_argument("--dest", type=Path, default=ROOT / "checkpoints" / "experts", help="where shipped experts live")
    p.add_argument("--replace", action="store_true",
                   help="ship even when an expert of this name already ships with a higher clean success rate")
    args = p.parse_args()
    expert = args.run / "expert.pt"
    ck = load_checkpoint(expert, expect=EXPERT_FORMAT)
    runs = {"clean": evaluate_expert(expert, episodes=args.episodes, seed=0),
            noise_key(args.noise): evaluate_expert(expert, episodes=args.episodes, action_noise=args.noise, seed=1)}
    if args.push:
        runs[f"push {args.push:.0%}"] = evaluate_expert(expert, episodes=args.episodes, push_fraction=args.push, seed=2)
    if args.entry_from:
        runs[f"{noise_key(args.noise)}, entering from {', '.join(args.entry_from)}"] = evaluate_expert(
            expert, episodes=args.episodes, action_noise=args.noise, entry_from=args.entry_from, seed=3)
    if args.every_start:
        runs[EVERY_START] = evaluate_expert(expert, every_start=True)
    shipped = args.dest / f"{args.name}.json"
    before = score(json.loads(shipped.read_text()), args.noise) if shipped.exists() else None
    better = before is None or args.replace or score(runs, args.noise) > before
    ship = runs["clean"]["success_rate"] >= args.min_success and better
    out = args.dest if ship else args.run
    out.mkdir(parents=True, exist_ok=True)
    if ship:
        shutil.copyfile(expert, out / f"{args.name}.pt")
        wip = args.dest.parent / "wip"
        if wip.resolve() != args.dest.resolve() and (wip / f"{args.name}.pt").exists():
            for suffix in (".pt", ".md", ".json"):  # the expert in training that this one supersedes
                (wip / f"{args.name}{suffix}").unlink(missing_ok=True)
            print(f"removed {wip / args.name}.* (an expert in training): {out / args.name}.pt supersedes it")
    stats, cfg = ck["stats"], migrate(ck["config"])
    tr, cur = cfg["tracking"], cfg["curriculum"]
    rows = "\n".join(
        f"| {k} | {100 * r['success_rate']:.0f} % | {100 * r['survival_rate']:.0f} % | {r['mpjpe_mm']:.1f} | "
        f"{r['g_mpjpe_mm']:.1f} | {r['episode_length_s']:.2f} |"
        for k, r in runs.items())
    failures = "; ".join(f"{k}: {where}" for k, r in runs.items() if (where := failure_summary(r)))
    failures = f"\nWhere the failed episodes lost the reference (clip time): {failures}\n" if failures else ""
    card = f"""# Expert: {args.name}

- Clips: {', '.join(ck['clips'])}; pushes in training: {tr['push'].get('enabled', False)}; episodes entering from other clips' poses: {', '.join(cur.get('entry_clips', [])) or 'none'} ({100 * cur.get('entry_fraction', 0):.0f} %)
- Training: {stats['samples']:,} samples, {stats['wall_s'] / 60:.1f} min of wall time, envs stepped in {cfg.get('threads', 2)} thread(s) on a {os.cpu_count()}-core {platform.machine()}
{('- ' + args.note) if args.note else ''}
- Network: actor and critic MLPs {cfg['hidden']}, observation {ck['obs_size']} values, action = reference + {cfg['action_scale']} x output (rad); exploration noise floor {cfg['min_std']}; PPO discount {cfg['ppo']['gamma']}, training episodes ended on the bodies' {tr.get('terminate_on', 'max')} distance to the reference over {tr.get('terminate_distance', 0.5)} m; {tr.get('heading', 'forward')} heading frame{focus_text(cur)}{reward_text(cfg)}{demo_text(cfg)}
- Evaluated {datetime.date.today()} with `pdp eval-expert {_shown(out / f'{args.name}.pt' if ship else expert)} --episodes {args.episodes}` (random start times; success = mean body distance to the reference stays under 0.5 m for the whole clip, 10 s for cyclic clips; survival = no fall (pelvis below 0.5 m for 0.5 s, the reference's above) in the episode, or within 6 s after the push; errors over the successful episodes, as PHC; noise in action units, x 0.5 = rad on the PD targets; a push lasts 0.3 s at a random time and direction, leaving >= 6 s to recover){every_start_text(runs)}

| condition | success | survival (no fall) | MPJPE (mm) | global MPJPE (mm) | mean tracked (s) |
|---|---|---|---|---|---|
{rows}
{failures}"""
    (out / f"{args.name}.md").write_text(card)
    shown = _shown(out / f"{args.name}.pt" if ship else expert)
    for r in runs.values():  # the file as it ships (the same bytes), not the run folder's path on this machine
        r["checkpoint"] = shown
    (out / f"{args.name}.json").write_text(json.dumps(runs, indent=2))
    card = card.replace("\n\n- Network", "\n- Network")
    print(card)
    print(f"machine load during evaluation: {os.getloadavg()[0]:.2f}")
    if not ship:
        why = (f"is below --min-success {100 * args.min_success:.0f} %" if runs["clean"]["success_rate"] < args.min_success
               else f"and noisy success sum to {100 * score(runs, args.noise):.0f} %, which does not beat the shipped "
                    f"expert's {100 * before:.0f} % (--replace ships it anyway)")
        print(f"not shipped: clean success {100 * runs['clean']['success_rate']:.0f} % {why}; the card is in {out} "
              f"(train it on with --resume --out {out})")


if __name__ == "__main__":
    main()
