import dataclasses

import numpy as np
import pytest

from pdp.data.dataset import STEP_FIELDS, Dataset, DatasetError, DatasetWriter, Episode, dataset_experts
from pdp.data.sampler import windows


def _episode(n, value, clip=0, kind=0):
    steps = {k: np.full((n, *shape), value, dtype=dtype) for k, (shape, dtype) in STEP_FIELDS.items()}
    return Episode(steps, clip=clip, kind=kind)


META = {"strategy": "noisy-clean", "noise": 0.2, "control_dt": 1 / 30, "clips": ["walk"]}


def test_episodes_append_and_read_back(tmp_path):
    path = tmp_path / "d.zarr"
    w = DatasetWriter(path, META)
    w.add(_episode(5, 1.0))
    w.add(_episode(3, 2.0, kind=1))
    ds = Dataset(path)
    assert ds.num_episodes == 2 and ds.num_steps == 8
    assert list(ds.episode_starts) == [0, 5] and list(ds.episode_ends) == [5, 8]
    assert list(ds.episode_kind) == [0, 1]
    assert np.all(ds.episode(1)["action"] == 2.0)
    assert ds.meta["strategy"] == "noisy-clean" and ds.meta["format"] == "pdp-dataset"
    # Appending later continues the same dataset; a different strategy is refused.
    DatasetWriter(path, META).add(_episode(2, 3.0))
    assert Dataset(path).num_steps == 10
    with pytest.raises(DatasetError, match="strategy"):
        DatasetWriter(path, {**META, "strategy": "clean-clean"})


def test_a_killed_collection_keeps_every_committed_episode(tmp_path):
    path = tmp_path / "d.zarr"
    w = DatasetWriter(path, META)
    w.add(_episode(4, 1.0))
    # Simulate a kill after the rows of the next episode were written but before its commit.
    for name, (shape, _) in STEP_FIELDS.items():
        w.group[name].resize((10, *shape))
        w.group[name][4:10] = 9
    w.group["episode_clip"].append(np.array([0], dtype="int16"))
    ds = Dataset(path)
    assert ds.num_episodes == 1 and ds.num_steps == 4
    assert np.all(ds.load(["action"])["action"] == 1.0)
    # The next writer drops the partial rows and labels.
    w2 = DatasetWriter(path, META)
    w2.add(_episode(2, 5.0))
    ds = Dataset(path)
    assert ds.num_steps == 6 and np.all(ds.episode(1)["action"] == 5.0)
    assert len(ds.episode_clip) == 2 and w2.group["episode_clip"].shape[0] == 2


def test_bad_datasets(tmp_path):
    with pytest.raises(DatasetError, match="no such dataset"):
        Dataset(tmp_path / "missing.zarr")
    (tmp_path / "junk.zarr").mkdir()
    with pytest.raises(DatasetError, match="not a pdp dataset"):
        Dataset(tmp_path / "junk.zarr")
    w = DatasetWriter(tmp_path / "d.zarr", META)
    bad = _episode(3, 0.0)
    bad.steps["action"] = np.zeros((3, 5))
    with pytest.raises(DatasetError, match="action has shape"):
        w.add(bad)


def test_windows_pad_at_episode_edges():
    w = windows(np.array([0, 4]), np.array([4, 6]), obs_horizon=3, action_horizon=3)
    assert w.obs_index.shape == (6, 3)
    assert w.obs_index[0].tolist() == [0, 0, 0]  # history before the start repeats the first step
    assert w.obs_index[2].tolist() == [0, 1, 2]
    assert w.obs_index[4].tolist() == [4, 4, 4]  # the second episode does not see the first
    assert w.action_index[2].tolist() == [2, 3, 3]  # actions past the end repeat the last one
    assert w.action_valid[2].tolist() == [True, True, False]
    assert w.action_index[5].tolist() == [5, 5, 5] and w.action_valid[5].tolist() == [True, False, False]
    with pytest.raises(ValueError, match="horizons"):
        windows(np.array([0]), np.array([3]), 0, 1)


@pytest.fixture(scope="module")
def tiny_expert(tmp_path_factory):
    from pdp.expert.config import ExpertConfig
    from pdp.expert.train import Trainer

    out = tmp_path_factory.mktemp("expert")
    cfg = ExpertConfig(clips=("walk",), num_envs=8, steps_per_iter=16, total_samples=8 * 16 * 2, hidden=(32, 32),
                       checkpoint_every_s=1e9)
    Trainer(cfg, out).run(progress=False)
    return out / "expert.pt"


@pytest.mark.parametrize("strategy", ["noisy-clean", "clean-clean", "noisy-noisy"])
def test_collection_strategies_record_the_right_action(tmp_path, tiny_expert, strategy):
    from pdp.data.collect import CollectConfig, collect

    cfg = CollectConfig(strategy=strategy, noise=0.3, episodes=4, episode_seconds=0.5, recovery_fraction=0.0,
                        num_envs=4, failure_margin_s=0.0)
    r = collect([tiny_expert], tmp_path / "d.zarr", cfg, progress=False)
    ds = Dataset(tmp_path / "d.zarr")
    assert r["episodes"] == ds.num_episodes == 4
    d = ds.load(["action", "executed", "qpos", "ref_qpos"])
    diff = np.abs(d["action"] - d["executed"]).max()
    if strategy == "noisy-clean":
        assert diff > 0.05  # executed the noisy action, recorded the clean one
    else:
        assert diff < 1e-6
    # The first row of each episode starts on the reference (no recovery episodes here).
    first = d["qpos"][ds.episode_starts]
    assert np.all(np.isfinite(first)) and ds.meta["clips"] == ["walk"] and ds.meta["strategy"] == strategy


def test_recovery_episodes_start_off_the_reference(tmp_path, tiny_expert):
    from pdp.data.collect import CollectConfig, collect

    cfg = CollectConfig(episodes=4, episode_seconds=0.5, recovery_fraction=1.0, recovery_offset_m=0.2,
                        recovery_seconds=0.3, num_envs=4, failure_margin_s=0.0)
    collect([tiny_expert], tmp_path / "r.zarr", cfg, progress=False)
    ds = Dataset(tmp_path / "r.zarr")
    assert np.all(ds.episode_kind == 1)
    assert np.all(ds.episode_ends - ds.episode_starts == 9)  # 0.3 s at 30 Hz
    d = ds.load(["qpos", "ref_qpos"])
    s = ds.episode_starts
    # Root moved off the reference's next frame by up to 0.2 m (plus one frame of motion).
    offset = np.linalg.norm(d["qpos"][s, :2] - d["ref_qpos"][s, 0, :2], axis=1)
    assert offset.max() > 0.02 and offset.max() < 0.3


def test_transition_episodes_start_from_another_clips_pose(tmp_path, tiny_expert):
    from pdp.data.collect import CollectConfig, collect
    from pdp.motion.rotations import yaw as yaw_angle
    from pdp.sim.reference import ENTRY_STEPS
    from pdp.expert.config import ExpertConfig
    from pdp.expert.train import Trainer
    from pdp.sim.reference import build_tables

    punch = tmp_path / "punch"
    Trainer(ExpertConfig(clips=("punch",), num_envs=4, steps_per_iter=8, total_samples=32, hidden=(32, 32),
                         checkpoint_every_s=1e9), punch).run(progress=False)
    cfg = CollectConfig(episodes=6, episode_seconds=0.5, recovery_fraction=0.0, transition_fraction=1.0,
                        transition_seconds=0.2, num_envs=3, failure_margin_s=0.0)
    collect([tiny_expert, punch / "expert.pt"], tmp_path / "t.zarr", cfg, progress=False)
    ds = Dataset(tmp_path / "t.zarr")
    assert np.all(ds.episode_kind == 2) and np.all(ds.episode_ends - ds.episode_starts == 6)
    d = ds.load(["qpos", "ref_qpos", "phase"])
    poses = np.concatenate([t.qpos for t in build_tables(["walk", "punch"], 1.0 / 30.0, 0.2)])
    # The one-shot punch is entered from its beginning (the walk from any time of its cycle).
    punch_id = ds.meta["clips"].index("punch")
    punch_starts = ds.episode_starts[ds.episode_clip == punch_id]
    assert len(punch_starts) == 3
    from pdp.motion.library import MotionLibrary

    punch_seconds = MotionLibrary.default().get("punch").duration
    assert np.all(d["phase"][punch_starts] * punch_seconds < (ENTRY_STEPS + 1) / 30.0)
    for s in ds.episode_starts:
        # The joints are exactly a frame of one of the collection's clips...
        assert np.abs(poses[:, 7:] - d["qpos"][s, 7:]).max(axis=1).min() < 1e-6  # stored as float32
        # ...put over the expert's reference root, facing its way (one frame of motion apart).
        ref = d["ref_qpos"][s, 0]
        assert np.linalg.norm(d["qpos"][s, :2] - ref[:2]) < 0.1
        assert abs(np.angle(np.exp(1j * (yaw_angle(d["qpos"][s, 3:7]) - yaw_angle(ref[3:7]))))) < np.radians(10)
    with pytest.raises(ValueError, match="transition_fraction"):
        CollectConfig(recovery_fraction=0.5, transition_fraction=0.6)


def test_collect_cli(tmp_path, tiny_expert, capsys):
    from pdp.cli import main

    out = tmp_path / "c.zarr"
    assert main(["collect", "--experts", str(tiny_expert), "--episodes", "2", "--episode-seconds", "0.3",
                 "--envs", "2", "--out", str(out), "--quiet"]) == 0
    assert Dataset(out).num_episodes == 2
    assert main(["collect", "--experts", str(tmp_path / "nope.pt"), "--episodes", "1", "--out", str(out)]) == 2
    capsys.readouterr()
    # a bad setting is one message naming it, not a traceback
    assert main(["collect", "--experts", str(tiny_expert), "--clips", "hop", "--out", str(out), "--quiet"]) == 2
    assert main(["collect", "--experts", str(tiny_expert), "--actor", str(tiny_expert), "--strategy",
                 "noisy-noisy", "--out", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "clips asked for (hop)" in err and "noisy-noisy" in err and "Traceback" not in err


def _rows(rng, n=4):
    from pdp.data.dataset import LOOKAHEAD

    def quats(*shape):
        q = rng.normal(size=(*shape, 4))
        return q / np.linalg.norm(q, axis=-1, keepdims=True)

    qpos = rng.normal(size=(n, 35))
    qpos[:, 3:7] = quats(n)
    return {"qpos": qpos, "body_pos": rng.normal(size=(n, 15, 3)), "body_quat": quats(n, 15),
            "body_vel": rng.normal(size=(n, 15, 3)), "body_angvel": rng.normal(size=(n, 15, 3)),
            "ref_body_pos": rng.normal(size=(n, LOOKAHEAD, 15, 3)), "ref_body_quat": quats(n, LOOKAHEAD, 15),
            "push_flag": rng.uniform(size=n)}


def _turned(rows, yaw, shift):
    from pdp.motion.rotations import quat_to_mat

    qz = np.array([np.cos(yaw / 2), 0, 0, np.sin(yaw / 2)])
    rz = quat_to_mat(qz)

    def qmul(q):
        w2, v2 = q[..., :1], q[..., 1:]
        return np.concatenate([qz[0] * w2 - v2 @ qz[1:, None], qz[0] * v2 + w2 * qz[1:] + np.cross(qz[1:], v2)], -1)

    out = dict(rows)
    out["qpos"] = rows["qpos"].copy()
    out["qpos"][:, 3:7] = qmul(rows["qpos"][:, 3:7])
    for k in ("body_pos", "ref_body_pos"):
        out[k] = rows[k] @ rz.T + shift
    for k in ("body_vel", "body_angvel"):
        out[k] = rows[k] @ rz.T
    for k in ("body_quat", "ref_body_quat"):
        out[k] = qmul(rows[k])
    return out


def test_a_datasets_observation_computed_in_blocks_from_its_fields_is_the_whole_at_once(tmp_path):
    # pdp train builds the observation block by block from the fields each task reads (the whole
    # dataset's float64 intermediates at once ran out of memory beside other jobs).
    from pdp.data import observations as O

    rng = np.random.default_rng(1)
    w = DatasetWriter(tmp_path / "d.zarr", META)
    for n in (5, 9, 3):
        ep = _episode(n, 0.0)
        ep.steps.update({k: v.astype(np.float32) for k, v in _rows(rng, n).items()})
        w.add(ep)
    ds = Dataset(tmp_path / "d.zarr")
    rows = ds.load()
    for task in O.TASKS:
        whole = O.observation(task, rows)
        assert whole.shape == (17, O.OBSERVATION_SIZE[task])
        for block in (4, 17, 1000):
            assert np.array_equal(O.dataset_observation(ds, task, block=block), whole), (task, block)
    assert np.array_equal(ds.load(["action"], 15, 99)["action"], rows["action"][15:])
    with pytest.raises(ValueError, match="unknown task"):
        O.dataset_observation(ds, "dance")


def test_character_frame_observations_ignore_where_the_character_stands_and_faces():
    from pdp.data import observations as O

    rows = _rows(np.random.default_rng(0))
    moved = _turned(rows, 0.9, np.array([2.0, -1.0, 0.0]))
    for task in ("track", "text"):
        a, b = O.observation(task, rows), O.observation(task, moved)
        assert a.shape == (4, O.OBSERVATION_SIZE[task])
        assert np.allclose(a, b, atol=1e-4), task
    # The text policy sees how high the body is above the floor (no reference tells it).
    lifted = _turned(rows, 0.0, np.array([0.0, 0.0, 0.1]))
    assert not np.allclose(O.observation("text", lifted), O.observation("text", rows), atol=1e-3)
    # The perturbation space is in world axes: turning changes it, moving on the ground does not.
    p = O.observation("push", rows)
    assert p.shape == (4, O.OBSERVATION_SIZE["push"]) and np.allclose(p[:, -1], rows["push_flag"])
    assert np.allclose(O.observation("push", _turned(rows, 0.0, np.array([2.0, -1.0, 0.0]))), p, atol=1e-5)
    assert not np.allclose(O.observation("push", moved), p, atol=1e-3)
    with pytest.raises(ValueError, match="unknown task"):
        O.observation("dance", rows)


def test_noisy_clean_rows_hold_the_experts_clean_action(tmp_path, tiny_expert):
    """Recompute the expert's action at each recorded (noisy) state: it is the recorded action."""
    import torch

    from pdp.data.collect import CollectConfig, collect
    from pdp.sim import terms as task
    from pdp.expert.checkpoint import load_expert

    collect([tiny_expert], tmp_path / "nc.zarr", CollectConfig(strategy="noisy-clean", noise=0.3, episodes=3,
            episode_seconds=0.5, recovery_fraction=0.0, num_envs=3, failure_margin_s=0.0), progress=False)
    rows = Dataset(tmp_path / "nc.zarr").load()
    model, cfg = load_expert(tiny_expert)
    ahead = [k - 1 for k in task.LOOKAHEAD]  # the stored look-ahead starts 1 step ahead
    obs = task.observation(rows["qpos"].astype(np.float64), rows["qvel"].astype(np.float64),
                           rows["body_pos"].astype(np.float64), rows["ref_qpos"][:, ahead].astype(np.float64),
                           rows["ref_body_pos"][:, ahead].astype(np.float64), rows["phase"].astype(np.float64))
    with torch.no_grad():
        a = model.act(torch.from_numpy(obs)).numpy()
    from pdp.character import load_model

    lo, hi = load_model().actuator_ctrlrange.T
    clean = np.clip(rows["ref_qpos"][:, 0, 7:] + cfg.action_scale * a, lo, hi)
    assert np.abs(clean - rows["action"]).max() < 2e-3  # float32 storage
    assert np.abs(rows["executed"] - rows["action"]).max() > 0.05  # and it executed something else


def test_collection_along_stitched_sequences_labels_each_row_with_the_clip_its_reference_stands_for(tmp_path):
    """A bridge's rows take the clip it leads into; a clip's rows their own."""
    from conftest import ROOT
    from pdp.data.collect import CollectConfig, collect
    from pdp.motion.library import MotionLibrary
    from pdp.motion.stitch import random_sequences, segment_clips
    from pdp.sim.reference import ReferenceTable

    expert = ROOT / "checkpoints" / "wip" / "universal.pt"
    # the nine standing clips named (the shipped tracker's own list may change between its sittings)
    cfg = CollectConfig(episodes=6, episode_seconds=3.0, recovery_fraction=0.0, num_envs=3, failure_margin_s=0.0,
                        sequences=2, sequence_seconds=8.0, sequence_seed=5,
                        clips=("walk", "run", "jump", "kick", "punch", "spin", "spinkick", "dance_a", "dance_b"))
    collect([expert], tmp_path / "s.zarr", cfg, progress=False)
    ds = Dataset(tmp_path / "s.zarr")
    d = ds.load(["ref_qpos", "clip"])
    clips = ds.meta["clips"]
    seqs = random_sequences(MotionLibrary.default(), clips, 2, seconds=8.0, seed=5)
    tables = [ReferenceTable.build(q, 1.0 / 30.0, horizon_s=3.0) for q in seqs]
    assert np.all(ds.episode_ends - ds.episode_starts <= 90)  # episodes of 3 s along 8 s sequences
    checked, bridged = 0, 0
    for row in range(ds.num_steps):
        # Find the row's reference frame: ref_qpos[0] is the frame one step ahead of the row's.
        for q, t in zip(seqs, tables):
            hit = np.flatnonzero(np.abs(t.qpos - d["ref_qpos"][row, 0]).max(axis=1) < 1e-5)
            if len(hit):
                frame = hit[0] - 1
                labels = segment_clips(q, len(t.qpos))
                assert clips[d["clip"][row]] == labels[frame]
                checked += 1
                bridged += any(s.bridge and s.start <= frame < s.end for s in q.segments)
                break
    assert checked > 10 and bridged > 0 and len(set(d["clip"].tolist())) >= 2  # rows in bridges checked too
    with pytest.raises(ValueError, match="sequences"):
        CollectConfig(sequences=-1)


def test_a_collection_of_some_of_an_experts_clips_runs_along_just_those(tmp_path):
    """``clips`` narrows an expert of several clips (the universal tracker): the dataset lists
    just those, every row is labelled with one of them, and its sequences stitch just those."""
    from conftest import ROOT
    from pdp.data.collect import CollectConfig, collect

    expert = ROOT / "checkpoints" / "wip" / "universal.pt"
    cfg = CollectConfig(episodes=4, episode_seconds=2.0, recovery_fraction=0.0, num_envs=2, sequences=2,
                        sequence_seconds=8.0, sequence_seed=5, clips=("kick", "walk"))
    collect([expert], tmp_path / "s.zarr", cfg, progress=False)
    ds = Dataset(tmp_path / "s.zarr")
    assert sorted(ds.meta["clips"]) == ["kick", "walk"]
    assert set(ds.meta["captions"]) == {"kick", "walk"} and ds.meta["config"]["clips"] == ["kick", "walk"]
    assert set(ds.load(["clip"])["clip"].tolist()) <= {0, 1} and ds.num_steps > 0
    with pytest.raises(ValueError, match="moonwalk: not a clip of the motion library"):
        collect([expert], tmp_path / "t.zarr", dataclasses.replace(cfg, clips=("walk", "moonwalk")), progress=False)
    walk = ROOT / "checkpoints" / "experts" / "walk.pt"  # a specialist: only its own clip
    with pytest.raises(ValueError, match="walk.pt tracks none of the clips asked for .*kick"):
        collect([walk], tmp_path / "u.zarr", dataclasses.replace(cfg, sequences=0, clips=("kick",)), progress=False)
    with pytest.raises(ValueError, match="no expert of .* tracks kick"):
        collect([walk], tmp_path / "u.zarr", dataclasses.replace(cfg, sequences=0, clips=("walk", "kick")),
                progress=False)
    # The universal tracker tracks any clip: one it was last trained without is collected too.
    run = dataclasses.replace(cfg, episodes=2, sequences=0, clips=("run",))
    collect([expert], tmp_path / "r.zarr", run, progress=False)
    assert Dataset(tmp_path / "r.zarr").meta["clips"] == ["run"]
    with pytest.raises(ValueError, match="tracks only walk here"):
        collect([expert], tmp_path / "v.zarr", dataclasses.replace(cfg, clips=("walk",)), progress=False)


def test_a_bridges_frames_stand_for_the_clip_it_leads_into():
    from pdp.motion.library import MotionLibrary
    from pdp.motion.stitch import segment_clips, stitch

    seq = stitch(MotionLibrary.default(), [("walk", 2.0), ("kick", 0.0), ("run", 2.0)])
    labels = segment_clips(seq, seq.num_frames + 3)
    for s in seq.segments:
        want = s.clip.split("->")[1] if s.bridge else s.clip
        assert set(labels[s.start:s.end]) == {want}
    assert labels[-3:] == [labels[seq.num_frames - 1]] * 3


def test_a_caption_lead_labels_the_walk_before_a_bridge_with_the_next_motion():
    """With a lead, the last half second of the run before its bridge into dance_a stands for
    dance_a (the prompt comes while running; the bridge leaves at its transition point); the
    walk before the kick and the kick before the run keep their own labels."""
    from pdp.motion.library import MotionLibrary
    from pdp.motion.stitch import segment_clips, stitch

    seq = stitch(MotionLibrary.default(), [("walk", 2.0), ("kick", 0.0), ("run", 2.0), ("dance_a", 2.0)])
    plain, led = segment_clips(seq, seq.num_frames), segment_clips(seq, seq.num_frames, lead_s=0.5)
    run, into_dance = [s for s in seq.segments if s.clip in ("run", "run->dance_a")]
    changed = [k for k in range(seq.num_frames) if plain[k] != led[k]]
    assert changed == list(range(into_dance.start - 15, into_dance.start)) and run.end == into_dance.start
    assert {led[k] for k in changed} == {"dance_a"} and {plain[k] for k in changed} == {"run"}


def test_drop_failed_keeps_no_row_of_an_episode_the_expert_lost(tmp_path):
    """Under an action noise the walk expert cannot stand (3.0), every episode loses the reference:
    by default each keeps its rows up to a second before the failure, with ``drop_failed`` none."""
    from conftest import ROOT
    from pdp.data.collect import CollectConfig, collect

    expert = ROOT / "checkpoints" / "experts" / "walk.pt"
    cfg = CollectConfig(noise=3.0, episodes=3, episode_seconds=3.0, recovery_fraction=0.0, num_envs=3, seed=1)
    kept = collect([expert], tmp_path / "a.zarr", cfg, progress=False)
    ds = Dataset(tmp_path / "a.zarr")
    lengths = ds.episode_ends - ds.episode_starts
    assert kept["episodes"] == 3 and 0 < lengths.max() < 90 - 30  # cut a second (30 steps) before the failure
    dropped = collect([expert], tmp_path / "b.zarr", dataclasses.replace(cfg, drop_failed=True), progress=False)
    assert dropped["episodes"] == 0 and Dataset(tmp_path / "b.zarr").num_steps == 0


def test_lead_labels_reach_back_from_a_change_between_cyclic_motions_only():
    from pdp.motion.stitch import lead_labels

    walk_spin = ["walk"] * 50 + ["spin"] * 10
    assert lead_labels(walk_spin, 15) == ["walk"] * 35 + ["spin"] * 25
    assert lead_labels(walk_spin, 0) == walk_spin
    for one_shot in (["kick"] * 40 + ["walk"] * 10, ["walk"] * 30 + ["kick"] * 10):
        assert lead_labels(one_shot, 15) == one_shot  # a kick's prompt lasts just the kick
    # A lead never reaches back past the change before it: the short run goes to the spin.
    assert lead_labels(["walk"] * 10 + ["run"] * 5 + ["spin"] * 20, 8) == ["walk"] * 2 + ["run"] * 8 + ["spin"] * 25


def test_balanced_clips_get_alike_recorded_time():
    """By start frames a 4.4 s spin gets several times a 0.8 s run's episodes; balanced, the start
    shares are in inverse proportion to an episode's mean length, so the expected steps match."""
    from pdp.data.collect import CollectConfig, balanced_weights
    from pdp.sim.reference import build_tables

    tables = build_tables(("run", "spin", "kick"), 1 / 30, 5.0)
    by_starts = np.array([t.num_starts for t in tables], dtype=float)
    w = balanced_weights(tables)
    steps = np.array([w[i] * t.max_steps[:t.num_starts].mean() for i, t in enumerate(tables)])
    assert np.allclose(steps, steps[0]) and np.isclose(w.sum(), 1.0)
    assert by_starts[1] / by_starts[0] > 4 and w[2] > w[0]  # the short one-shot kick gets the most starts
    with pytest.raises(ValueError, match="balance_clips"):
        CollectConfig(balance_clips=True, sequences=4)


def test_an_episode_of_an_expert_of_several_clips_is_labelled_with_its_own_clip(tmp_path):
    """The simulator restarts an env whose episode ran out on a clip it draws; the finished
    episode keeps the label of the clip it tracked (its rows'), not the next one's."""
    from conftest import ROOT
    from pdp.data.collect import CollectConfig, collect

    cfg = CollectConfig(episodes=10, episode_seconds=0.5, recovery_fraction=0.0, clips=("walk", "kick"),
                        balance_clips=True, num_envs=4, seed=3)
    collect([ROOT / "checkpoints" / "wip" / "universal.pt"], tmp_path / "u.zarr", cfg, progress=False)
    ds = Dataset(tmp_path / "u.zarr")
    rows = np.asarray(ds.group["clip"][:])
    assert ds.num_episodes == 10 and set(rows) == {0, 1}
    assert np.array_equal(np.asarray(ds.episode_clip), rows[ds.episode_starts])
    for s, e in zip(ds.episode_starts, ds.episode_ends):
        assert len(set(rows[s:e])) == 1


def test_transition_episodes_start_in_poses_of_the_clips_asked_for_under_the_anchor_asked_for(tmp_path, monkeypatch):
    """``entry_from`` names where transition episodes start (a crawl pose lies low, a walk's
    stands), and ``entry_anchor_s`` overrides the expert's own anchor in the collection's sim."""
    import pdp.data.collect as collect_module
    from conftest import ROOT
    from pdp.data.collect import CollectConfig, collect
    from pdp.expert.controller import ExpertController

    anchors = []

    class Sim(collect_module.TrackingSim):
        def __init__(self, tables, n, *, config, **kwargs):
            anchors.append(config.entry_anchor_s)
            super().__init__(tables, n, config=config, **kwargs)

    monkeypatch.setattr(collect_module, "TrackingSim", Sim)
    expert = ROOT / "checkpoints" / "wip" / "universal.pt"
    own = ExpertController(expert).tracking.entry_anchor_s
    heights = {}
    for source, anchor in (("crawl", None), ("walk", own + 0.5)):
        cfg = CollectConfig(episodes=4, episode_seconds=1.0, recovery_fraction=0.0, transition_fraction=1.0,
                            transition_seconds=1.0, clips=("walk", "kick"), entry_from=(source,),
                            entry_anchor_s=anchor, failure_margin_s=0.0, num_envs=4, seed=3)
        collect([expert], tmp_path / f"{source}.zarr", cfg, progress=False)
        ds = Dataset(tmp_path / f"{source}.zarr")
        heights[source] = np.asarray(ds.group["qpos"][:])[ds.episode_starts, 2]
        assert ds.num_episodes == 4
    assert heights["crawl"].max() < 0.5 < 0.8 < heights["walk"].min()
    assert anchors == [own, own + 0.5]  # the expert's own anchor, then the one asked for
    with pytest.raises(ValueError, match="entry_from: hop is not a clip"):
        collect([expert], tmp_path / "x.zarr", dataclasses.replace(cfg, entry_from=("hop",)), progress=False)
    with pytest.raises(ValueError, match="transition_fraction"):
        CollectConfig(entry_from=("walk",))


def test_a_collection_of_some_of_a_datasets_clips_appends_under_the_datasets_ids(tmp_path):
    """More data of the clips that need it goes into the same dataset: its rows take the
    dataset's clip ids, the meta lists what was appended, and a clip the dataset lacks is refused."""
    from conftest import ROOT
    from pdp.data.collect import CollectConfig, collect

    expert, out = ROOT / "checkpoints" / "wip" / "universal.pt", tmp_path / "d.zarr"
    cfg = CollectConfig(episodes=4, episode_seconds=0.5, recovery_fraction=0.0, clips=("walk", "kick"), num_envs=4,
                        seed=3)
    collect([expert], out, cfg, progress=False)
    collect([expert], out, dataclasses.replace(cfg, clips=("kick",), episodes=3), progress=False)
    ds = Dataset(out)
    assert ds.meta["clips"] == ["walk", "kick"] and ds.num_episodes == 7
    assert list(ds.episode_clip[4:]) == [1, 1, 1]
    assert set(np.asarray(ds.group["clip"][ds.episode_starts[4]:]).tolist()) == {1}
    assert [a["clips"] for a in ds.meta["appended"]] == [["kick"]]
    with pytest.raises(DatasetError, match="clips"):
        collect([expert], out, dataclasses.replace(cfg, clips=("walk", "run")), progress=False)
    branch = ROOT / "checkpoints" / "wip" / "universal_wkp.pt"  # another tracker's rows appended
    collect([branch], out, dataclasses.replace(cfg, clips=("kick",), episodes=2), progress=False)
    assert dataset_experts(Dataset(out).meta) == [str(expert), str(branch)]  # each labeller once, in order


def test_an_actor_acts_while_the_expert_labels_each_state_it_visits(tmp_path):
    """DAgger rows (``CollectConfig.actor``): the actor's actions are executed, the expert's
    clean action at each visited state is recorded, a text actor is prompted with a caption of
    the clip each row stands for, and each episode after the first batch restarts its history."""
    from conftest import ROOT
    from pdp.character import load_model
    from pdp.data.collect import CollectConfig, collect
    from pdp.expert.controller import ExpertController

    class Actor:  # the controller contract; its action says which clip's caption it was given
        clips, uses_prompt, tracks_any, action_scale = ["walk", "kick"], True, False, 0.5
        captions = {"walk": ["a person walks", "someone strolls"], "kick": ["a person kicks"]}

        def reset(self, n, seed=0):
            self.restarts, self.prompts = [], None

        def restart(self, i):
            self.restarts.append(i)

        def set_prompts(self, prompts):
            self.prompts = list(prompts)

        def act(self, rows):
            offset = np.array([0.02 if p == "a person kicks" else 0.01 if p in self.captions["walk"] else 0.5
                               for p in self.prompts])
            return rows["ref_qpos"][:, 0, 7:] + offset[:, None]

    expert, actor = ROOT / "checkpoints" / "wip" / "universal.pt", Actor()
    cfg = CollectConfig(noise=0.0, episodes=6, episode_seconds=0.5, recovery_fraction=0.0, transition_fraction=1.0,
                        entry_from=("walk",), clips=("walk", "kick"), failure_margin_s=0.0, num_envs=3, seed=4,
                        actor="fake.pt")
    collect([expert], tmp_path / "d.zarr", cfg, progress=False, actor=actor)
    ds = Dataset(tmp_path / "d.zarr")
    rows = {k: v.astype(np.float64) if v.dtype.kind == "f" else v for k, v in ds.load().items()}
    lo, hi = load_model().actuator_ctrlrange.T
    want = np.where(rows["clip"][:, None] == ds.meta["clips"].index("kick"), 0.02, 0.01)
    assert np.abs(rows["executed"] - np.clip(rows["ref_qpos"][:, 0, 7:] + want, lo, hi)).max() < 2e-3
    clean = np.clip(ExpertController(expert).act(rows), lo, hi)
    assert np.abs(rows["action"] - clean).max() < 2e-3  # the expert's action where the actor went
    assert np.abs(rows["action"] - rows["executed"]).max() > 0.05
    assert len(set(rows["clip"].tolist())) == 2 and set(actor.restarts) <= {0, 1, 2}
    assert len(actor.restarts) == 3 and ds.meta["config"]["actor"] == "fake.pt"  # episodes 4-6 restart an env
    with pytest.raises(ValueError, match="together"):
        collect([expert], tmp_path / "e.zarr", cfg, progress=False)
    with pytest.raises(ValueError, match="no caption of punch"):
        collect([expert], tmp_path / "f.zarr", dataclasses.replace(cfg, clips=("walk", "punch")), progress=False,
                actor=actor)
    with pytest.raises(ValueError, match="noisy-noisy"):
        CollectConfig(actor="fake.pt", strategy="noisy-noisy")

    class Still(Actor):  # holds the pose it first saw: a character on a clock slower than the reference's
        def act(self, rows):
            if self.pose is None:
                self.pose = rows["qpos"][:, 7:].copy()
            return self.pose

    gaps = {}
    for retime in (0.0, 0.2):
        still = Still()
        still.pose = None
        still_cfg = dataclasses.replace(cfg, transition_fraction=0.0, entry_from=(), clips=("walk",), episodes=3,
                                        retime_s=retime)
        collect([expert], tmp_path / f"r{retime}.zarr", still_cfg, progress=False, actor=still)
        r = Dataset(tmp_path / f"r{retime}.zarr").load()
        gaps[retime] = np.abs(r["ref_qpos"][:, 0, 7:] - r["qpos"][:, 7:]).mean()
    assert gaps[0.2] < 0.7 * gaps[0.0]  # retimed, the reference waits where the character is
    with pytest.raises(ValueError, match="retime_s"):
        CollectConfig(retime_s=0.2)
    drift = {}
    for anchored in (False, True):  # the walking reference leaves the still character behind, unless anchored
        still = Still()
        still.pose = None
        still_cfg = dataclasses.replace(cfg, transition_fraction=0.0, entry_from=(), clips=("walk",), episodes=3,
                                        episode_seconds=1.0, anchor_actor=anchored)
        collect([expert], tmp_path / f"a{anchored}.zarr", still_cfg, progress=False, actor=still)
        r = Dataset(tmp_path / f"a{anchored}.zarr").load()
        drift[anchored] = np.linalg.norm(r["ref_qpos"][:, 0, :2] - r["qpos"][:, :2], axis=1).max()
    assert drift[False] > 0.2 and drift[True] < 0.1  # one step of the reference's walk ahead at most
    with pytest.raises(ValueError, match="anchor_actor"):
        CollectConfig(anchor_actor=True)
