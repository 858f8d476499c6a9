"""Copy the episodes of a dataset that ran their full length (the expert never lost the
reference) into a new dataset: what `pdp collect --drop-failed` keeps, for a collection made
without it.

    python scripts/keep_completed.py runs/text10/data.zarr runs/text10/completed.zarr

An episode failed when it is shorter than its kind's length (``episode_seconds``, or
``recovery_seconds`` for a recovery episode): the collection cuts a failed episode
``failure_margin_s`` before the failure.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from pdp.character import CONTROL_DT
from pdp.data.dataset import Dataset, DatasetWriter


def completed(ds: Dataset) -> np.ndarray:
    """(episodes,) whether each episode ran its full length."""
    cfg = ds.meta["config"]
    full = np.where(ds.episode_kind == 1, round(min(cfg["recovery_seconds"], cfg["episode_seconds"]) / CONTROL_DT),
                    round(cfg["episode_seconds"] / CONTROL_DT))
    return (ds.episode_ends - ds.episode_starts) >= full


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("src", type=Path)
    p.add_argument("dst", type=Path)
    args = p.parse_args()
    if args.dst.exists():
        raise SystemExit(f"{args.dst} exists: give a new dataset folder")
    ds = Dataset(args.src)
    keep = np.flatnonzero(completed(ds))
    meta = {k: v for k, v in ds.meta.items() if k not in ("format", "version")}
    meta["config"] = {**meta["config"], "drop_failed": True, "episodes": int(len(keep))}
    meta["filtered_from"] = f"{args.src.name}: the {len(keep)} of {ds.num_episodes} episodes that ran their full length"
    ds.copy_to(DatasetWriter(args.dst, meta), keep)
    print(f"{args.dst}: {len(keep)} of {ds.num_episodes} episodes, {int(sum(ds.episode_ends[keep] - ds.episode_starts[keep])):,} steps")


if __name__ == "__main__":
    main()
