"""Recordings: save, list, load, the project's reader, and the npz / BVH / MP4 exports."""

from __future__ import annotations

import os
import threading
import time

import numpy as np
import pytest

import app.store
from app.jobs import JobRunner
from app.recorder import Recorder
from app.store import FORMAT, VERSION, RecordingError, RecordingStore, load_recording, video_timing
from pdp.character import CONTROL_DT, JOINT_NAMES
from pdp.motion.bvh import load_bvh
from pdp.motion.library import MotionLibrary
from pdp.motion.render import RenderError, offscreen_backend

STEPS = 60
ARRAYS = ("time", "qpos", "qvel", "action", "push_force", "prompt_index", "prompts",
          "contact_step", "contact_foot", "contact_pos")


def _recorder(steps: int = STEPS, session: str = "s1") -> Recorder:
    """~2 s of the walk clip with two contacts, a push and two prompts."""
    clip = MotionLibrary.default().get("walk")
    rng = np.random.default_rng(0)
    rec = Recorder(checkpoint="checkpoints/experts/walk.pt", clip="walk", dt=CONTROL_DT, session=session)
    for i in range(steps):
        t = i * CONTROL_DT
        qpos, qvel = clip.sample_qpos(t), clip.sample_qvel(t)
        contacts = {10: [("left", qpos[:3] + [0.1, 0.1, -0.9])], 25: [("right", qpos[:3] + [0.1, -0.1, -0.9])]}
        rec.add(time=t, qpos=qpos, qvel=qvel, action=qpos[7:] + rng.normal(0, 0.01, len(JOINT_NAMES)),
                contacts=contacts.get(i, []), push_force=np.array([120.0, -40.0]) if 30 <= i < 36 else np.zeros(2),
                prompt="walk forward" if i < 20 else "" if i < 40 else "wave your arms")
    return rec


@pytest.fixture
def store(tmp_path) -> RecordingStore:
    return RecordingStore(tmp_path / "recordings")


@pytest.fixture(scope="module")
def recorder() -> Recorder:
    return _recorder()


def test_save_list_load_round_trip(store, recorder):
    expected = recorder.arrays()
    summary = store.save(recorder)
    assert recorder.steps == STEPS and summary["steps"] == STEPS
    assert summary["duration_s"] == pytest.approx(STEPS * CONTROL_DT)
    assert summary["prompts"] == ["walk forward", "wave your arms"]
    assert {summary[k] for k in ("clip", "session")} == {"walk", "s1"}
    assert (store.root / f"{summary['id']}.npz").is_file()
    assert store.list() == [summary]
    assert list(store.root.iterdir()) == [store.root / f"{summary['id']}.npz"]  # no temp file left
    for rec in (store.load(summary["id"]), load_recording(store.root / f"{summary['id']}.npz")):
        meta = rec["meta"]
        assert (meta["format"], meta["version"], meta["id"]) == (FORMAT, VERSION, summary["id"])
        assert meta["joint_names"] == list(JOINT_NAMES) and meta["dt"] == CONTROL_DT
        for name in ARRAYS:
            assert rec[name].dtype == expected[name].dtype, name
            np.testing.assert_array_equal(rec[name], expected[name], err_msg=name)
    assert list(rec["contact_step"]) == [10, 25] and list(rec["contact_foot"]) == [0, 1]
    assert list(rec["prompts"]) == ["walk forward", "", "wave your arms"]
    assert np.count_nonzero(rec["push_force"].any(axis=1)) == 6


def test_list_is_newest_first(store):
    first = store.save(_recorder(5, session="a"))
    time.sleep(0.01)
    second = store.save(_recorder(5, session="b"))
    assert [s["id"] for s in store.list()] == [second["id"], first["id"]]
    assert first["id"] != second["id"]


def test_foreign_and_truncated_files_are_refused_and_skipped(store, recorder):
    good = store.save(recorder)
    data = (store.root / f"{good['id']}.npz").read_bytes()
    truncated = store.root / "20260101-000000-0000.npz"
    truncated.write_bytes(data[: len(data) // 2])
    foreign = store.root / "20260101-000000-0001.npz"
    np.savez(foreign, a=np.arange(3))
    stale = store.root / "20260101-000000-0002.npz"
    np.savez(stale, meta=np.array('{"format": "pdp-recording", "version": 99}'))
    for path, words in ((truncated, "truncated"), (foreign, "not a pdp-recording"), (stale, "version 99")):
        with pytest.raises(RecordingError, match=words) as err:
            load_recording(path)
        assert str(path) in str(err.value)
        with pytest.raises(RecordingError):
            store.load(path.stem)
    with pytest.raises(RecordingError, match="no such file"):
        load_recording(store.root / "absent.npz")
    assert [s["id"] for s in store.list()] == [good["id"]]


@pytest.mark.parametrize("bad", ["../x", "nope", "20260101-000000-zzzz", "20260101-000000-0000/../x", ""])
def test_bad_ids_raise_key_error(store, bad):
    with pytest.raises(KeyError):
        store.load(bad)
    with pytest.raises(KeyError):
        store.export(bad, "npz")


def test_unknown_id_and_bad_format(store, recorder):
    with pytest.raises(KeyError, match="no recording"):
        store.load("20260101-000000-abcd")
    rid = store.save(recorder)["id"]
    with pytest.raises(ValueError, match="npz, bvh, mp4"):
        store.export(rid, "gif")


def test_npz_export_is_the_file(store, recorder, tmp_path):
    rid = store.save(recorder)["id"]
    data, media, name = store.export(rid, "npz")
    assert data == (store.root / f"{rid}.npz").read_bytes() and name == f"{rid}.npz"
    assert media == "application/octet-stream"
    download = tmp_path / name
    download.write_bytes(data)
    np.testing.assert_array_equal(load_recording(download)["qpos"], recorder.arrays()["qpos"])


def test_bvh_export_reloads_with_the_same_joint_angles(store, recorder, tmp_path):
    rid = store.save(recorder)["id"]
    data, media, name = store.export(rid, "bvh")
    assert name == f"{rid}.bvh" and media.startswith("text/plain") and data.startswith(b"HIERARCHY")
    (tmp_path / name).write_bytes(data)
    clip = load_bvh(tmp_path / name)
    qpos = recorder.arrays()["qpos"]
    assert clip.num_frames == STEPS and clip.fps == pytest.approx(1 / CONTROL_DT, rel=1e-6)
    assert np.abs(clip.joints - qpos[:, 7:]).max() < 1e-4
    assert np.abs(clip.root_pos - qpos[:, :3]).max() < 1e-5


def test_save_is_atomic(store, recorder, monkeypatch):
    old = store.save(_recorder(5))
    before = {p.name: p.read_bytes() for p in store.root.iterdir()}

    def broken_savez(file, **arrays):
        file.write(b"PK\x03\x04 half an archive")
        raise OSError("disk full")

    monkeypatch.setattr(np, "savez", broken_savez)
    with pytest.raises(OSError, match="disk full"):
        store.save(recorder)
    assert {p.name: p.read_bytes() for p in store.root.iterdir()} == before  # no partial or temp file
    assert store.list() == [old]


def test_recorder_checks_its_input():
    rec = Recorder(checkpoint="c", clip="walk", dt=CONTROL_DT, session="s")
    ok = {"time": 0.0, "qpos": np.zeros(35), "qvel": np.zeros(34), "action": np.zeros(28), "contacts": [],
          "push_force": np.zeros(2), "prompt": ""}
    with pytest.raises(ValueError, match="qpos"):
        rec.add(**{**ok, "qpos": np.zeros(34)})
    with pytest.raises(ValueError, match="left"):
        rec.add(**{**ok, "contacts": [("middle", np.zeros(3))]})
    rec.add(**ok)
    assert rec.steps == 1


def test_empty_recording_is_not_saved(store):
    with pytest.raises(RecordingError, match="no step"):
        store.save(Recorder(checkpoint="c", clip="walk", dt=CONTROL_DT, session="s"))
    assert store.list() == []


def test_video_timing_keeps_at_most_30_fps():
    assert video_timing(1 / 30) == (1, pytest.approx(30.0))
    assert video_timing(1 / 120) == (4, pytest.approx(30.0))
    assert video_timing(1 / 20) == (1, pytest.approx(20.0))


def _needs_offscreen():
    """imageio, after checking offscreen rendering works (a failure in CI, else a skip)."""
    imageio = pytest.importorskip("imageio.v2")
    try:
        offscreen_backend()
    except RenderError as e:
        if os.environ.get("CI") == "true":
            pytest.fail(f"CI needs offscreen rendering: {e}")
        pytest.skip(str(e))
    return imageio


def test_mp4_export(store, recorder, tmp_path):
    imageio = _needs_offscreen()
    rid = store.save(recorder)["id"]
    data, media, name = store.export(rid, "mp4", width=320, height=240)
    assert (media, name) == ("video/mp4", f"{rid}.mp4")
    assert data[4:8] == b"ftyp"
    path = tmp_path / name
    path.write_bytes(data)
    stride, fps = video_timing(CONTROL_DT)
    with imageio.get_reader(path) as reader:
        frames = [f for f in reader]
        assert reader.get_meta_data()["codec"] == "h264"
        assert reader.get_meta_data()["fps"] == pytest.approx(fps, rel=1e-3)
    assert len(frames) == len(range(0, STEPS, stride))
    assert frames[0].shape == (240, 320, 3) and frames[0].std() > 5  # not a blank image


def _until(predicate, what: str, timeout: float = 30.0):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return
        time.sleep(0.02)
    pytest.fail(f"timed out waiting for {what}")


def test_mp4_render_reports_progress_part_by_part_and_joins_the_parts(store, recorder, monkeypatch):
    imageio = _needs_offscreen()
    monkeypatch.setattr(app.store, "MP4_PART_FRAMES", 25)  # 60 frames: three parts
    rid = store.save(recorder)["id"]
    seen: list[float] = []
    path = store.render_mp4(rid, width=160, height=128, progress=seen.append)
    assert len(seen) >= 4 and seen == sorted(seen) and 0 < seen[0] < 0.5 and seen[-1] == 1.0
    assert store.video(rid, width=160, height=128) == path and store.video(rid) is None  # another size
    with imageio.get_reader(path) as reader:
        assert len([f for f in reader]) == STEPS  # every part's frames, once
        assert reader.get_meta_data()["fps"] == pytest.approx(video_timing(CONTROL_DT)[1], rel=1e-3)
    monkeypatch.setattr(app.store, "write_mp4", lambda *a, **k: pytest.fail("rendered again"))
    assert store.render_mp4(rid, width=160, height=128) == path  # kept, not rendered twice


def test_jobs_run_in_the_background_with_progress_and_say_why_they_failed(tmp_path):
    runner = JobRunner()
    gate = threading.Event()

    def work(progress):
        progress(0.5)
        gate.wait(30)
        out = tmp_path / "made.txt"
        out.write_text("made")
        return out

    def broken(progress):
        raise RecordingError("cannot render b here")

    try:
        job = runner.submit("mp4", "a", work)
        assert runner.submit("mp4", "a", work) is job  # one job per thing made
        _until(lambda: job.progress == 0.5 and job.status == "running", "the job's progress")
        gate.set()
        _until(lambda: job.status == "done", "the job to finish")
        assert job.result == tmp_path / "made.txt" and job.progress == 1.0 and runner.get(job.id) is job
        assert runner.submit("mp4", "a", work) is job  # done, and its file is there
        failed = runner.submit("mp4", "b", broken)
        _until(lambda: failed.status == "failed", "the broken job")
        assert failed.error == "cannot render b here" and runner.latest("mp4", "b") is failed
        assert runner.submit("mp4", "b", broken) is not failed  # a failed job may be tried again
    finally:
        gate.set()
        runner.close()
