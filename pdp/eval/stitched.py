"""Tracking stitched sequences: random sequences through the motion graph (``pdp.motion.stitch``),
one episode along each from its start, and where the failures happen: in which transition
(``from -> to``) or in which clip.

``pdp eval-expert CKPT --stitched 100 --seconds 20 --action-noise 0.1 --seed S --json OUT``.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

from pdp.character import CONTROL_DT
from pdp.checkpoint import CheckpointError
from pdp.eval import metrics
from pdp.eval.runner import run_episodes, score
from pdp.motion.clip import MotionClip, Segment
from pdp.motion.library import MotionLibrary
from pdp.motion.stitch import frame_labels, random_sequences
from pdp.policy.controller import load_controller

AFTER_BRIDGE_S = 1.0
"""A failure this soon after a bridge counts as its transition's (the clip was entered badly)."""


def failure_place(seq: MotionClip, frame: int) -> str:
    """Where in ``seq`` a failure at sequence frame ``frame`` counts: ``"a -> b"`` in a bridge
    or within AFTER_BRIDGE_S after one, else the clip's name."""
    labels = frame_labels(seq)
    here = labels[min(frame, len(labels) - 1)]
    if here.bridge:
        return _transition(here)
    if here.start > 0 and (frame - here.start) * CONTROL_DT <= AFTER_BRIDGE_S:
        before = labels[here.start - 1]
        if before.bridge:
            return _transition(before)
    return here.clip


def _transition(bridge: Segment) -> str:
    a, b = bridge.clip.split("->")
    return f"{a} -> {b}"


def transitions(seq: MotionClip) -> list[str]:
    """The transitions a sequence goes through, in order (``"a -> b"``)."""
    return [_transition(s) for s in seq.segments if s.bridge]


def transitions_reached(seq: MotionClip, fail_frame: int | None) -> list[str]:
    """The transitions an episode along ``seq`` got to, in order: those whose bridge began
    before it lost the reference at sequence frame ``fail_frame`` (None: it never did)."""
    return [_transition(s) for s in seq.segments if s.bridge and (fail_frame is None or s.start <= fail_frame)]


def evaluate_stitched(path: str | Path, *, sequences: int = 100, seconds: float = 20.0, seed: int = 0,
                      clips: list[str] | None = None, action_noise: float = 0.0, progress: bool = False,
                      bridge_anchor_s: float | None = None) -> dict:
    """``sequences`` random sequences of ``seconds`` over ``clips`` (default: the controller's),
    sequence i drawn with seed ``seed * 100_000 + i``; one episode along each. The JSON has the
    tracking metrics (``success_rate``, ``survival_rate``, ``episodes``, ...), how often each
    transition came up and how many episodes failed at it (``failures_per_transition``), and
    the failures inside clips (``failures_per_clip``). ``bridge_anchor_s``: anchor the bridges
    so (``TrackingConfig.bridge_anchor_s``) whatever the expert was trained with."""
    controller = load_controller(path)
    if bridge_anchor_s is not None:
        controller.tracking = dataclasses.replace(controller.tracking, bridge_anchor_s=bridge_anchor_s)
    if controller.uses_prompt:
        raise CheckpointError(f"{path}: a text policy follows prompts, not references")
    clips = list(clips or controller.clips)
    library = MotionLibrary.default()
    seqs = random_sequences(library, clips, sequences, seconds=seconds, seed=seed)
    traj = run_episodes(controller, clips=clips, episodes=sequences, seconds=seconds, seed=seed,
                        action_noise=action_noise, progress=progress, references=seqs)
    out = score(traj)
    counts: dict[str, int] = {}
    for seq in seqs:
        for t in transitions(seq):
            counts[t] = counts.get(t, 0) + 1
    reached: dict[str, int] = {}
    at_transition: dict[str, int] = {}
    in_clip: dict[str, int] = {}
    for seq, t in zip(seqs, traj):
        r = metrics.tracking_metrics(t.body_pos, t.ref_body_pos)
        frame = r.fail_frame + 1 if r.failed else None  # trajectory frame k is the state after k + 1 steps
        for tr in transitions_reached(seq, frame):
            reached[tr] = reached.get(tr, 0) + 1
        if r.failed:
            place = failure_place(seq, frame)
            (at_transition if "->" in place else in_clip)[place] = (at_transition if "->" in place
                                                                    else in_clip).get(place, 0) + 1
    out.update({"clips": clips, "stitched": sequences, "seconds": seconds, "seed": seed, "action_noise": action_noise,
                "transitions": dict(sorted(counts.items())),
                "transitions_reached": dict(sorted(reached.items())),
                "failures_per_transition": dict(sorted(at_transition.items())),
                "failures_per_clip": dict(sorted(in_clip.items())),
                "bridge_anchor_s": controller.tracking.bridge_anchor_s,
                "mean_clips_per_sequence": sum(len([s for s in q.segments if not s.bridge]) for q in seqs) / len(seqs),
                "checkpoint": str(path)})
    return out


def times_reached(r: dict, transition: str) -> int:
    """How many episodes of a stitched evaluation got to ``transition`` (a JSON written before
    that was counted: how many sequences held it)."""
    return r.get("transitions_reached", r["transitions"]).get(transition, 0)


def format_stitched(r: dict) -> str:
    worst = sorted(r["failures_per_transition"].items(), key=lambda kv: -kv[1])[:5]
    where = "; ".join(f"{t}: {n} of {times_reached(r, t)}" for t, n in worst)
    inside = "; ".join(f"in {c}: {n}" for c, n in r["failures_per_clip"].items())
    return (f"{r['stitched']} stitched sequences of {r['seconds']:g} s over {', '.join(r['clips'])} "
            f"({r['mean_clips_per_sequence']:.1f} clips each): success {100 * r['success_rate']:.1f} %, survival "
            f"{100 * r['survival_rate']:.1f} %, MPJPE {r['mpjpe_mm']:.1f} mm (action noise {r['action_noise']})"
            + (f"; failures at transitions (of the episodes that got there): {where}" if where else "") + (f"; {inside}" if inside else ""))
