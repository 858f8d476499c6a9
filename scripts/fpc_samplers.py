"""Foot placement correctness (FPC) and coverage of push policies under several samplers, on one seed.

    python scripts/fpc_samplers.py --expert checkpoints/experts/push.pt --seed 12 \
        --policy checkpoints/push.pt --samplers ddim:3 ddim:10 ddpm:50 \
        --baselines runs/report-push/policies/cvae-*.pt runs/report-push/policies/mlp-*.pt \
        --json runs/fpc_seed12.json

The ground truth is what `pdp report` uses: the push expert's first left-foot landings after
each in-distribution push under the collection's action noise, from seed + 1000. Every policy
then takes the same 96 in-distribution pushes from ``--seed``. Choose a sampler here on a seed
the report does not use, then confirm it with the report on its own seed.
"""
from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

from pdp.eval.runner import evaluate, ground_truth_touchdowns


def _sampler(spec: str) -> tuple[str, int]:
    name, _, steps = spec.partition(":")
    if name not in ("ddim", "ddpm") or not steps.isdigit() or int(steps) < 1:
        raise argparse.ArgumentTypeError(f"{spec!r}: write a sampler as ddim:STEPS or ddpm:STEPS (e.g. ddim:10)")
    return name, int(steps)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--expert", required=True, help="the push expert whose landings are the ground truth")
    ap.add_argument("--policy", required=True, help="the diffusion push policy")
    ap.add_argument("--samplers", nargs="+", type=_sampler, default=[("ddim", 3)])
    ap.add_argument("--baselines", nargs="*", default=[], help="other push policies (MLP, C-VAE), sampled as they are")
    ap.add_argument("--seed", type=int, default=12)
    ap.add_argument("--episodes", type=int, default=96)
    ap.add_argument("--truth-episodes", type=int, default=64)
    ap.add_argument("--noise", type=float, default=0.1)
    ap.add_argument("--seconds", type=float, default=8.0)
    ap.add_argument("--json", type=Path)
    a = ap.parse_args()
    for p in [a.expert, a.policy, *a.baselines]:
        if not Path(p).is_file():
            ap.error(f"{p}: no such file")

    truth = ground_truth_touchdowns(a.expert, episodes=a.truth_episodes, noise=a.noise, seconds=a.seconds,
                                    seed=a.seed + 1000)
    runs = [(f"{Path(a.policy).name} {s}:{n}", a.policy, {"sampler": s, "steps": n}) for s, n in a.samplers]
    runs += [(Path(b).name, b, {}) for b in a.baselines]
    rows = []
    print(f"truth: {sum(len(v) for v in truth.values())} landings over {len(truth)} push conditions "
          f"(seed {a.seed + 1000}); pushes from seed {a.seed}, {a.episodes} episodes")
    print("| policy | FPC (mm) | coverage (mm) | survival | episodes |\n|---|---|---|---|---|")
    for label, path, kw in runs:
        r = evaluate(path, episodes=a.episodes, seconds=a.seconds, seed=a.seed, pushes="id", fpc_truth=truth,
                     execute=1, **kw)
        row = {"policy": label, "path": str(path), **kw,
               **{k: r[k] for k in ("fpc_mm", "coverage_mm", "survival_rate", "episodes", "left_touchdowns")}}
        rows.append(row)
        fpc, cov = ("nan" if math.isnan(row[k]) else f"{row[k]:.1f}" for k in ("fpc_mm", "coverage_mm"))
        print(f"| {label} | {fpc} | {cov} | {100 * row['survival_rate']:.1f} % | {row['episodes']} |", flush=True)
    if a.json:
        tmp = a.json.with_suffix(".tmp")
        tmp.write_text(json.dumps({"seed": a.seed, "truth_seed": a.seed + 1000, "rows": rows,
                                   "truth": {f"{d:g}/{f:g}": v.tolist() for (d, f), v in truth.items()}}, indent=1))
        tmp.replace(a.json)


if __name__ == "__main__":
    main()
