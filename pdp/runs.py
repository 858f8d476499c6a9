"""What long runs share: CSV logs flushed as they are written, and a clean stop on a signal."""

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
