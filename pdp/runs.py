"""What long runs share: CSV logs flushed as they are written, a clean stop on a signal, and
the settings a resume compares."""

from __future__ import annotations

import csv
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
