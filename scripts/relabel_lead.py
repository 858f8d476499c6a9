"""Copy a dataset of stitched sequences with a caption lead: in every episode, the last S seconds
of a cyclic motion before the change into another cyclic motion take the next motion's label
(`pdp collect --caption-lead`, for a dataset collected without it).

    python scripts/relabel_lead.py runs/text10/union.zarr runs/text10/lead.zarr --lead 1.2
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from pdp.data.dataset import Dataset, DatasetWriter
from pdp.motion.stitch import lead_labels


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("src", type=Path)
    p.add_argument("dst", type=Path)
    p.add_argument("--lead", type=float, required=True, metavar="S", help="seconds of lead")
    args = p.parse_args()
    if args.dst.exists():
        raise SystemExit(f"{args.dst} exists: give a new dataset folder")
    ds = Dataset(args.src)
    if ds.meta["config"].get("caption_lead_s"):
        raise SystemExit(f"{args.src} already has a caption lead of {ds.meta['config']['caption_lead_s']} s")
    names = ds.meta["clips"]
    lead = int(round(args.lead / ds.meta["control_dt"]))
    changed = 0

    def relabel(steps: dict, lengths: np.ndarray) -> None:
        nonlocal changed
        at = 0
        for n in lengths:
            rows = steps["clip"][at:at + n]
            led = np.array([names.index(c) for c in lead_labels([names[i] for i in rows], lead)], dtype=rows.dtype)
            changed += int((led != rows).sum())
            steps["clip"][at:at + n] = led
            at += n

    meta = {k: v for k, v in ds.meta.items() if k not in ("format", "version")}
    meta["config"] = {**meta["config"], "caption_lead_s": args.lead}
    meta["relabelled_from"] = f"{args.src.name} (scripts/relabel_lead.py --lead {args.lead:g})"
    ds.copy_to(DatasetWriter(args.dst, meta), transform=relabel)
    print(f"{args.dst}: {ds.num_episodes} episodes, {changed:,} of {ds.num_steps:,} rows relabelled")


if __name__ == "__main__":
    main()
