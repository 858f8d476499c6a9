"""Can any correction of an expert's actions save an episode from one start frame?

    python scripts/start_feasibility.py checkpoints/experts/dance_b.pt --start 1.10 [--clip dance_b]

`pdp eval-expert --every-start` lists the starts an expert does not recover from. Some of them
no policy can: the reference's state there is one the character cannot go on from (spin's
take-off into its airborne turn, whose flight falls at 5.2 m/s^2, needs more vertical speed than
the reference's state has). Others an expert could learn, had its exploration ever found the
way. This asks a cross-entropy search: from the reference's state at the start, the expert acts
with a smooth correction added (piecewise linear through a few knots), the corrections of the
episodes that stayed closest to the reference are refitted, and the best one found is kept. An
episode counts as saved when the bodies' mean distance to the reference stays under the
evaluation's 0.5 m for the searched stretch and for a while after it, the expert acting alone.

With ``--demos FILE`` a saved start's best corrected episode is written as a demonstration
(its observations and corrected actions over the searched stretch), for
``pdp train-expert --demos FILE ...`` to clone beside PPO; ``--demo-noise S`` adds its replays
under action noise S that still save the start (the clean corrected actions at the states the
noise led to).
"""

from __future__ import annotations

import argparse
import dataclasses

import numpy as np
import torch

from pdp.character import CONTROL_DT
from pdp.expert.controller import ExpertController
from pdp.expert.demos import save_demos
from pdp.sim import terms
from pdp.sim.reference import build_tables
from pdp.sim.tracking import TrackingSim

SUCCESS_M = 0.5  # the evaluation's criterion: mean body distance to the reference


def episode_distances(expert: ExpertController, sim: TrackingSim, start: int, corrections: np.ndarray, after: int,
                      record: list | None = None, noise: np.ndarray | None = None) -> np.ndarray:
    """The largest mean body distance to the reference of each env's episode from ``start``,
    acting ``expert`` plus ``corrections`` (N, H, 28) for H steps, then ``after`` steps alone.
    ``noise`` (N, H, 28) is added to the corrected actions the envs take; ``record`` gets each
    corrected step's observations and corrected actions without that noise, (N, D) and (N, 28)."""
    n, horizon = corrections.shape[:2]
    sim.reset(np.ones(n, dtype=bool), clip=np.zeros(n, dtype=int), start=np.full(n, start))
    sim.no_random_pushes()
    worst = np.zeros(n)
    for step in range(horizon + after):
        rows = sim.state_rows()
        obs = expert.features(rows)
        action = expert.residual(obs)
        if step < horizon:
            action = action + corrections[:, step]
            if record is not None:
                record.append((obs.copy(), action.copy()))
            if noise is not None:
                action = action + noise[:, step]
        r = sim.step(expert.targets(rows, action))
        worst = np.maximum(worst, terms.body_distance(r.body_pos, r.ref_body_pos)[0])
    return worst


def smooth(knots: np.ndarray, horizon: int) -> np.ndarray:
    """(N, K, A) knot values -> (N, horizon, A) piecewise linear through them."""
    k = knots.shape[1]
    pos = np.linspace(0.0, k - 1, horizon)
    lo = np.minimum(pos.astype(int), k - 2) if k > 1 else np.zeros(horizon, dtype=int)
    w = (pos - lo)[None, :, None]
    hi = np.minimum(lo + 1, k - 1)
    return (1.0 - w) * knots[:, lo] + w * knots[:, hi]


def search(path: str, *, start_s: float, clip: str | None = None, seconds: float = 0.8, after_s: float = 0.7,
           population: int = 64, iterations: int = 12, elites: int = 8, knots: int = 6, sigma: float = 0.6,
           seed: int = 0, size_cost: float = 0.0, demos: str | None = None, demo_noise: float = 0.0,
           log=print) -> dict:
    """Cross-entropy search over smooth corrections from the start at ``start_s`` seconds (the
    nearest control frame); returns the distances per iteration and the best correction found
    (its knots, and the steps it acts and the expert then acts alone). ``size_cost`` (m per
    unit of the correction's root mean square) ranks the saved corrections by distance plus size, so
    the search prefers small ones (for demonstrations: values that do not matter stay near 0).
    ``demos``: a file to write the best episode to as a demonstration, when it is saved, with
    its replays under ``demo_noise`` (``write_demo``)."""
    torch.set_num_threads(1)
    actor = ExpertController(path)
    clip = clip or actor.clips[0]
    if clip not in actor.clips:
        raise SystemExit(f"{path} tracks {', '.join(actor.clips)}, not {clip!r}: name one of those with --clip")
    (table,) = build_tables((clip,), CONTROL_DT, 10.0)
    start = int(round(start_s / table.dt))
    if not 0 <= start < table.num_starts:
        last = (table.num_starts - 1) * table.dt
        raise SystemExit(f"--start {start_s}: {clip}'s episodes start between 0 and {last:.2f} s")
    horizon, after = round(seconds / table.dt), round(after_s / table.dt)
    if not table.loop:
        left = int(table.max_steps[start])
        horizon, after = min(horizon, left), max(0, min(after, left - horizon))
    cfg = dataclasses.replace(actor.tracking, terminate_distance=np.inf)
    sim = TrackingSim([table], population, config=cfg, threads=1, seed=seed, observe_after_step=False)
    rng = np.random.default_rng(seed)
    mean = np.zeros((knots, 28))
    std = np.full((knots, 28), sigma)
    best_knots, best, best_cost = mean.copy(), np.inf, np.inf
    history = []
    for it in range(iterations):
        draw = mean + std * rng.normal(size=(population, knots, 28))
        draw[0] = mean if it == 0 else best_knots  # the best so far stays in: the best never gets worse
        worst = episode_distances(actor, sim, start, smooth(draw, horizon), after)
        # saved episodes first (with size_cost 0 the distance alone ranks them so), then the distance plus size
        cost = worst + size_cost * np.sqrt(np.mean(draw**2, axis=(1, 2))) + 1e3 * (worst >= SUCCESS_M)
        order = np.argsort(cost)
        if cost[order[0]] <= best_cost:
            best, best_cost, best_knots = float(worst[order[0]]), float(cost[order[0]]), draw[order[0]].copy()
        mean, std = draw[order[:elites]].mean(0), np.maximum(draw[order[:elites]].std(0), 0.05)
        if it == 0:
            uncorrected = float(worst[0])
        size = float(np.sqrt(np.mean(best_knots**2)))
        history.append({"best_m": best, "size": size, "saved": int(np.sum(worst < SUCCESS_M))})
        log(f"iteration {it + 1}: best episode {best:.2f} m (correction {size:.2f} rms), "
            f"{history[-1]['saved']} of {population} saved")
    result = {"clip": clip, "start_s": start * table.dt, "uncorrected_m": uncorrected,
              "best_m": best, "saved": best < SUCCESS_M, "history": history, "knots": best_knots,
              "steps": (horizon, after), "demo_steps": 0}
    if demos and result["saved"]:
        result["demo_steps"] = write_demo(demos, actor, sim, start, best_knots, horizon, after, path, result,
                                          noise=demo_noise, seed=seed)
    sim.close()
    return result


def write_demo(out: str, actor, sim, start: int, knots: np.ndarray, horizon: int, after: int, path: str,
               result: dict, noise: float = 0.0, seed: int = 0) -> int:
    """Replay the correction ``knots`` and write its corrected steps as a demonstration file;
    returns their number. With ``noise`` the other envs replay it with that action noise added,
    and the episodes of theirs that are still saved join the demonstration: the corrected
    actions without the noise at the states the noise led to, the way collection records an
    expert's clean actions at noisy states, so the clone also learns to get back to the path."""
    rows: list = []
    corrections = np.repeat(smooth(knots[None], horizon), sim.n, axis=0)
    jitter = noise * np.random.default_rng(seed).normal(size=corrections.shape)
    jitter[0] = 0.0  # env 0: the correction itself
    worst = episode_distances(actor, sim, start, corrections, after, record=rows, noise=jitter)
    keep = np.flatnonzero(worst < SUCCESS_M) if noise > 0 else np.array([0])
    obs, actions = (np.stack(x)[:, keep].reshape(-1, x[0].shape[-1]) for x in zip(*rows))
    save_demos(out, obs, actions, {"expert": str(path), "clip": result["clip"], "start_s": result["start_s"],
                                   "distance_m": float(worst[0]), "after_steps": after, "noise": noise,
                                   "episodes": len(keep), "tried": sim.n if noise > 0 else 1})
    return len(obs)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("expert")
    p.add_argument("--start", type=float, required=True, help="the start's clip time (s)")
    p.add_argument("--clip", default=None, help="which of the expert's clips (default: its first)")
    p.add_argument("--seconds", type=float, default=0.8, help="how long the correction acts")
    p.add_argument("--iterations", type=int, default=12)
    p.add_argument("--population", type=int, default=64)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--size-cost", type=float, default=0.0, metavar="M",
                   help="rank the corrections that save the start by distance + M x their root mean square "
                        "(prefer small ones; for --demos)")
    p.add_argument("--demos", default=None, metavar="FILE",
                   help="write the best corrected episode here as a demonstration, if it saves the start")
    p.add_argument("--demo-noise", type=float, default=0.0, metavar="S",
                   help="also replay the correction with action noise S in the other candidates' envs and "
                        "add their corrected actions at the states they reached, where they still save the start")
    a = p.parse_args()
    r = search(a.expert, start_s=a.start, clip=a.clip, seconds=a.seconds, iterations=a.iterations,
               population=a.population, seed=a.seed, size_cost=a.size_cost, demos=a.demos,
               demo_noise=a.demo_noise)
    verdict = "a correction saves it" if r["saved"] else "no correction found saves it"
    print(f"{r['clip']} from {r['start_s']:.2f} s: the expert alone gets {r['uncorrected_m']:.2f} m from the "
          f"reference, the best correction {r['best_m']:.2f} m: {verdict}")
    if r["demo_steps"]:
        print(f"{a.demos}: {r['demo_steps']} demonstrated steps")


if __name__ == "__main__":
    main()
