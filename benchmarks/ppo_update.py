"""One PPO iteration's update of the universal tracker's network (actor and critic 512-512-256
over 277 observations, 28 actions; 64 envs x 64 steps = 4,096 samples, minibatches of 1,024,
the DAgger term's 512 demonstrations a minibatch), and its actor acting for 64 envs, with
torch's ``nn.ELU`` against ``pdp.expert.ppo.ELU`` (the same function through ``exp``) and at
several PPO epoch counts.

    python benchmarks/ppo_update.py --epochs 5 2 --repeats 3

It prints one table: the median seconds of an update and milliseconds of an act over the
repeats, per activation and epoch count, on one thread (as a sitting runs).
"""

from __future__ import annotations

import argparse
import statistics
import time

import torch
from torch import nn

from pdp.expert import ppo


def network(native: bool) -> ppo.ActorCritic:
    torch.manual_seed(0)
    model = ppo.ActorCritic(277, 28, hidden=(512, 512, 256))
    if native:
        for net in (model.actor, model.critic):
            for i, layer in enumerate(net):
                if isinstance(layer, ppo.ELU):
                    net[i] = nn.ELU()
    return model


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--epochs", type=int, nargs="+", default=[5, 2])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--threads", type=int, default=1)
    a = ap.parse_args()
    torch.set_num_threads(a.threads)
    n = 4096
    g = torch.Generator().manual_seed(0)
    batch = {"obs": torch.randn(n, 277), "actions": torch.randn(n, 28), "logp": torch.randn(n) - 30.0,
             "adv": torch.randn(n), "returns": torch.randn(n)}
    demos = {"obs": torch.randn(60000, 277), "actions": torch.randn(60000, 28)}
    times: dict[tuple[str, int], list[float]] = {}
    acts: dict[str, list[float]] = {}
    for _ in range(a.repeats):  # interleaved, so a change of load falls on every row alike
        for native in (True, False):
            name = "nn.ELU" if native else "ppo.ELU"
            for epochs in a.epochs:
                model = network(native)
                opt = torch.optim.Adam(model.parameters(), lr=1e-5)
                start = time.perf_counter()
                ppo.update(model, opt, batch, ppo.PPOConfig(epochs=epochs, demo_coef=0.5), g, demos)
                times.setdefault((name, epochs), []).append(time.perf_counter() - start)
            with torch.no_grad():
                start = time.perf_counter()
                for _ in range(64):
                    model.act(batch["obs"][:64])
                acts.setdefault(name, []).append((time.perf_counter() - start) / 64 * 1e3)
    print("| activation | PPO epochs | update (s) | act, 64 envs (ms) |\n|---|---|---|---|")
    for (name, epochs), t in times.items():
        print(f"| {name} | {epochs} | {statistics.median(t):.2f} | {statistics.median(acts[name]):.2f} |")


if __name__ == "__main__":
    main()
