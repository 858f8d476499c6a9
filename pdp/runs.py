"""What long runs share: training curves (CSV rows flushed as they are written, and TensorBoard
event files beside them), a clean stop on a signal, and the settings a resume compares."""

from __future__ import annotations

import csv
import math
import os
import signal
import threading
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


class RunLog:
    """A run's training curve: each row appended to a CSV file (fsynced) and its numbers written as
    TensorBoard scalars to the folder beside it named like it with ``.tb`` (``log.csv`` ->
    ``log.tb/``; ``tensorboard --logdir RUN``), at the row's ``step_key`` as the global step. A
    resumed run adds an event file there."""

    def __init__(self, csv_path: Path, step_key: str) -> None:
        from torch.utils.tensorboard import SummaryWriter  # tensorboard is heavy: only for runs that log

        self.csv, self.step_key = Path(csv_path), step_key
        self.tb = SummaryWriter(str(self.csv.with_suffix(".tb")))

    def add(self, row: dict) -> None:
        append_row(self.csv, row)
        step = int(row[self.step_key])
        for name, value in row.items():
            if name != self.step_key and isinstance(value, (int, float)) and math.isfinite(value):
                self.tb.add_scalar(name, value, step)

    def close(self) -> None:
        self.tb.close()


def setting_differences(saved: dict, now: dict, *, free: tuple[str, ...] = ()) -> dict:
    """{setting: (saved, now)} for each setting (nested dicts flattened to ``a.b``) that differs
    between two configurations, leaving out the ``free`` ones."""
    def flat(d: dict, prefix: str = "") -> dict:
        out = {}
        for k, v in d.items():
            out.update(flat(v, f"{prefix}{k}.") if isinstance(v, dict) else {f"{prefix}{k}": v})
        return out

    a, b = flat(saved), flat(now)
    return {k: (a.get(k), b.get(k)) for k in sorted(set(a) | set(b)) if k not in free and a.get(k) != b.get(k)}


def describe_differences(differ: dict) -> str:
    """'name saved (now new); ...' of ``setting_differences``."""
    return "; ".join(f"{k} {was!r} (now {now!r})" for k, (was, now) in differ.items())


class StopFlag:
    """SIGINT / SIGTERM ask the loop to stop after the current iteration (then it saves), instead
    of interrupting it mid-step; a second signal interrupts at once."""

    def __init__(self) -> None:
        self.requested = False
        self._old = {}
        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGINT, signal.SIGTERM):
                self._old[sig] = signal.signal(sig, self._handle)

    def _handle(self, signum, frame) -> None:
        if self.requested:
            raise KeyboardInterrupt
        self.requested = True

    def restore(self) -> None:
        for sig, handler in self._old.items():
            signal.signal(sig, handler)
