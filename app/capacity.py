"""How many characters this machine keeps at real time: the default of ``--max-sessions``.

Measured at start-up on the checkpoint sessions open on, with a session of it drawing its
scene: one tick's work less the policy's (physics, observation, the scene and panel) and the
policy's batched prediction at 1 and at ``PROBE_BATCH`` sessions (one forward pass per tick for
all of them, ``app.inference``), then the largest N with

    N x step + policy(N) <= HEADROOM x period

with ``policy(N)`` interpolated linearly in N. The sessions take turns at the one interpreter
(``app.loop.Turns``), so their ticks add up on one core whatever the machine has: measured with
8 browser tabs, sessions spread over the 2 cores by threads ran at 0.64-0.69 of real time.
"""

from __future__ import annotations

import dataclasses
import os
import time

import torch

HEADROOM = 0.8
"""Share of each control period the sessions may fill (the rest: the API, the views, jitter)."""

PROBE_BATCH = 8
MAX_SESSIONS = 32


@dataclasses.dataclass(frozen=True)
class Costs:
    """Milliseconds of one control step on this machine."""

    step_ms: float  # one session's tick less the policy: physics, observation, scene and panel
    policy_ms: float  # the prediction at batch 1 (0: an expert, in the step)
    policy_batch_ms: float  # at batch PROBE_BATCH
    period_ms: float
    cores: int


def sessions_for(c: Costs) -> int:
    """The most sessions ``c`` keeps at real time (at least 1)."""
    best = 1
    for n in range(1, MAX_SESSIONS + 1):
        policy = c.policy_ms + (c.policy_batch_ms - c.policy_ms) * (n - 1) / (PROBE_BATCH - 1)
        if n * c.step_ms + policy > HEADROOM * c.period_ms:
            break
        best = n
    return best


def measure(session, *, ticks: int = 30) -> Costs:
    """The costs of ``session`` (an ``app.session.Session`` with a view, on a policy or an
    expert; ticked here unpaced): each tick's wall time less its policy's, and, for a policy,
    its batched prediction (``app.inference``) at 1 and at ``PROBE_BATCH`` sessions."""
    torch.set_num_threads(1)
    for _ in range(5):
        session.tick()
    wall = policy = 0.0
    for _ in range(ticks):
        start = time.perf_counter()
        session.tick()
        wall += (time.perf_counter() - start) / ticks
        policy += session.stage_ms.get("policy", 0.0) / ticks
    sim = session.sim
    predictor = getattr(sim.controller, "predictor", None)
    model = getattr(sim.controller, "model", None)
    if predictor is None or model is None:  # an expert (or unbatched): its network runs in each session's tick
        return Costs(step_ms=1e3 * wall, policy_ms=0.0, policy_batch_ms=0.0, period_ms=1e3 * sim.dt,
                     cores=os.cpu_count() or 1)
    cfg = model.net_cfg

    def timed(n: int) -> float:
        obs = torch.zeros(n, cfg.obs_horizon, cfg.obs_dim)
        text = torch.zeros(n, cfg.text_dim) if cfg.text_dim else None
        noise = torch.zeros(n, cfg.action_horizon, cfg.action_dim)
        predictor(obs, text, noise=noise, steps=3, sampler="ddim")
        start = time.perf_counter()
        for _ in range(10):
            predictor(obs, text, noise=noise, steps=3, sampler="ddim")
        return 100.0 * (time.perf_counter() - start)  # ms per call: 1e3 x total / 10

    return Costs(step_ms=1e3 * wall - policy, policy_ms=timed(1), policy_batch_ms=timed(PROBE_BATCH),
                 period_ms=1e3 * sim.dt, cores=os.cpu_count() or 1)


def describe(c: Costs, n: int) -> str:
    policy = (f", the policy {c.policy_ms:.1f} ms for one session and {c.policy_batch_ms:.1f} ms for {PROBE_BATCH} "
              "in one pass" if c.policy_ms else "")
    return (f"{n} sessions keep real time here (measured: {c.step_ms:.1f} ms a session's step besides the "
            f"policy{policy}; the sessions take turns at one interpreter, {c.period_ms:.1f} ms a step; "
            "--max-sessions sets it)")
