"""The player thread outlives a failed tick (viser's buffer can raise from a player thread), and
stops with its reason when every tick fails."""

from __future__ import annotations

import time

from app.loop import MAX_FAILED_TICKS, PacedPlayer


class Flaky(PacedPlayer):
    period = 0.002

    def __init__(self, fail_on: set[int] | None = None, always: bool = False) -> None:
        super().__init__("flaky")
        self.fail_on, self.always, self.ticks = fail_on or set(), always, 0

    def tick(self) -> None:
        self.ticks += 1
        if self.always or self.ticks in self.fail_on:
            raise RuntimeError("deque mutated during iteration")


def _wait(cond, seconds: float = 5.0) -> None:
    end = time.monotonic() + seconds
    while not cond() and time.monotonic() < end:
        time.sleep(0.01)


def test_a_failed_tick_is_counted_and_the_player_goes_on():
    p = Flaky(fail_on={2, 5})
    p.start()
    _wait(lambda: p.ticks > 20)
    p.stop()
    assert p.ticks > 20  # it kept ticking past the failures
    assert p.failed_ticks == 2 and p.fault is None


def test_a_player_whose_every_tick_fails_stops_with_its_reason():
    p = Flaky(always=True)
    p.start()
    _wait(lambda: not p._thread.is_alive())
    assert not p._thread.is_alive()
    assert p.ticks == MAX_FAILED_TICKS == p.failed_ticks
    assert p.fault == "RuntimeError: deque mutated during iteration"


def test_the_manager_frees_the_slot_of_a_session_whose_ticks_kept_failing(tmp_path):
    from types import SimpleNamespace

    from app.sessions import SessionManager
    from app.store import RecordingStore
    from pdp.motion.library import MotionLibrary

    manager = SessionManager(MotionLibrary.default(), {}, RecordingStore(tmp_path))
    stopped = []
    broken = SimpleNamespace(fault="RuntimeError: boom", view=None, stop=lambda: stopped.append("broken"))
    fine = SimpleNamespace(fault=None, view=None, stop=lambda: stopped.append("fine"))
    manager.sessions = {"api-1": broken, "api-2": fine}
    _wait(lambda: "api-1" not in manager.sessions)
    assert list(manager.sessions) == ["api-2"] and stopped == ["broken"]
    assert "kept failing (RuntimeError: boom)" in manager._endings["api-1"]
    manager.sessions = {}
    manager.close_all()
