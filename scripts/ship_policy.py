"""Copy a trained policy into checkpoints/ without its training state (optimizer, schedule), with
a card of measured numbers passed as JSON files from `pdp eval --json`.

    python scripts/ship_policy.py runs/track_walk_nc.pt checkpoints/track_walk.pt runs/eval_nc.json ...
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from pdp.checkpoint import save_atomic
from pdp.policy.checkpoint import FORMAT
from pdp.checkpoint import load_checkpoint


def main() -> None:
    src, dst, *evals = sys.argv[1:]
    ck = load_checkpoint(src, expect=FORMAT)
    train = ck["train"]
    ck["train"] = {"step": train["step"], "config": train["config"]}  # what produced it, not how to resume it
    save_atomic(ck, dst)
    cfg, net, meta = train["config"], ck["net"], ck["dataset_meta"]
    head = f"""# Policy: {Path(dst).stem}

- {ck['policy']} policy, task {ck['task']}; emb {net['emb']}, {net['encoder_layers']}+{net['decoder_layers']} layers, To={net['obs_horizon']}, Ta={net['action_horizon']}{', text encoder ' + ck['text_encoder']['name'] if ck.get('text_encoder') else ''}
- Trained {train['step']} steps of batch {cfg['batch']} on `{cfg['dataset']}` (strategy {meta['strategy']}, noise {meta['noise']}, clips {', '.join(meta['clips'])}, experts {', '.join(meta['experts'])})
"""
    results = [json.loads(Path(path).read_text()) for path in evals]
    if ck["task"] == "text":
        card = head + text_table(dst, results)
    else:
        card = head + motion_table(dst, results)
    Path(dst).with_suffix(".md").write_text(card)
    print(card)


def motion_table(dst: str, results: list[dict]) -> str:
    rows = [f"| {r['pushes'] or 'none'} | {r['episodes']} | {100 * r['success_rate']:.1f} % | "
            f"{100 * r['survival_rate']:.1f} % | {r['g_mpjpe_mm']:.1f} | {r['mpjpe_mm']:.1f} | "
            f"{r['vel_mm']:.2f} | {r['acc_mm']:.2f} |" for r in results]
    return f"""- Evaluated with `pdp eval --checkpoint {dst} --task track|push --episodes N --seconds 10 --sampler ddim --sampling-steps 3` (10 s episodes from random clip times; success: mean body distance to the reference under 0.5 m throughout; survival: no fall, or none within 6 s of the push; errors over successful episodes)

| pushes | episodes | success | survival | E_g-mpjpe (mm) | E_mpjpe (mm) | E_vel (mm/frame) | E_acc (mm/frame^2) |
|---|---|---|---|---|---|---|---|
""" + "\n".join(rows) + "\n"


def text_table(dst: str, results: list[dict]) -> str:
    out = []
    for r in results:
        out.append(f"""- Evaluated with `pdp eval --checkpoint {dst} --task text --episodes {r['episodes_per_prompt']} --seed {r.get('seed', 0)} --seconds {r['seconds']:g} --prompts configs/prompts_text.txt` ({r['episodes_per_prompt']} episodes per prompt from random times of the walk clip, {r['seconds']:g} s, or a one-shot clip's length under the prompt and 1 s of walking after it; success: no fall and the judge names the prompted clip; each prompt conditions the policy through its nearest training caption): {100 * r['success_rate']:.1f} % over all prompts

| prompt | taken as | clip | seconds | success | falls | judged as |
|---|---|---|---|---|---|---|
""")
        for prompt, v in r["prompts"].items():
            judged = ", ".join(f"{c} {n}" for c, n in sorted(v["judged"].items(), key=lambda kv: -kv[1]))
            taken = v.get("taken_as", prompt)
            out.append(f"| {prompt} | {'=' if taken == prompt else taken} | {v['clip']} | {v.get('seconds', r['seconds']):.1f} | "
                       f"{100 * v['success_rate']:.0f} % | {100 * v['fall_rate']:.0f} % | {judged} |\n")
        out.append("\n")
    return "".join(out)


if __name__ == "__main__":
    main()
