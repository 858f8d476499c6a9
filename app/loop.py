"""The player thread both sandbox modes share: commands applied between ticks, wall-clock
pacing without a backlog, a stoppable thread and a thread-safe snapshot for the HTTP API."""

from __future__ import annotations

import contextlib
import logging
import math
import queue
import threading
import time

import numpy as np

from pdp.character import CONTROL_DT

log = logging.getLogger(__name__)

MAX_FAILED_TICKS = 30
"""A player whose ticks fail this many times in a row stops (a fault every tick meets); one
failed tick is logged and the next goes on. viser's message buffer, written from a player
thread, can raise from inside asyncio now and then (``RuntimeError: deque mutated during
iteration``, an ``asyncio.Event`` set outside its loop); before this, that killed the session's
thread and froze its tab."""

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
        self.failed_ticks = 0
        """Ticks that raised, over the player's life (each logged; the player goes on)."""
        self.fault: str | None = None
        """Why the player stopped, when MAX_FAILED_TICKS ticks in a row failed (else None)."""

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
    def _failed(self, exc: Exception, in_a_row: int) -> bool:
        """Log a failed tick; True when the player must stop (MAX_FAILED_TICKS in a row)."""
        self.failed_ticks += 1
        name = self._thread.name
        if in_a_row >= MAX_FAILED_TICKS:
            self.fault = f"{type(exc).__name__}: {exc}"
            log.error("%s: %d ticks in a row failed, stopping (last: %s)", name, in_a_row, self.fault, exc_info=exc)
            self._stop.set()
            return True
        if in_a_row == 1:
            log.warning("%s: a tick failed, going on (%d so far)", name, self.failed_ticks, exc_info=exc)
        return False

    def _run(self) -> None:
        next_tick = next_boundary(time.perf_counter(), self.period)
        self._stop.wait(max(0.0, next_tick - time.perf_counter()))
        in_a_row = 0
        while not self._stop.is_set():
            with self._turns.held() if self._turns is not None else contextlib.nullcontext():
                try:
                    while True:
                        try:
                            self.apply(self.commands.get_nowait())
                        except queue.Empty:
                            break
                    self.tick()
                    in_a_row = 0
                except Exception as exc:  # noqa: BLE001 - a player outlives one bad tick
                    in_a_row += 1
                    if self._failed(exc, in_a_row):
                        return
            next_tick += self.period
            delay = next_tick - time.perf_counter()
            if delay < -self.period:  # too slow for real time: carry on from the clock's next tick, no backlog
                next_tick = next_boundary(time.perf_counter(), self.period)
                delay = next_tick - time.perf_counter()
            self._stop.wait(max(0.0, delay))
