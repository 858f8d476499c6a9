"""Model cards: the ``NAME.md`` and ``NAME.json`` beside a shipped checkpoint, generated from
the file alone (``pdp card FILE``), so a card never drifts from what ships and names no path of
the machine that trained it.

A checkpoint carries its lineage under ``"lineage"`` (``pdp.checkpoint.lineage_of``): the file
it was warm-started from (name and SHA-256), every training sitting's settings, notes, and the
evaluations it shipped with, each with its command and seed.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

from pdp.checkpoint import lineage_of, read_checkpoint
from pdp.data.dataset import dataset_experts
from pdp.eval.experts import failure_summary
from pdp.eval.prompts import ONE_SHOT_MARGIN_S
from pdp.eval.stitched import times_reached
from pdp.expert.checkpoint import EXPERT_FORMAT
from pdp.expert.config import migrate
from pdp.policy.checkpoint import FORMAT as POLICY_FORMAT
from pdp.sim.terms import RewardWeights

EVERY_START = "clean, every start frame"
"""The card's name of the run with one episode from each start frame (``--every-start``)."""

EXPERT_PROTOCOL = ("random start times; success = mean body distance to the reference stays under 0.5 m for the "
                   "whole clip, 10 s for cyclic clips; survival = no fall (pelvis below 0.5 m for 0.5 s, the "
                   "reference's above) in the episode, or within 6 s after the push; errors over the successful "
                   "episodes, as PHC; noise in action units, x 0.5 = rad on the PD targets; a push lasts 0.3 s at a "
                   "random time and direction, leaving >= 6 s to recover")
"""What an expert card's numbers mean (the evaluation of ``pdp eval-expert``)."""


def expert_command(shown: str, result: dict) -> str:
    """The ``pdp eval-expert`` line that gives ``result`` for the file ``shown``, from the
    settings the result records."""
    seed = result.get("seed", 0)
    if result.get("stitched"):
        line = f"pdp eval-expert {shown} --stitched {result['stitched']} --seconds {result['seconds']:g}"
        if result.get("action_noise"):
            line += f" --action-noise {result['action_noise']:g}"
        if result.get("clips_asked"):
            line += f" --clips {' '.join(result['clips_asked'])}"
        return f"{line} --seed {seed}"
    if result.get("every_start"):
        return f"pdp eval-expert {shown} --every-start --seed {seed}"
    line = f"pdp eval-expert {shown} --episodes {result['episodes']}"
    if result.get("action_noise"):
        line += f" --action-noise {result['action_noise']:g}"
    if result.get("push_fraction"):
        line += f" --push-fraction {result['push_fraction']:g}"
    if result.get("entry_from"):
        line += f" --entry-from {' '.join(result['entry_from'])}"
    if result.get("clips_asked"):
        line += f" --clips {' '.join(result['clips_asked'])}"
    return f"{line} --seed {seed}"


def transitions_text(runs: dict) -> str:
    """The stitched evaluations' worst transitions ('' without one)."""
    parts = []
    for k, r in runs.items():
        if "failures_per_transition" in r:
            worst = sorted(r["failures_per_transition"].items(), key=lambda kv: (-kv[1], kv[0]))[:8]
            inside = sum(r["failures_per_clip"].values())
            parts.append(f"{k} ({r['mean_clips_per_sequence']:.1f} clips a sequence): "
                         + ("; ".join(f"{t} {n} of {times_reached(r, t)}" for t, n in worst) or "none")
                         + (f"; inside clips {inside}" if inside else ""))
    counted = ("the episodes that got there" if all("transitions_reached" in r for r in runs.values()
                                                    if "failures_per_transition" in r) else "times met")
    return f"\nWhere the stitched sequences failed (transition: failures of {counted}): {' | '.join(parts)}\n" if parts else ""


def evaluation(name: str, shown: str, result: dict) -> dict:
    """One evaluation a checkpoint ships with: its card row ``name``, the command that gives it
    (with the shipped file's name), its seed and its result (the JSON of ``--json``)."""
    return {"name": name, "command": expert_command(shown, result), "seed": result.get("seed", 0), "result": result}


# ----------------------------------------------------------------------------- expert text
def reward_text(cfg: dict) -> str:
    """The reward settings that differ from the defaults ('' for none)."""
    default = dataclasses.asdict(RewardWeights())
    changed = [f"{k} {v:g}" for k, v in cfg.get("rewards", {}).items() if default.get(k) != v]
    return f"; rewards changed from the defaults: {', '.join(changed)}" if changed else ""


def anchor_text(tracking: dict) -> str:
    """The card's words for the pelvis anchors of entries and bridges ('' without either)."""
    parts = []
    if tracking.get("entry_anchor_s", 0.0) > 0:
        parts.append(f"for {tracking['entry_anchor_s']:g} s after an entry")
    if tracking.get("bridge_anchor_s") is not None:
        parts.append(f"through each bridge and {tracking['bridge_anchor_s']:g} s after it")
    return f"; the reference's pelvis follows the character's {' and '.join(parts)}" if parts else ""


def focus_text(curriculum: dict) -> str:
    """The curriculum's failure focus and blended starts ('' for none)."""
    f = curriculum.get("focus_fraction", 0.0)
    if not f:
        return ""
    where = "the starts of recent failed episodes" if curriculum.get("focus_on") == "start" else "recent failures"
    blend = curriculum.get("blend_starts", 0.0)
    blend = (f", {100 * blend:.0f} % of those between the reference's state and one the expert reached there"
             if blend else "")
    when = f"up to {curriculum['focus_lead_s']} s before" if curriculum.get("focus_lead_s") else "at"
    return f"; {100 * f:.0f} % of the training episodes started {when} {where}{blend}"


def demo_text(cfg: dict) -> str:
    demos = cfg.get("demos", ())
    return (f"; behaviour cloning (weight {cfg['ppo']['demo_coef']:g}) of the demonstrations in "
            f"{', '.join(Path(d).stem for d in demos)} (`--demos`: corrected episodes from starts it failed, "
            "scripts/start_feasibility.py --demos, or a student's DAgger set, pdp distill --demos-out)"
            if demos else "")


def every_start_text(runs: dict) -> str:
    r = runs.get(EVERY_START)
    return (f"; the every-start row: `--every-start`, one episode from each of the {r['episodes']} start frames"
            if r else "")


def result_rows(runs: dict) -> str:
    return "\n".join(
        f"| {k} | {100 * r['success_rate']:.0f} % | {100 * r['survival_rate']:.0f} % | {r['mpjpe_mm']:.1f} | "
        f"{r['g_mpjpe_mm']:.1f} | {r['episode_length_s']:.2f} |"
        for k, r in runs.items())


def expert_card(ck: dict, name: str, shown: str) -> str:
    """The markdown card of an expert file's contents ``ck``, shipped as ``shown``."""
    lineage = lineage_of(ck)
    cfg, stats = migrate(ck["config"]), ck["stats"]
    tr, cur = cfg["tracking"], cfg["curriculum"]
    ev = lineage["evaluation"]
    runs = {e["name"]: e["result"] for e in ev["runs"]}
    episodes = next((e["result"]["episodes"] for e in ev["runs"] if e["name"] != EVERY_START), 100)
    failures = "; ".join(f"{k}: {where}" for k, r in runs.items()
                         if "failures_per_transition" not in r and (where := failure_summary(r)))
    failures = f"\nWhere the failed episodes lost the reference (clip time): {failures}\n" if failures else ""
    failures += transitions_text(runs)
    notes = "".join(f"- {n}\n" for n in lineage["notes"])
    commands = "; ".join(f"{e['name']}: `{e['command']}`" for e in ev["runs"])
    return f"""# Expert: {name}

- Clips: {', '.join(ck['clips'])}; pushes in training: {tr['push'].get('enabled', False)}; episodes entering from other clips' poses: {', '.join(cur.get('entry_clips', [])) or 'none'} ({100 * cur.get('entry_fraction', 0):.0f} %)
- Training: {stats['samples']:,} samples, {stats['wall_s'] / 60:.1f} min of wall time{lineage['machine']}
{notes}- Network: actor and critic MLPs {tuple(cfg['hidden'])}, observation {ck['obs_size']} values, action = reference + {cfg['action_scale']} x output (rad); exploration noise floor {cfg['min_std']}; PPO discount {cfg['ppo']['gamma']}, training episodes ended on the bodies' {tr.get('terminate_on', 'max')} distance to the reference over {tr.get('terminate_distance', 0.5)} m; {tr.get('heading', 'forward')} heading frame{anchor_text(tr)}{focus_text(cur)}{reward_text(cfg)}{demo_text(cfg)}{parent_text(lineage)}
- Evaluated {ev['date']} with `pdp eval-expert {shown} --episodes {episodes}` ({ev.get('protocol') or EXPERT_PROTOCOL}){every_start_text(runs)}

| condition | success | survival (no fall) | MPJPE (mm) | global MPJPE (mm) | mean tracked (s) |
|---|---|---|---|---|---|
{result_rows(runs)}
{failures}
Commands and seeds: {commands}
"""


def parent_text(lineage: dict) -> str:
    p = lineage.get("parent")
    return f"; warm-started from {p['file']} (SHA-256 {p['sha256'][:12]})" if p else ""


# ----------------------------------------------------------------------------- policies
def policy_command(shown: str, result: dict) -> str:
    """The ``pdp eval`` line that gives ``result`` (a ``pdp eval --json``) for the policy ``shown``."""
    # results from before their JSON named the prompts file were made on configs/prompts_text.txt
    prompts = result.get("prompts_file", "configs/prompts_text.txt")
    guide = f" --guidance {result['guidance']:g}" if result.get("guidance", 1.0) != 1.0 else ""
    if "no_fall_rate" in result:
        lo, hi = result["prompt_seconds"]
        return (f"pdp eval --checkpoint {shown} --task text --chain {result['chain']} --episodes {result['episodes']} "
                f"--seed {result.get('seed', 0)} --prompt-seconds {lo:g} {hi:g} --prompts {prompts}{guide}")
    if "prompts" in result:
        walk = result.get("walk_after_s", ONE_SHOT_MARGIN_S)  # results from before it was an option: the protocol's
        after = f" --walk-after {walk:g}" if walk != ONE_SHOT_MARGIN_S else ""
        return (f"pdp eval --checkpoint {shown} --task text --episodes {result['episodes_per_prompt']} "
                f"--seed {result.get('seed', 0)} --seconds {result['seconds']:g}{after} --prompts {prompts}{guide}")
    if result.get("pushes"):
        return (f"pdp eval --checkpoint {shown} --task push --pushes {result['pushes']} --episodes "
                f"{result['episodes']} --seconds {result.get('seconds', 10):g} --seed {result.get('seed', 0)}")
    clips = f" --clips {' '.join(result['references'])}" if result.get("references") else ""
    return (f"pdp eval --checkpoint {shown} --task track --episodes {result['episodes']} "
            f"--seconds {result.get('seconds', 10):g} --seed {result.get('seed', 0)}{clips}")


def policy_evaluation(shown: str, result: dict) -> dict:
    """One evaluation a policy ships with (``evaluation`` for ``pdp eval`` results); a tracking
    evaluation of named references (``pdp eval --clips``) is named for them."""
    if "no_fall_rate" in result:
        name = "chain"
    elif "prompts" in result:
        name = "text"
    else:
        name = result.get("pushes") or " ".join(result.get("references") or []) or "none"
    return {"name": name, "command": policy_command(shown, result), "seed": result.get("seed", 0), "result": result}


def motion_rows(evaluations: list[dict]) -> str:
    return "\n".join(f"| {e['name']} | {r['episodes']} | {100 * r['success_rate']:.1f} % | "
                     f"{100 * r['survival_rate']:.1f} % | {r['g_mpjpe_mm']:.1f} | {r['mpjpe_mm']:.1f} | "
                     f"{r['vel_mm']:.2f} | {r['acc_mm']:.2f} |" for e in evaluations for r in [e["result"]])


def chain_section(command: str, r: dict) -> str:
    rows = []
    for prompt, v in r["prompts"].items():
        if not v["stretches"]:
            continue
        judged = ", ".join(f"{c} {n}" for c, n in sorted(v["judged"].items(), key=lambda kv: -kv[1]))
        rows.append(f"| {prompt} | {v['clip']} | {v['successes']} of {v['stretches']} | {v['falls']} | {judged} |")
    falls = "; ".join(f"{t} {n} of {r['transitions'][t]}"
                      for t, n in sorted(r["falls_per_transition"].items(), key=lambda kv: -kv[1])) or "none"
    lo, hi = r["prompt_seconds"]
    return (f"- Chains, `{command}` ({r['episodes']} episodes of {r['chain']} random prompts held "
            f"{lo:g}-{hi:g} s each, each reachable from the motion before it; a fall ends the episode): **no fall in "
            f"{100 * r['no_fall_rate']:.1f} % of the chains**, prompts followed {100 * r['success_rate']:.1f} %\n\n"
            "| prompt | clip | followed | falls under it | judged as |\n|---|---|---|---|---|\n" + "\n".join(rows)
            + f"\n\nFalls per transition (of the episodes that got there): {falls}\n")


def text_section(command: str, r: dict) -> str:
    rows = []
    for prompt, v in r["prompts"].items():
        judged = ", ".join(f"{c} {n}" for c, n in sorted(v["judged"].items(), key=lambda kv: -kv[1]))
        taken = v.get("taken_as", prompt)
        rows.append(f"| {prompt} | {'=' if taken == prompt else taken} | {v['clip']} | "
                    f"{v.get('seconds', r['seconds']):.1f} | {100 * v['success_rate']:.0f} % | "
                    f"{100 * v['fall_rate']:.0f} % | {judged} |")
    own = sorted({v["start"] for v in r["prompts"].values() if v.get("start") not in (None, "walk")})
    starts = f" (of its own clip for {', '.join(own)}, which no standing motion leads into)" if own else ""
    return (f"- Evaluated with `{command}` ({r['episodes_per_prompt']} episodes per prompt from random times of the "
            f"walk clip{starts}, {r['seconds']:g} s, or, for a prompt taken as a one-shot clip's caption, that clip's "
            "length under the prompt and "
            f"{r.get('walk_after_s', ONE_SHOT_MARGIN_S):g} s of walking "
            "after it; success: no fall (pelvis below 0.5 m for 0.5 s) and the judge names the prompted clip; each prompt "
            f"conditions the policy through its nearest training caption): {100 * r['success_rate']:.1f} % over all "
            "prompts\n\n| prompt | taken as | clip | seconds | success | falls | judged as |\n"
            "|---|---|---|---|---|---|---|\n" + "\n".join(rows) + "\n")


def policy_card(ck: dict, name: str, shown: str) -> str:
    """The markdown card of a policy file's contents ``ck``, shipped as ``shown``."""
    lineage = lineage_of(ck)
    train, net, meta = ck["train"], ck["net"], ck["dataset_meta"]
    cfg = train["config"]
    encoder = f", text encoder {ck['text_encoder']['name']}" if ck.get("text_encoder") else ""
    experts = ", ".join(Path(e).as_posix() for e in dataset_experts(meta))
    head = (f"# Policy: {name}\n\n- {ck['policy']} policy, task {ck['task']}; emb {net['emb']}, "
            f"{net['encoder_layers']}+{net['decoder_layers']} layers, To={net['obs_horizon']}, "
            f"Ta={net['action_horizon']}{encoder}\n"
            f"- Trained {train['step']} steps of batch {cfg['batch']} on `{Path(cfg['dataset']).name}` (strategy "
            f"{meta['strategy']}, noise {meta['noise']}, clips {', '.join(meta['clips'])}, experts {experts})\n")
    runs = lineage["evaluation"]["runs"]
    motion = [e for e in runs if e["name"] not in ("text", "chain")]
    body = ""
    if motion:
        commands = "; ".join(f"{e['name']}: `{e['command']}`" for e in motion)
        push = ck["task"] == "push"
        survival = "survival (the paper's success)" if push else "survival"
        paper = (". Survival is what the paper calls a push recovery's success (an episode succeeds when the "
                 "character does not fall within 6 s of the push); success here asks for the tracking of the "
                 "reference as well.") if push else ""
        body += ("- Evaluated with DDIM in 3 steps (10 s episodes from random clip times, or the push task's; "
                 "success: mean body distance to the reference under 0.5 m throughout; survival: no fall, or none "
                 f"within 6 s of the push; errors over successful episodes){paper}\n\n"
                 f"| pushes or references | episodes | success | {survival} | E_g-mpjpe (mm) | E_mpjpe (mm) | "
                 "E_vel (mm/frame) | E_acc (mm/frame^2) |\n|---|---|---|---|---|---|---|---|\n"
                 f"{motion_rows(motion)}\n\nCommands and seeds: {commands}\n")
    for e in runs:
        if e["name"] == "text":
            body += "\n" + text_section(e["command"], e["result"])
        elif e["name"] == "chain":
            body += "\n" + chain_section(e["command"], e["result"])
    notes = "".join(f"\n{n}\n" for n in lineage["notes"])
    return head + body + notes


def card(path: str | Path, *, shown: str | None = None) -> tuple[str, dict]:
    """(markdown, JSON results) of a shipped checkpoint's card, from the file alone."""
    path = Path(path)
    ck = read_checkpoint(path)
    if ck["format"] not in (EXPERT_FORMAT, POLICY_FORMAT):
        raise ValueError(f"{path}: a {ck['format']!r} file has no card")
    runs = lineage_of(ck)["evaluation"]["runs"]
    if not runs:
        raise ValueError(f"{path}: carries no evaluation to write a card of (scripts/ship_expert.py and "
                         "scripts/ship_policy.py add them)")
    render = expert_card if ck["format"] == EXPERT_FORMAT else policy_card
    md = render(ck, path.stem, shown or path.as_posix())
    return md, {e["name"]: e["result"] for e in runs}


def write_card(path: str | Path, out_dir: str | Path | None = None, *, shown: str | None = None) -> list[Path]:
    """Write ``NAME.md`` and ``NAME.json`` of ``path`` into ``out_dir`` (default: beside it)."""
    path = Path(path)
    out = Path(out_dir) if out_dir is not None else path.parent
    md, runs = card(path, shown=shown)
    out.mkdir(parents=True, exist_ok=True)
    (out / f"{path.stem}.md").write_text(md)
    (out / f"{path.stem}.json").write_text(json.dumps(runs, indent=2))
    return [out / f"{path.stem}.md", out / f"{path.stem}.json"]
