"""Give a dataset the motion library's current captions: its rows keep their clip labels, and
the captions a text policy trains on (the dataset's metadata, written at collection) become the
library's for those clips. For a caption change that needs no new collection.

    python scripts/recaption.py runs/t36/data.zarr

Prints each clip whose captions changed (old -> new); a clip the library does not know keeps its
own. The metadata is rewritten in one attribute write, and the rows are not touched.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from pdp.data.dataset import Dataset, DatasetError, DatasetWriter
from pdp.motion.library import MotionLibrary


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("dataset", type=Path)
    args = p.parse_args()
    try:
        ds = Dataset(args.dataset)
    except DatasetError as e:
        raise SystemExit(f"recaption: error: {e}") from None
    lib = MotionLibrary.default()
    old = dict(ds.meta.get("captions", {}))
    new = {c: (lib.captions(c) if c in lib else old.get(c, [])) for c in ds.meta["clips"]}
    changed = [c for c in new if new[c] != old.get(c)]
    for c in changed:
        print(f"{c}:\n  was {old.get(c)}\n  now {new[c]}")
    if not changed:
        print(f"{args.dataset}: its captions are the library's already")
        return 0
    writer = DatasetWriter(args.dataset)
    writer.group.attrs["meta"] = {**writer.meta, "captions": new}
    print(f"{args.dataset}: captions of {len(changed)} clip(s) rewritten")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
