"""Text-to-motion evaluation: rollouts of a text policy per prompt, judged automatically.

A prompt succeeds in an episode when the character does not fall (pelvis below 0.5 m for 0.5 s) and the
judge (``pdp.eval.judge``: nearest library clip, with mirrors, under a time-warp-tolerant
subsequence DTW on character-frame joint positions) names the clip the prompt asks for. Every
episode starts at a random time of one cyclic clip of the policy's (walk, when it has it), so
where the character starts does not give the answer away; a prompt for a motion that no
standing motion leads into (crawl, which the motion graph stitches only with itself,
``pdp.motion.stitch.allowed``) starts at a random time of its own clip and must keep it up.
A prompt taken as a one-shot clip's caption (a kick) lasts that clip's length and is judged
over it; then the walking caption takes over, as in the sandbox, and the character must stay up
for one more second. What the policy is asked for decides this, as in the sandbox: a paraphrase
of a spin kick taken as "a person kicks" kicks once and walks on (and is judged a kick). A
prompt conditions the policy through the nearest of its training captions unless
``snap_prompts`` is off.
"""

from __future__ import annotations

import dataclasses
import json
import os
from pathlib import Path

import numpy as np
import torch

from pdp.character import CONTROL_DT, CONTROL_HZ
from pdp.checkpoint import CheckpointError
from pdp.eval.judge import Judge, motion_features
from pdp.eval.metrics import fall_time
from pdp.motion.clip import MotionClip
from pdp.motion.library import MotionLibrary
from pdp.motion.stitch import allowed
from pdp.policy.controller import load_controller
from pdp.sim.reference import ReferenceTable
from pdp.sim.tracking import TrackingSim


PROTOCOL = 5
"""Version of this evaluation, in its results; 5: a prompt lasts as the clip it is taken as
(its nearest caption's, as the sandbox times it) asks, not the clip the prompt file names (4:
a paraphrase of a cyclic clip taken as a kick's caption held the kick for the whole episode);
4: a prompt the start clip cannot lead into (crawl)
starts from its own clip (3 started it from walking, where no data shows the way down); 3: a
fall is the tracking evaluation's (the pelvis below 0.5 m for 0.5 s,
``pdp.eval.metrics.fall_time``; 2 counted any frame below 0.5 m); 2: a one-shot prompt lasts its
clip, then the walking caption (1: the prompt held for the clip and a second more)."""

ONE_SHOT_MARGIN_S = 1.0
"""After a one-shot clip's prompt has lasted the clip, the episode walks on this long (no fall)."""


def prompt_steps(clip: MotionClip, dt: float) -> int | None:
    """Control steps a prompt for ``clip`` lasts before the walking caption takes over: a
    one-shot clip's length (its action done once); None for a cyclic clip (until changed)."""
    return None if clip.loop else max(1, int(round(clip.duration / dt)))


def alternatives(spec: str) -> list[str]:
    """The clips a prompt's clip spec accepts: ``dance_a|dance_b`` -> [dance_a, dance_b]."""
    return [c.strip() for c in spec.split("|") if c.strip()]


def read_prompts(path: str | Path) -> dict[str, str]:
    """Prompts and the clip each asks for: a JSON object {prompt: clip}, or lines "clip<TAB>prompt".
    The clip may name alternatives, any of which counts as success: ``dance_a|dance_b``."""
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as e:
        raise ValueError(f"{path}: cannot read the prompts ({e})") from None
    if path.suffix == ".json":
        try:
            data = json.loads(text)
        except json.JSONDecodeError as e:
            raise ValueError(f"{path}: not JSON ({e})") from None
        if not isinstance(data, dict) or not all(isinstance(k, str) and isinstance(v, str) for k, v in data.items()):
            raise ValueError(f'{path}: expected {{"prompt": "clip", ...}}')
        return data
    out = {}
    for n, line in enumerate(text.splitlines(), 1):
        if line.strip() and not line.startswith("#"):
            clip, sep, prompt = line.partition("\t")
            if not sep or not prompt.strip():
                raise ValueError(f"{path}:{n}: expected 'clip<TAB>prompt', got {line!r}")
            out[prompt.strip()] = clip.strip()
    return out


def check_prompts(prompts: dict[str, str], library: MotionLibrary) -> None:
    """A clear error for a prompt that asks for a clip the library does not hold."""
    for p, spec in prompts.items():
        for c in alternatives(spec) or [spec]:
            if c not in library:
                raise ValueError(f"prompt {p!r} asks for clip {c!r}, which is not in the library "
                                 f"({', '.join(library.names())})")


def text_setup(path: str | Path, prompts: dict[str, str] | None, *, snap_prompts: bool = True,
               **predict_kwargs) -> tuple:
    """(controller, prompts, library) of a text evaluation: the policy (one torch thread), its
    prompts (default: one training caption per clip), checked against the library."""
    torch.set_num_threads(1)
    actor = load_controller(path, snap_prompts=snap_prompts, **predict_kwargs)
    if not actor.uses_prompt:
        raise CheckpointError(f"{path}: not a text policy; evaluate it with --task track or push")
    library = MotionLibrary.default()
    prompts = prompts or {next(t for c, t in actor.caption_pairs if c == clip): clip for clip in actor.clips}
    check_prompts(prompts, library)
    return actor, prompts, library


def taken_clip(actor, prompt: str) -> str:
    """The clip a text policy takes ``prompt`` for (its nearest training caption's), which times
    the prompt as the sandbox does (``prompt_steps``: a kick's caption lasts the kick)."""
    return actor.caption_for(prompt)[0]


def start_clip(clips: list[str], library: MotionLibrary) -> str:
    return "walk" if "walk" in clips else next((c for c in clips if library.get(c).loop), clips[0])


def follows(here: str, clip: str) -> bool:
    """Whether a prompt of ``clip`` may follow motion ``here``: where the motion graph allows the
    transition, or the same motion asked again in other words (walking on after a kick, which
    the walking caption already holds, or a walk's paraphrase): what a user types as well."""
    return clip == here or allowed(here, clip)


def entry_clip(spec: str, start: str) -> str:
    """The clip a prompt's episodes start from: ``start`` where it leads into one of the clips
    the prompt accepts (``follows``), else the first of those (crawl starts crawling)."""
    clips = alternatives(spec) or [spec]
    return start if any(follows(start, c) for c in clips) else clips[0]


def evaluate_text(path: str | Path, prompts: dict[str, str] | None = None, *, episodes: int = 10,
                  seconds: float = 6.0, seed: int = 0, progress: bool = False, snap_prompts: bool = True,
                  walk_after_s: float = ONE_SHOT_MARGIN_S, **predict_kwargs) -> dict:
    """Per prompt: success rate (no fall and recognised), what the judge saw, the training
    caption the prompt was taken as (``snap_prompts``; else the prompt's own embedding
    conditions the policy); overall rate and the confusion matrix (asked clip -> judged clip ->
    episodes). A prompt taken as a one-shot clip's caption (a kick; ``taken_clip``) lasts that
    clip's length and is judged over it (entered from a walk); then the policy walks on (its walking caption) for
    ``walk_after_s`` (the protocol's ONE_SHOT_MARGIN_S), during which it must not fall either
    (all within ``seconds``)."""
    if not walk_after_s >= 0:
        raise ValueError(f"the walk after a one-shot prompt (--walk-after) must last >= 0 s, got {walk_after_s:g}")
    actor, prompts, library = text_setup(path, prompts, snap_prompts=snap_prompts, **predict_kwargs)
    judge = Judge.from_library(library)
    first = start_clip(actor.clips, library)
    tables = {c: ReferenceTable.build(library.get(c), CONTROL_DT, horizon_s=seconds + 1)
              for c in sorted({entry_clip(spec, first) for spec in prompts.values()})}

    def steps_for(prompt: str) -> tuple[int, int]:
        """(steps under the prompt, steps in all) of an episode for ``prompt``: as long as the clip
        it is taken as asks (``taken_clip``)."""
        total = int(round(seconds / CONTROL_DT))
        action = prompt_steps(library.get(taken_clip(actor, prompt)), CONTROL_DT)
        if action is None:
            return total, total
        return min(action, total), min(action + int(round(walk_after_s / CONTROL_DT)), total)

    from tqdm import tqdm

    bar = tqdm(total=sum(steps_for(p)[1] for p in prompts), unit="step",
               desc=f"{len(prompts)} prompts x {episodes} episodes", disable=not progress, leave=False)
    per_prompt, confusion = {}, {}
    rng = np.random.default_rng(seed)
    for k, (prompt, clip) in enumerate(prompts.items()):
        entry = entry_clip(clip, first)
        table = tables[entry]
        cfg = dataclasses.replace(actor.tracking, terminate_distance=np.inf, horizon_s=seconds + 1)  # no reference to keep
        sim = TrackingSim([table], episodes, config=cfg, threads=min(2, os.cpu_count() or 1), seed=seed + k,
                          observe_after_step=False)
        sim.reset(np.ones(episodes, dtype=bool), clip=np.zeros(episodes, dtype=int),
                   start=rng.integers(table.num_starts, size=episodes))
        actor.reset(episodes, seed + k)
        actor.set_prompt(prompt)
        taken_as = actor.taken_as
        body, quat, ref_pelvis = [], [], []
        action_steps, total_steps = steps_for(prompt)
        for t in range(total_steps):
            if t == action_steps:  # a one-shot action is done: walk on
                actor.set_prompt("")
            ref_pelvis.append(sim.step(actor.act(sim.state_rows())).ref_body_pos[:, 0, 2])  # the entry clip's
            bar.update(1)
            body.append(np.stack([e.data.xpos[e.ids.bodies] for e in sim.envs]))
            quat.append(np.stack([e.data.qpos[3:7] for e in sim.envs]))
        sim.close()
        body, quat = np.stack(body, 1), np.stack(quat, 1)  # (N, T, ...)
        ref_pelvis = np.stack(ref_pelvis, 1)
        falls = [fall_time(body[i, :, 0, 2], ref_pelvis[i], CONTROL_DT) for i in range(episodes)]
        fell = np.array([t is not None for t in falls])
        judged = [judge.classify(motion_features(body[i, :action_steps], quat[i, :action_steps], CONTROL_HZ))
                  for i in range(episodes)]
        ok = [(not f) and j in alternatives(clip) for f, j in zip(fell, judged)]
        per_prompt[prompt] = {"clip": clip, "success_rate": float(np.mean(ok)), "fall_rate": float(np.mean(fell)),
                              "judged": {j: judged.count(j) for j in sorted(set(judged))},
                              "fall_s": sorted(round(float(t), 2) for t in falls if t is not None),
                              "seconds": total_steps / CONTROL_HZ, "prompt_seconds": action_steps / CONTROL_HZ,
                              "taken_as": taken_as, "margin": actor.caption_margin(prompt), "start": entry}
        row = confusion.setdefault(clip, {})
        for j in judged:
            row[j] = row.get(j, 0) + 1
    bar.close()
    rates = [v["success_rate"] for v in per_prompt.values()]
    return {"success_rate": float(np.mean(rates)), "prompts": per_prompt, "confusion": confusion,
            "episodes_per_prompt": episodes, "seconds": seconds, "walk_after_s": walk_after_s,
            "snap_prompts": snap_prompts, "seed": seed,
            "protocol": PROTOCOL, "guidance": actor.guidance,
            "checkpoint": str(path)}
