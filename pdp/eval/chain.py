"""Chained text-to-motion evaluation: prompts one after another, as a user types them.

An episode starts at a random time of the policy's start clip (walk, when it has it) and gets
``chain`` prompts drawn at random from the prompt set (each differs from the one before), each
held for a time drawn in ``prompt_s``. A prompt taken as a one-shot clip's caption (a kick) lasts
that clip's length, then the walking caption takes over for the rest of its time, as in the
sandbox. Each prompt's stretch
is judged (``pdp.eval.judge``) after ``SETTLE_S`` (the transition into it) for a cyclic clip and
over its action for a one-shot one; it succeeds when the character has not fallen by its end and
the judge names one of the clips it asks for. A fall ends the episode: it counts at the
transition into the prompt it happened under (``"walk -> kick"``; the first prompt's ``"start ->
..."``); the prompts after it count as failures in the overall rate (not in their own).
A prompt follows only where the motion graph allows the transition (``pdp.motion.stitch.allowed``)
or asks for the motion under way again (a walk prompt after walking): crawl and the getups,
which no standing motion leads into, are evaluated one prompt at a time.

``pdp eval --task text --chain 5 --episodes 30 --seed S --json OUT``: ``no_fall_rate``, the
success per prompt inside chains, and the falls per transition.
"""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path

import numpy as np

from pdp.character import CONTROL_DT, CONTROL_HZ
from pdp.eval.judge import Judge, motion_features
from pdp.eval.metrics import fall_time
from pdp.eval.prompts import PROTOCOL, alternatives, follows, prompt_steps, start_clip, taken_clip, text_setup
from pdp.motion.library import MotionLibrary
from pdp.sim.reference import ReferenceTable
from pdp.sim.tracking import TrackingSim

SETTLE_S = 1.0
"""A cyclic prompt's first second is its transition: the judge looks at what follows."""


@dataclasses.dataclass(frozen=True)
class Stretch:
    """One prompt of a chain: its prompt, and its steps from the episode's start."""

    prompt: str
    start: int
    end: int
    judged_from: int
    judged_to: int
    walk_from: int | None
    """The step where a one-shot prompt's action is done and the walking caption takes over."""


def draw_chain(prompts: list[str], clips: dict[str, str], library: MotionLibrary, rng: np.random.Generator,
               *, chain: int, prompt_s: tuple[float, float], start: str = "walk",
               taken: dict[str, str] | None = None) -> list[Stretch]:
    """``chain`` prompts at random, each held for a time in ``prompt_s`` (a one-shot prompt at
    least for its clip). Each is unlike the one before and reachable from the motion before it
    (``follows``; after a one-shot prompt the character walks, ``start``): a crawl or a getup,
    which the library enters from no standing motion, is not chained. ``taken``: the clip each
    prompt is taken as (``pdp.eval.prompts.taken_clip``), which says whether it is one-shot
    (default: the first clip it asks for)."""
    taken = taken or {}
    out, t, last, here = [], 0, None, start
    for _ in range(chain):
        options = [p for p in prompts if p != last and any(follows(here, c) for c in alternatives(clips[p]))]
        if not options:
            raise ValueError(f"no prompt of the set can follow {here!r}: give prompts of standing motions "
                             "(walk, run, kick, ...)")
        p = options[int(rng.integers(len(options)))]
        here = next(c for c in alternatives(clips[p]) if follows(here, c))
        steps = int(round(rng.uniform(*prompt_s) / CONTROL_DT))
        action = prompt_steps(library.get(taken.get(p, alternatives(clips[p])[0])), CONTROL_DT)
        if action is None:
            settle = min(int(round(SETTLE_S / CONTROL_DT)), steps // 2)
            out.append(Stretch(p, t, t + steps, t + settle, t + steps, None))
        else:
            steps = max(steps, action)
            out.append(Stretch(p, t, t + steps, t, t + action, t + action))
            here = start
        t, last = t + steps, p
    return out


def evaluate_chain(path: str | Path, prompts: dict[str, str] | None = None, *, episodes: int = 30, chain: int = 5,
                   prompt_s: tuple[float, float] = (4.0, 8.0), seed: int = 0, progress: bool = False,
                   snap_prompts: bool = True, **predict_kwargs) -> dict:
    """``episodes`` chains of ``chain`` prompts of ``prompts`` (default: one training caption per
    clip), all episodes stepped together, each with its own prompts (the policy predicts anew for
    the whole batch whenever one of them changes prompt)."""
    if chain < 1 or episodes < 1:
        raise ValueError(f"chain and episodes must be >= 1, got {chain}, {episodes}")
    if not 0 < prompt_s[0] <= prompt_s[1]:
        raise ValueError(f"prompt seconds must be 0 < low <= high, got {prompt_s}")
    actor, prompts, library = text_setup(path, prompts, snap_prompts=snap_prompts, **predict_kwargs)
    rng = np.random.default_rng(seed)
    first = start_clip(actor.clips, library)
    taken = {p: taken_clip(actor, p) for p in prompts}
    chains = [draw_chain(list(prompts), prompts, library, rng, chain=chain, prompt_s=prompt_s, start=first,
                         taken=taken) for _ in range(episodes)]
    total = max(c[-1].end for c in chains)
    start = library.get(first)
    table = ReferenceTable.build(start, CONTROL_DT, horizon_s=total * CONTROL_DT + 1)
    cfg = dataclasses.replace(actor.tracking, terminate_distance=np.inf, horizon_s=total * CONTROL_DT + 1)
    sim = TrackingSim([table], episodes, config=cfg, threads=min(2, os.cpu_count() or 1), seed=seed,
                      observe_after_step=False)
    sim.reset(np.ones(episodes, dtype=bool), clip=np.zeros(episodes, dtype=int),
              start=rng.integers(table.num_starts, size=episodes))
    actor.reset(episodes, seed)
    walking = actor.default_prompt()

    def prompt_at(c: list[Stretch], t: int) -> str:
        for s in c:
            if s.start <= t < s.end:
                return walking if s.walk_from is not None and t >= s.walk_from else s.prompt
        return walking

    from tqdm import tqdm

    body, quat, ref_pelvis = [], [], []
    current: list[str] | None = None
    for t in tqdm(range(total), unit="step", desc=f"{episodes} chains of {chain}", disable=not progress, leave=False):
        now = [prompt_at(c, t) for c in chains]
        if now != current:
            actor.set_prompts(now)
            current = now
        ref_pelvis.append(sim.step(actor.act(sim.state_rows())).ref_body_pos[:, 0, 2])
        body.append(np.stack([e.data.xpos[e.ids.bodies] for e in sim.envs]))
        quat.append(np.stack([e.data.qpos[3:7] for e in sim.envs]))
    sim.close()
    body, quat, ref_pelvis = np.stack(body, 1), np.stack(quat, 1), np.stack(ref_pelvis, 1)
    return score_chains(chains, prompts, body, quat, ref_pelvis, Judge.from_library(library)) | {
        "episodes": episodes, "chain": chain, "prompt_seconds": list(prompt_s), "seed": seed,
        "snap_prompts": snap_prompts, "protocol": PROTOCOL, "guidance": actor.guidance, "checkpoint": str(path),
        "taken_as": {p: actor.caption_for(p)[1] for p in prompts},
        "margins": {p: actor.caption_margin(p) for p in prompts}}


def score_chains(chains: list[list[Stretch]], prompts: dict[str, str], body: np.ndarray, quat: np.ndarray,
                 ref_pelvis: np.ndarray, judge: Judge) -> dict:
    """The chain results of recorded episodes: body (N, T, B, 3) world positions, quat (N, T, 4)
    pelvis orientations, ref_pelvis (N, T) the start clip's pelvis height (the fall test's).
    ``fall_after_s``: per transition, how long after its prompt began each fall came (a fall in
    the first second or two is the transition's; a later one, the motion's own)."""
    per_prompt = {p: {"clip": prompts[p], "stretches": 0, "successes": 0, "falls": 0, "judged": {}} for p in prompts}
    transitions: dict[str, int] = {}
    fall_after: dict[str, list[float]] = {}  # per transition, each fall's seconds into its prompt
    no_fall = 0
    for i, c in enumerate(chains):
        fall = fall_time(body[i, :, 0, 2], ref_pelvis[i], CONTROL_DT)
        fall_step = None if fall is None else int(round(fall / CONTROL_DT))
        no_fall += fall_step is None
        before = "start"
        for s in c:
            here = "|".join(alternatives(prompts[s.prompt]))
            move = f"{before} -> {here}"
            before = here
            if fall_step is not None and fall_step < s.start:
                break  # the episode ended before this prompt
            transitions[move] = transitions.get(move, 0) + 1
            v = per_prompt[s.prompt]
            v["stretches"] += 1
            if fall_step is not None and fall_step < s.end:
                v["falls"] += 1
                fall_after.setdefault(move, []).append(round((fall_step - s.start) * CONTROL_DT, 2))
                continue
            seen = judge.classify(motion_features(body[i, s.judged_from:s.judged_to], quat[i, s.judged_from:s.judged_to],
                                                  CONTROL_HZ))
            v["judged"][seen] = v["judged"].get(seen, 0) + 1
            v["successes"] += seen in alternatives(prompts[s.prompt])
    for v in per_prompt.values():
        v["success_rate"] = v["successes"] / v["stretches"] if v["stretches"] else None
    asked = sum(len(c) for c in chains)
    return {"no_fall_rate": no_fall / len(chains),
            "success_rate": sum(v["successes"] for v in per_prompt.values()) / asked,
            "prompts": per_prompt, "transitions": dict(sorted(transitions.items())),
            "falls_per_transition": {k: len(v) for k, v in sorted(fall_after.items())},
            "fall_after_s": {k: sorted(v) for k, v in sorted(fall_after.items())}}


def format_chain(r: dict) -> str:
    """The chained evaluation in a few lines: prompts, the worst transitions, the totals."""
    lines = []
    for p, v in r["prompts"].items():
        rate = "  n/a" if v["success_rate"] is None else f"{100 * v['success_rate']:5.1f} %"
        lines.append(f"{rate}  {p!r} ({v['clip']}): {v['successes']} of {v['stretches']} in chains, "
                     f"{v['falls']} falls, judged {v['judged']}")
    worst = sorted(r["falls_per_transition"].items(), key=lambda kv: -kv[1])[:6]
    if worst:
        after = r.get("fall_after_s", {})
        lines.append("falls at: " + "; ".join(
            f"{t}: {n} of {r['transitions'][t]}" + (f" ({', '.join(f'{s:g}' for s in after[t])} s in)" if t in after else "")
            for t, n in worst))
    lines.append(f"{r['checkpoint']}: {r['episodes']} chains of {r['chain']} prompts: no fall in "
                 f"{100 * r['no_fall_rate']:.1f} %, prompts followed {100 * r['success_rate']:.1f} %")
    return "\n".join(lines)
