"""A sandbox session in-process: commands, contact log, recording, fall reset, and the benchmark."""

from __future__ import annotations

import time
from concurrent.futures import Future

import numpy as np
import pytest

from app import commands as cmd
from app.session import ContactLog, Session, SessionConfig, checkpoint_names, heading
from app.sim import PhysicsSim
from app.store import RecordingStore, load_recording
from conftest import ROOT
from pdp.motion.library import MotionLibrary

EXPERT = ROOT / "checkpoints" / "experts" / "walk.pt"


def test_contact_log_keeps_touchdowns_in_the_frame_of_the_push():
    log = ContactLog()
    yaw = np.pi / 2  # facing +y
    log.set_frame(np.array([1.0, 2.0, 0.9]), yaw, t=10.0)
    log.update([("left", np.array([1.0, 2.5, 0.0]))], t=10.2)  # 0.5 m ahead
    log.update([("left", np.array([1.0, 2.5, 0.0]))], t=10.3)  # still down: no new touchdown
    log.update([], t=10.4)
    log.update([("right", np.array([1.3, 2.0, 0.0])), ("right", np.array([1.1, 2.0, 0.0]))], t=10.5)  # 0.2 m right
    assert [(f, round(x, 6), round(y, 6), round(t, 6)) for f, x, y, t in log.points] == [
        ("left", 0.5, 0.0, 0.2), ("right", 0.0, -0.2, 0.5)]
    v = log.version
    log.clear()
    assert log.points == [] and log.version > v


def test_heading_of_a_yaw_rotation():
    for yaw in (-2.0, 0.0, 0.7, 3.0):
        assert heading(np.array([np.cos(yaw / 2), 0, 0, np.sin(yaw / 2)])) == pytest.approx(yaw)


def test_checkpoint_names_are_short_and_unique():
    assert checkpoint_names(["a/walk.pt", "b/walk.pt", "c/push.pt"]) == {
        "walk": "a/walk.pt", "b/walk": "b/walk.pt", "push": "c/push.pt"}


def test_validation_names_the_bad_value():
    with pytest.raises(ValueError, match="fraction"):
        cmd.validate_push(0, 2.0, 0.3)
    with pytest.raises(ValueError, match="direction_deg"):
        cmd.validate_push(float("inf"), 0.1, 0.3)
    with pytest.raises(ValueError, match="at most"):
        cmd.validate_prompt("x" * 501)
    assert cmd.validate_prompt("  a  person\tdances ").text == "a person dances"
    with pytest.raises(ValueError, match="speed"):
        cmd.validate_speed(0.0)


@pytest.fixture
def session(tmp_path):
    s = Session("t", MotionLibrary.default(), checkpoint_names([str(EXPERT)]), RecordingStore(tmp_path),
                config=SessionConfig(fall_reset_s=0.2))
    yield s
    s.stop()


def _run(s: Session, ticks: int) -> None:
    for _ in range(ticks):
        while not s.commands.empty():
            s.apply(s.commands.get())
        s.tick()


def test_a_push_reaches_the_physics_and_the_recording(session, tmp_path):
    assert session.prompt_suggestions(["a person dances"]) == ["a person dances"]  # not a text policy
    session.commands.put(cmd.Record(True))
    session.commands.put(cmd.Prompt("a person walks"))
    _run(session, 10)
    session.commands.put(cmd.Push(90.0, 0.3, 0.3, relative=True))
    _run(session, 30)
    session.commands.put(cmd.Record(False))
    _run(session, 1)
    state = session.snapshot()
    assert state["pushes"] == 1 and state["prompt"] == "a person walks"
    assert state["contacts_since_push"], "the feet landed after the push"
    rec = load_recording(tmp_path / f"{state['last_recording']['id']}.npz")
    assert len(rec["time"]) == 40
    force = rec["push_force"]
    assert np.count_nonzero(np.linalg.norm(force, axis=1)) == 9  # 0.3 s at 30 Hz
    assert np.linalg.norm(force, axis=1).max() == pytest.approx(0.3 * 60.4 * 9.81, rel=0.02)


def test_a_stop_hears_the_saved_recording_even_when_the_session_ends_first(session, tmp_path):
    session.commands.put(cmd.Record(True))
    _run(session, 5)
    reply = Future()
    session.commands.put(cmd.Record(False, reply=reply))
    _run(session, 1)
    saved = reply.result(timeout=0)
    assert saved["steps"] == 5 and (tmp_path / f"{saved['id']}.npz").is_file()
    session.commands.put(cmd.Record(True))
    _run(session, 3)
    late = Future()
    session.commands.put(cmd.Record(False, reply=late))  # still queued when the session ends
    session.stop()
    assert late.result(timeout=0)["steps"] == 3


def test_a_session_below_real_time_is_flagged_unless_paused_or_slowed_on_purpose(session):
    def window(sim_seconds: float) -> dict:
        """One tick closing a 2 s window of wall time that stepped ``sim_seconds`` of simulation."""
        session._window = (time.perf_counter() - 2.0, sim_seconds)
        _run(session, 1)
        return session.snapshot()

    s = window(0.5)
    assert s["behind_real_time"] and s["real_time_factor"] < 0.9
    assert not window(2.0)["behind_real_time"]
    session.commands.put(cmd.Speed(0.25))
    assert not window(0.5)["behind_real_time"]  # a quarter speed asked for: 0.26 is on time
    session.commands.put(cmd.Speed(1.0))
    session.commands.put(cmd.Pause(True))
    assert not window(0.0)["behind_real_time"]


def test_a_fall_resets_after_the_configured_pause(session):
    session.commands.put(cmd.Push(0.0, 1.0, 2.0))
    for _ in range(300):
        _run(session, 1)
        if session.resets:
            break
    assert session.resets == 1 and session.snapshot()["time"] < 0.1


def test_pause_single_step_and_seek(session):
    session.commands.put(cmd.Pause(True))
    _run(session, 5)
    t = session.snapshot()["time"]
    session.commands.put(cmd.Step())
    _run(session, 3)
    assert session.snapshot()["time"] == pytest.approx(t + 1 / 30)
    session.commands.put(cmd.Seek(0.9))
    _run(session, 1)
    s = session.snapshot()
    assert s["clip_time"] == pytest.approx(0.9, abs=1 / 60) and s["qpos"] == s["reference_qpos"]


def test_bench_sandbox_reports_every_stage():
    from app.bench import STAGES, bench_sandbox, format_table

    r = bench_sandbox(str(EXPERT), seconds=0.5, sessions=2, load_seconds=1.0)
    assert r["single"]["real_time_factor"] > 0 and set(r["single"]["stage_ms"]) == set(STAGES)
    assert all(v > 0 for v in r["single"]["stage_ms"].values())
    assert len(r["load"]["real_time_factor"]) == 2 and "session 1" in format_table(r)


@pytest.fixture(scope="module")
def text_checkpoint(tmp_path_factory):
    """A text policy trained a few steps on a few seconds of the walk expert's data."""
    from pdp.data.collect import CollectConfig, collect
    from pdp.policy.train import BCTrainer, TrainConfig

    tmp = tmp_path_factory.mktemp("text")
    collect([str(EXPERT)], tmp / "d.zarr", CollectConfig(episodes=2, episode_seconds=1.0, num_envs=2), progress=False)
    out = tmp / "text.pt"
    BCTrainer(TrainConfig(dataset=str(tmp / "d.zarr"), out=str(out), task="text", steps=3, batch=8, emb=32,
                          encoder_layers=1, decoder_layers=1, threads=1)).run(progress=False)
    return out


def test_a_text_checkpoint_takes_the_prompt_and_embeds_it_once(text_checkpoint, tmp_path):
    s = Session("t", MotionLibrary.default(), checkpoint_names([str(text_checkpoint)]), RecordingStore(tmp_path))
    try:
        assert s.uses_prompt and s.snapshot()["prompt"] == "a person walks forward"  # the caption it starts with
        assert not s.sim.has_reference
        # The panel suggests what the policy was trained on (its data's captions), not the library's.
        assert s.prompt_suggestions(["a person does a backflip"]) == MotionLibrary.default().captions("walk")
        s.commands.put(cmd.Prompt("a person dances"))
        _run(s, 5)
        assert s.sim.controller.prompt == "a person dances" and s.snapshot()["prompt"] == "a person dances"
        # The policy is conditioned on its nearest training caption, and the panel says which.
        assert s.snapshot()["prompt_taken_as"] in MotionLibrary.default().captions("walk")
        embeddings = dict(s.sim.controller._embeddings)
        _run(s, 5)
        assert s.sim.controller._embeddings.keys() == embeddings.keys()  # not recomputed per step
        assert s.snapshot()["time"] > 0.3
    finally:
        s.stop()


def test_a_one_shot_prompt_lasts_its_clip_then_walking_takes_over(tmp_path):
    from pdp.data.collect import CollectConfig, collect
    from pdp.policy.train import BCTrainer, TrainConfig

    collect([str(EXPERT), str(EXPERT.parent / "punch.pt")], tmp_path / "d.zarr",
            CollectConfig(episodes=2, episode_seconds=0.5, num_envs=1), progress=False)
    out = tmp_path / "text2.pt"
    BCTrainer(TrainConfig(dataset=str(tmp_path / "d.zarr"), out=str(out), task="text", steps=2, batch=8, emb=32,
                          encoder_layers=1, decoder_layers=1, threads=1)).run(progress=False)
    lib = MotionLibrary.default()
    # A two-step policy falls in the punch, and a fall reset (after fall_reset_s of wall time, which
    # a loaded machine reaches within the punch's ticks) starts the prompt's countdown again: none here.
    s = Session("t", lib, checkpoint_names([str(out)]), RecordingStore(tmp_path), config=SessionConfig(fall_reset_s=0))
    try:
        s.commands.put(cmd.Prompt("a person punches"))
        _run(s, 1)
        assert s.snapshot()["prompt"] == "a person punches"
        lasts = int(round(lib.get("punch").duration * 30))
        _run(s, lasts - 2)
        assert s.snapshot()["prompt"] == "a person punches"
        _run(s, 3)
        assert s.snapshot()["prompt"] == "a person walks forward"  # the punch is done: walking again
        s.commands.put(cmd.Prompt("a person walks"))  # a cyclic clip's prompt stays
        _run(s, lasts + 5)
        assert s.snapshot()["prompt"] == "a person walks"
    finally:
        s.stop()


def test_prompt_response_parts_twins_only_after_the_prompt(text_checkpoint):
    from app.bench import prompt_response

    r = prompt_response(str(text_checkpoint), "a person kicks", before_s=0.3, after_s=0.5, threshold_m=1e-6)
    # Identical twins until the prompt (same start, same sampling seed), parted right after it.
    assert r["from"] == "a person walks forward" and r["response_s"] is not None and r["response_s"] <= 0.1
    same = prompt_response(str(text_checkpoint), "a person walks forward", before_s=0.3, after_s=0.5, threshold_m=1e-6)
    assert same["response_s"] is None and same["gap_end_m"] < 1e-9
    with pytest.raises(ValueError, match="not a text policy"):
        prompt_response(str(EXPERT), "a person kicks")


def test_a_push_checkpoint_carries_its_training_landings_and_the_plot_overlays_them(tmp_path):
    import shutil

    import torch

    from app.view import contact_figure
    from pdp.eval.contacts import attach_contacts, nearest_condition, read_contacts
    from pdp.checkpoint import CheckpointError

    push = tmp_path / "push.pt"
    shutil.copy(ROOT / "checkpoints" / "experts" / "push.pt", push)
    carried = attach_contacts(push, episodes=8)  # one episode per condition
    assert len(carried["conditions"]) == 8 and carried["source"] == str(push)
    assert any(c["points"] for c in carried["conditions"])
    assert read_contacts(push) == carried and torch.load(push, weights_only=True)["format"] == "pdp-expert"
    assert nearest_condition(carried, 85.0, 0.14)["direction_deg"] == 90.0
    assert nearest_condition(carried, 350.0, 0.08) == carried["conditions"][0]  # front, 7.5 %
    with pytest.raises(CheckpointError, match="without pushes"):
        attach_contacts(shutil.copy(EXPERT, tmp_path / "walk.pt"))

    s = Session("c", MotionLibrary.default(), checkpoint_names([str(push)]), RecordingStore(tmp_path))
    try:
        assert s.training_contacts() is None  # no push yet
        s.commands.put(cmd.Push(direction_deg=180.0, fraction=0.15, duration=0.3, relative=True))
        _run(s, 2)
        label, pts = s.training_contacts()
        assert "180 deg, 15 %" in label and len(pts) == len(nearest_condition(carried, 180.0, 0.15)["points"])
        fig = contact_figure(s.contacts.points, s.training_contacts())
        assert len(fig.data) == 5 and "trained on" in fig.data[0].name  # 2 carried + 2 feet + pelvis
    finally:
        s.stop()


def test_a_getup_expert_lying_at_its_start_is_not_fallen():
    sim = PhysicsSim(ROOT / "checkpoints" / "experts" / "getup_facedown.pt", MotionLibrary.default())
    try:
        assert sim.env.fallen and not sim.pose().fallen  # the pelvis is down, as its reference's is
        for _ in range(90):  # the clip's 3 s: it gets up with its reference
            sim.step()
        assert not sim.env.fallen and not sim.pose().fallen
    finally:
        sim.close()


def test_the_sandbox_reads_a_checkpoint_once_for_its_check_and_all_its_sessions(monkeypatch):
    import torch

    from app import sim
    from pdp.motion.library import MotionLibrary

    sim._read_once.cache_clear()
    reads = []
    load = torch.load
    monkeypatch.setattr(torch, "load", lambda f, *a, **k: (reads.append(str(f)), load(f, *a, **k))[1])
    library = MotionLibrary.default()
    walk = ROOT / "checkpoints" / "experts" / "walk.pt"
    sim.load_controller(walk)  # the start-up check
    sessions = [sim.PhysicsSim(walk, library), sim.PhysicsSim(walk, library)]
    assert reads == [str(walk.resolve())]
    assert sessions[0].controller is not sessions[1].controller  # each session keeps its own state


def test_a_universal_tracker_offers_a_stitched_sequence_and_its_ghost_follows_it(tmp_path):
    """``pdp-sandbox --checkpoint universal.pt --clip-file seq.npz``: the sequence is in the
    clip picker of a checkpoint that tracks any reference (not of a phase-keyed specialist),
    and the reference the character follows is the sequence's, frame by frame."""
    from app.main import add_clip_files
    from pdp.motion.clip import ClipError
    from pdp.motion.io import save_npz
    from pdp.motion.stitch import stitch

    library = MotionLibrary.default().copy()  # the cached default stays the 15 clips for later tests
    seq = stitch(library, [("walk", 1.0), ("run", 1.0)], name="walk_run")
    save_npz(seq, tmp_path / "walk_run.npz")
    names = add_clip_files(library, [str(tmp_path / "walk_run.npz")])
    assert names == ("walk_run",) and "walk_run" in library
    with pytest.raises(ClipError, match="has a clip named 'walk_run' already"):
        add_clip_files(library, [str(tmp_path / "walk_run.npz")])
    (tmp_path / "bad.npz").write_bytes(b"not a clip")
    with pytest.raises(ClipError, match="bad.npz"):
        add_clip_files(MotionLibrary.default(), [str(tmp_path / "bad.npz")])
    universal = PhysicsSim(ROOT / "checkpoints" / "wip" / "universal.pt", library, "walk_run", extra_clips=names)
    assert universal.clips[-1] == "walk_run" and universal.clip == "walk_run"
    specialist = PhysicsSim(ROOT / "checkpoints" / "experts" / "walk.pt", library, extra_clips=names)
    assert specialist.clips == ["walk"]  # its observation holds the walk's phase: no other reference
    want = seq.resample(30.0).qpos
    for k in range(1, 40):
        universal.step()
        ghost = universal.pose().ref_qpos
        np.testing.assert_allclose(ghost[7:], want[k, 7:], atol=1e-6)
        np.testing.assert_allclose(ghost[:3], want[k, :3], atol=1e-6)
    universal.close()
    specialist.close()


def test_a_clip_brought_by_the_user_is_tracked_in_its_session_only(tmp_path):
    """The panel's upload button and POST /api/clips: the file's clip joins this session's
    picker and the character follows it; another session's library does not change; a
    checkpoint that follows only its own clips refuses it, and a bad file says which."""
    from concurrent.futures import Future

    from pdp.motion.bvh import write_bvh

    write_bvh(MotionLibrary.default().get("kick"), tmp_path / "my kick.bvh")
    data = (tmp_path / "my kick.bvh").read_bytes()
    library = MotionLibrary.default()
    universal = {"universal": str(ROOT / "checkpoints" / "wip" / "universal.pt")}
    mine = Session("a", library, universal, RecordingStore(tmp_path / "a"))
    other = Session("b", library, universal, RecordingStore(tmp_path / "b"))
    try:
        mine.apply(cmd.Upload("my kick.bvh", data))
        assert mine.sim.clip == "my_kick" and "my_kick" in mine.sim.clips and mine.sim.physics
        assert "tracking it as **my_kick**" in mine.upload_note and "ours" in mine.upload_note  # what it inferred
        assert "my_kick" not in other.sim.clips and "my_kick" not in library
        _run(mine, 20)
        ref = MotionLibrary.default().get("kick").resample(30.0).qpos
        np.testing.assert_allclose(mine.pose.ref_qpos[7:], ref[20, 7:], atol=1e-3)  # the ghost plays the upload
        mine.apply(cmd.Upload("my kick.bvh", data))  # the same file again: numbered
        assert mine.sim.clip == "my_kick_2"
        mine.apply(cmd.Upload("junk.bvh", b"HIERARCHY\nnonsense"))
        assert mine.upload_note.startswith("Not added: junk.bvh") and mine.sim.clip == "my_kick_2"
    finally:
        mine.stop()
        other.stop()
    walk = Session("c", MotionLibrary.default(), checkpoint_names([str(EXPERT)]), RecordingStore(tmp_path / "c"))
    try:
        from app.uploads import import_upload

        clip, _ = import_upload("k.bvh", data, set())
        reply: Future = Future()
        walk.apply(cmd.AddClip(clip, reply=reply))
        assert isinstance(reply.result(0), ValueError) and "follows only its own clips" in str(reply.result(0))
        assert walk.sim.clips == ["walk"]
    finally:
        walk.stop()


def test_an_ambiguous_prompt_names_the_skill_it_nearly_asked_for():
    """Under the shipped text policy's captions "a person moves" is nearest a jump caption, a walk
    caption 0.003 behind; the panel and /api/state say so."""
    from app.sim import AMBIGUOUS_MARGIN

    sim = PhysicsSim(ROOT / "checkpoints" / "text.pt", MotionLibrary.default())
    try:
        ranked = sim.controller.nearest_clips("a person moves")
        assert [c for c, _ in ranked[:2]] == ["jump", "walk"] and ranked[0][1] - ranked[1][1] < AMBIGUOUS_MARGIN
        sim.set_prompt("a person moves")
        assert sim.prompt_rivals() == ("walk", pytest.approx(ranked[0][1] - ranked[1][1]))
        sim.set_prompt("a person kicks")  # a training caption names its skill clearly
        assert sim.prompt_rivals() is None
    finally:
        sim.close()


def test_a_crowded_server_draws_each_scene_at_half_rate_while_the_physics_keeps_its_own(tmp_path, monkeypatch):
    from types import SimpleNamespace

    import app.view
    from app.bench import throwaway_server
    from app.sessions import FULL_RATE_SESSIONS, SessionManager
    from app.view import PANEL_HZ, SessionView

    server = throwaway_server()
    view = SessionView(server.scene, server.gui, prefix="/crowd", atomic=server.atomic)  # with its panel
    s = Session("crowd", MotionLibrary.default(), checkpoint_names([str(EXPERT)]), RecordingStore(tmp_path),
                config=SessionConfig(fall_reset_s=0.5), view=view)
    clock = [1000.0]  # the view's clock, a control period a tick (the test ticks unpaced)
    monkeypatch.setattr(app.view, "time", SimpleNamespace(perf_counter=lambda: clock[0]))
    drawn, panels = [], []
    scene, panel = s.view._draw_scene, s.view._draw_panel
    s.view._draw_scene = lambda session: (drawn.append(session.steps), scene(session))
    s.view._draw_panel = lambda session: (panels.append(session.steps), panel(session))
    for every in (1, 2):
        s.view.scene_every, start, drawn[:], panels[:] = every, s.steps, [], []
        for _ in range(60):
            clock[0] += s.sim.dt
            s.tick()
        assert s.steps == start + 60 and len(drawn) == 60 // every  # every step simulated, every n-th drawn
        assert abs(len(panels) - 60 * s.sim.dt * PANEL_HZ / every) <= 1  # the panel's rate stretched alike
    s.stop()
    server.stop()
    # The manager sets the rate from the number of sessions.
    manager = SessionManager(MotionLibrary.default(), {}, RecordingStore(tmp_path / "m"))
    views = [SimpleNamespace(scene_every=1) for _ in range(FULL_RATE_SESSIONS + 1)]
    manager.sessions = {f"s{i}": SimpleNamespace(view=v) for i, v in enumerate(views[:FULL_RATE_SESSIONS])}
    manager._set_scene_rates()
    assert [v.scene_every for v in views[:FULL_RATE_SESSIONS]] == [1] * FULL_RATE_SESSIONS
    manager.sessions["crowd"] = SimpleNamespace(view=views[-1])
    manager._set_scene_rates()
    assert [v.scene_every for v in views] == [2] * len(views)
    manager.sessions = {}
    manager.close_all()
