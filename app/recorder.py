"""The recorder: what a session's character did, kept in memory one control step at a time.

The simulation thread fills a ``Recorder``; ``arrays()`` gives what it holds as the arrays of
a recording file, whose layout ``STEP_ARRAYS`` and ``OTHER_ARRAYS`` name (``app.store``
describes the file and writes it).
"""

from __future__ import annotations

import math
import threading

import numpy as np

from pdp.character import NQ, NUM_JOINTS, NV

FEET = ("left", "right")
NU = NUM_JOINTS

# (name, per-step shape, dtype) of the arrays stored for every step.
STEP_ARRAYS = (
    ("time", (), np.float64), ("qpos", (NQ,), np.float64), ("qvel", (NV,), np.float64),
    ("action", (NU,), np.float64), ("push_force", (2,), np.float64), ("prompt_index", (), np.int32),
)
OTHER_ARRAYS = ("prompts", "contact_step", "contact_foot", "contact_pos")


def _vector(value: np.ndarray, shape: tuple[int, ...], name: str) -> np.ndarray:
    out = np.array(value, dtype=np.float64)
    if out.shape != shape:
        raise ValueError(f"{name} has shape {out.shape}, expected {shape}")
    return out


class Recorder:
    """An in-memory recording, filled one control step at a time (thread-safe)."""

    def __init__(self, *, checkpoint: str, clip: str, dt: float, session: str) -> None:
        if not (dt > 0 and math.isfinite(dt)):
            raise ValueError(f"dt must be a positive number, got {dt!r}")
        self.checkpoint, self.clip, self.dt, self.session = str(checkpoint), str(clip), float(dt), str(session)
        self._lock = threading.Lock()
        self._steps: dict[str, list] = {name: [] for name, _, _ in STEP_ARRAYS}
        self._prompts: dict[str, int] = {}
        self._contacts: list[tuple[int, int, np.ndarray]] = []

    def add(self, *, time: float, qpos: np.ndarray, qvel: np.ndarray, action: np.ndarray,
            contacts: list[tuple[str, np.ndarray]], push_force: np.ndarray, prompt: str) -> None:
        """Append one control step. ``contacts``: (foot "left"/"right", world position)."""
        row = {"time": float(time), "qpos": _vector(qpos, (NQ,), "qpos"), "qvel": _vector(qvel, (NV,), "qvel"),
               "action": _vector(action, (NU,), "action"), "push_force": _vector(push_force, (2,), "push_force")}
        feet = []
        for foot, pos in contacts:
            if foot not in FEET:
                raise ValueError(f"contact foot must be 'left' or 'right', got {foot!r}")
            feet.append((FEET.index(foot), _vector(pos, (3,), "contact position")))
        with self._lock:
            step = len(self._steps["time"])
            row["prompt_index"] = self._prompts.setdefault(str(prompt), len(self._prompts))
            for name, value in row.items():
                self._steps[name].append(value)
            self._contacts += [(step, foot, pos) for foot, pos in feet]

    @property
    def steps(self) -> int:
        return len(self._steps["time"])

    def arrays(self) -> dict[str, np.ndarray]:
        """A snapshot of everything recorded so far, as the file's arrays."""
        with self._lock:
            out = {name: np.array(self._steps[name], dtype=dtype).reshape(-1, *shape)
                   for name, shape, dtype in STEP_ARRAYS}
            out["prompts"] = np.array(list(self._prompts), dtype=np.str_).reshape(-1)
            contacts = list(self._contacts)
        out["contact_step"] = np.array([c[0] for c in contacts], dtype=np.int32)
        out["contact_foot"] = np.array([c[1] for c in contacts], dtype=np.int8)
        out["contact_pos"] = np.array([c[2] for c in contacts], dtype=np.float64).reshape(-1, 3)
        return out
