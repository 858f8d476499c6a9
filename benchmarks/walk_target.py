"""Wall time to the walk target: a walk expert trained from scratch, evaluated as it trains.

The walk target (issue 3's bar): success >= 95 % clean over 100 random-start episodes with a
mean root-relative MPJPE <= 60 mm, and >= 90 % under the collection's action noise (0.1).
Every ``--every`` minutes of training the run saves its expert and `pdp eval-expert`'s
evaluation scores it (clean with seed 0, noise 0.1 with seed 1; the evaluation's time is
not counted as training time). Prints a table of training minutes, samples, samples/s and
the scores, and stops at the target or at ``--minutes``.

    python benchmarks/walk_target.py --minutes 30 --every 5 [--gamma 0.99] [--threads 2]
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

TARGET = {"clean": 0.95, "noise": 0.90, "mpjpe_mm": 60.0}


def meets_target(clean: dict, noise: dict) -> bool:
    return (clean["success_rate"] >= TARGET["clean"] and clean["mpjpe_mm"] <= TARGET["mpjpe_mm"]
            and noise["success_rate"] >= TARGET["noise"])


def main() -> None:
    from pdp.eval.experts import evaluate_expert
    from pdp.expert.ppo import PPOConfig
    from pdp.expert.config import ExpertConfig
    from pdp.expert.train import Trainer

    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--minutes", type=float, default=30.0, help="training minutes at most")
    p.add_argument("--every", type=float, default=5.0, help="training minutes between evaluations")
    p.add_argument("--gamma", type=float, default=PPOConfig().gamma)
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--out", default="runs/bench_walk_target")
    a = p.parse_args()
    cfg = ExpertConfig(clips=("walk",), threads=a.threads, ppo=PPOConfig(gamma=a.gamma), checkpoint_every_s=1e9)
    trainer = Trainer(cfg, a.out)
    rows = []
    print(f"walk from scratch, gamma {a.gamma}, {a.threads} thread(s), {cfg.num_envs} envs")
    print("| training min | samples | samples/s | clean success | MPJPE mm | noise 0.1 success | target |")
    print("|---|---|---|---|---|---|---|")
    try:
        while trainer.wall < a.minutes * 60:
            goal = min(a.minutes * 60, trainer.wall + a.every * 60)
            while trainer.wall < goal:
                trainer.iterate()
            trainer.save()
            expert = Path(a.out) / "expert.pt"
            clean = evaluate_expert(expert, episodes=100, seed=0)
            noise = evaluate_expert(expert, episodes=100, action_noise=0.1, seed=1)
            met = meets_target(clean, noise)
            rows.append((trainer.wall / 60, trainer.samples, clean, noise, met))
            print(f"| {trainer.wall / 60:.1f} | {trainer.samples:,} | {trainer.samples / trainer.wall:,.0f} | "
                  f"{100 * clean['success_rate']:.0f} % | {clean['mpjpe_mm']:.1f} | "
                  f"{100 * noise['success_rate']:.0f} % | {'met' if met else '-'} |", flush=True)
            if met:
                break
    finally:
        trainer.venv.close()
    reached = next((r for r in rows if r[4]), None)
    when = (f"reached after {reached[0]:.1f} training minutes ({reached[1]:,} samples)" if reached
            else f"not reached in {a.minutes:.0f} training minutes")
    print(f"walk target {when}; {time.strftime('%Y-%m-%d %H:%M')}")


if __name__ == "__main__":
    main()
