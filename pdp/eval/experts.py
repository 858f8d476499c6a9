"""Evaluating an expert: success rate and tracking errors over episodes from random clip times
(the episodes are run by ``pdp.eval.runner``), and their one-line summary.

An episode runs the clip's full length from its start time (cyclic clips: 10 s of looping)
with the expert's deterministic action (plus optional Gaussian action noise, and optionally
one random horizontal pelvis push). It fails when the mean distance between the bodies and
their reference exceeds 0.5 m at any step (the PHC criterion); it survives when the pelvis
never stays below the fall height (0.5 m) for 0.5 s while the reference's is above it, the
criterion for pushes. Errors are averaged over the
frames of the successful episodes, as PHC reports them: root-relative MPJPE compares body
positions relative to the pelvis, global MPJPE the world positions (mm).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from pdp.eval.runner import evaluate


def evaluate_expert(path: str | Path, *, episodes: int = 100, action_noise: float = 0.0, push_fraction: float = 0.0,
                    seed: int = 0, clips: list[str] | None = None, entry_from: list[str] | None = None,
                    every_start: bool = False, seconds: float = 10.0, entry_anchor_s: float | None = None) -> dict:
    """``pdp eval-expert``: success rate, survival and tracking errors (see ``pdp.eval.runner``);
    ``entry_from``: every episode starts in a pose of these clips (entering the expert's motion);
    ``every_start``: one episode from each start frame instead of ``episodes`` random ones."""
    return evaluate(path, episodes=episodes, seed=seed, action_noise=action_noise, push_fraction=push_fraction,
                    clips=clips, entry_from=entry_from, every_start=every_start, seconds=seconds,
                    entry_anchor_s=entry_anchor_s)


def format_result(r: dict) -> str:
    where = failure_summary(r)
    return (f"{', '.join(r['clips'])}: success {100 * r['success_rate']:.1f} % of {r['episodes']} episodes "
            + ("(one from every start frame) " if r.get("every_start") else "") +
            f"(survival {100 * r['survival_rate']:.1f} %), "
            f"MPJPE {r['mpjpe_mm']:.1f} mm (global {r['g_mpjpe_mm']:.1f} mm), "
            f"mean episode {r['episode_length_s']:.2f} s "
            f"(action noise {r['action_noise']}, push {r['push_fraction']}"
            + (f", entering from {', '.join(r['entry_from'])}" if r.get("entry_from") else "")
            + (f", anchored {r['entry_anchor_s']:g} s" if r.get("entry_anchor_s") else "") + ")"
            + (f"; failures at clip time: {where}" if where else ""))


SOON_AFTER_START_S = 1.0
"""Failures this soon after their episode's start count as the start's (``failure_summary``)."""


def _times(times: list[float]) -> str:
    """'0.2, 0.4, 2.1 s', or the min, quartiles and max of more than 5 times."""
    shown = times if len(times) <= 5 else np.percentile(times, [0, 25, 50, 75, 100])
    label = "" if len(times) <= 5 else "min, quartiles, max "
    return f"{label}{', '.join(f'{t:.1f}' for t in shown)} s"


def failure_summary(r: dict) -> str:
    """Where in its clip each clip's failed episodes lost the reference: 'spin 3 (0.2, 0.4,
    2.1 s)', the quartiles instead when there are more than 5, and how many of them failed
    within SOON_AFTER_START_S of their start, with those starts' clip times (starts the
    expert cannot recover from, however well it follows the clip from elsewhere; ``pdp
    eval-expert --every-start`` lists them one by one); '' when none failed."""
    parts = []
    for clip, times in sorted(r.get("failure_clip_times_s", {}).items()):
        text = f"{clip} {len(times)} ({_times(times)}"
        elapsed = r.get("failure_elapsed_s", {}).get(clip, [])
        soon = sorted(s for s, e in zip(r.get("failure_start_times_s", {}).get(clip, []), elapsed)
                      if e <= SOON_AFTER_START_S)
        if soon:
            text += f"; {len(soon)} within {SOON_AFTER_START_S:g} s of starting at {_times(soon)}"
        parts.append(text + ")")
    return "; ".join(parts)
