"""Copy a trained policy into checkpoints/ without its training state (optimizer, schedule), with
a card of measured numbers passed as JSON files from `pdp eval --json`.

    python scripts/ship_policy.py runs/track_walk_nc.pt checkpoints/track_walk.pt runs/eval_nc.json ...
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from pdp.expert.checkpoint import save_atomic
from pdp.policy.checkpoint import FORMAT
from pdp.expert.checkpoint import load_checkpoint


def main() -> None:
    src, dst, *evals = sys.argv[1:]
    ck = load_checkpoint(src, expect=FORMAT)
    train = ck["train"]
    ck["train"] = {"step": train["step"], "config": train["config"]}  # what produced it, not how to resume it
    save_atomic(ck, dst)
    rows = []
    for path in evals:
        r = json.loads(Path(path).read_text())
        rows.append(f"| {r['pushes'] or 'none'} | {r['episodes']} | {100 * r['success_rate']:.1f} % | "
                    f"{100 * r['survival_rate']:.1f} % | {r['g_mpjpe_mm']:.1f} | {r['mpjpe_mm']:.1f} | "
                    f"{r['vel_mm']:.2f} | {r['acc_mm']:.2f} |")
    cfg, net, meta = train["config"], ck["net"], ck["dataset_meta"]
    card = f"""# Policy: {Path(dst).stem}

- {ck['policy']} policy, task {ck['task']}; emb {net['emb']}, {net['encoder_layers']}+{net['decoder_layers']} layers, To={net['obs_horizon']}, Ta={net['action_horizon']}
- Trained {train['step']} steps of batch {cfg['batch']} on `{cfg['dataset']}` (strategy {meta['strategy']}, noise {meta['noise']}, clips {', '.join(meta['clips'])}, experts {', '.join(meta['experts'])})
- Evaluated with `pdp eval --checkpoint {dst} --task track|push --episodes N --seconds 10 --sampler ddim --sampling-steps 3` (10 s episodes from random clip times; success: mean body distance to the reference under 0.5 m throughout; survival: no fall, or none within 6 s of the push; errors over successful episodes)

| pushes | episodes | success | survival | E_g-mpjpe (mm) | E_mpjpe (mm) | E_vel (mm/frame) | E_acc (mm/frame^2) |
|---|---|---|---|---|---|---|---|
""" + "\n".join(rows) + "\n"
    Path(dst).with_suffix(".md").write_text(card)
    print(card)


if __name__ == "__main__":
    main()
