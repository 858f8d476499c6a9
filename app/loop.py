"""The player thread both sandbox modes share: commands applied between ticks, wall-clock
pacing without a backlog, a stoppable thread and a thread-safe snapshot for the HTTP API."""

from __future__ import annotations

import contextlib
import math
import queue
import threading
import time

import numpy as np

from pdp.character import CONTROL_DT

CLOCK_EPOCH = time.perf_counter()
"""Every player ticks on multiples of its period from this one instant, so the sessions of a
server tick together and their policy calls meet in one batch (``app.inference``)."""


def _plain(value):
    if callable(value):
        value = value()
    return value.tolist() if isinstance(value, np.ndarray) else value


def next_boundary(now: float, period: float) -> float:
    """The first tick of the shared clock at or after ``now``."""
    return CLOCK_EPOCH + math.ceil((now - CLOCK_EPOCH) / period) * period


class Turns:
    """The players of a server take turns at the interpreter: one holds it for a whole tick
    (``held``), and lets it go only while it waits for work that runs without the interpreter
    (``released``: the batch of every session's policy call in ONNX Runtime).

    Without turns, 8 sessions ticking in threads of their own collided at every hand-over of
    the interpreter (each tick hands it over many times: MuJoCo's step, ONNX Runtime and the
    websocket thread run without it), and each of their stages took 7-10 times its time alone;
    with them, a session's stages take what they take alone, and the policy calls still meet in
    one batch."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._holder: int | None = None

    @contextlib.contextmanager
    def held(self):
        self._lock.acquire()
        self._holder = threading.get_ident()
        try:
            yield
        finally:
            self._holder = None
            self._lock.release()

    @contextlib.contextmanager
    def released(self):
        """Let the turn go meanwhile, if this thread holds it (else nothing)."""
        mine = self._holder == threading.get_ident()
        if mine:
            self._holder = None
            self._lock.release()
        try:
            yield
        finally:
            if mine:
                self._lock.acquire()
                self._holder = threading.get_ident()


class PacedPlayer:
    """Subclasses set ``period`` (s) and implement ``apply(command)`` and ``tick()``; ``tick``
    publishes its state with ``publish``. With ``turns`` (the server's ``Turns``) each tick
    is taken in turn with the server's other players."""

    period: float = CONTROL_DT

    def __init__(self, name: str, turns: Turns | None = None) -> None:
        self._turns = turns
        self.commands: queue.Queue[object] = queue.Queue()
        self._lock = threading.Lock()
        self._snapshot: dict = {}
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)

    def apply(self, command) -> None:
        """Apply one queued command (in the player thread)."""

    def tick(self) -> None:
        """Advance one period and draw."""

    # ----------------------------------------------------------------------------- lifecycle
    def start(self) -> None:
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=2.0)

    def snapshot(self) -> dict:
        """The latest published state as plain data (arrays as lists, deferred values computed)."""
        with self._lock:
            state = self._snapshot
        return {k: _plain(v) for k, v in state.items()}

    def publish(self, state: dict) -> None:
        """Publish this tick's state. Its values may be arrays or functions of no arguments (of
        values of this tick only): they become lists when a snapshot is asked for, so a tick does
        not convert what nobody reads (8 sessions publish 240 times a second)."""
        with self._lock:
            self._snapshot = state

    # ----------------------------------------------------------------------------- loop
    def _run(self) -> None:
        next_tick = next_boundary(time.perf_counter(), self.period)
        self._stop.wait(max(0.0, next_tick - time.perf_counter()))
        while not self._stop.is_set():
            with self._turns.held() if self._turns is not None else contextlib.nullcontext():
                while True:
                    try:
                        self.apply(self.commands.get_nowait())
                    except queue.Empty:
                        break
                self.tick()
            next_tick += self.period
            delay = next_tick - time.perf_counter()
            if delay < -self.period:  # too slow for real time: carry on from the clock's next tick, no backlog
                next_tick = next_boundary(time.perf_counter(), self.period)
                delay = next_tick - time.perf_counter()
            self._stop.wait(max(0.0, delay))
