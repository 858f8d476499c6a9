"""Training logs: one CSV row per iteration, flushed to disk as it is written."""

from __future__ import annotations

import csv
import os
from pathlib import Path


def append_row(path: Path, row: dict) -> None:
    """Append ``row`` to ``path`` (header on first write); fsync so a killed run keeps it."""
    new = not path.exists()
    with path.open("a", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(row))
        if new:
            w.writeheader()
        w.writerow(row)
        f.flush()
        os.fsync(f.fileno())
