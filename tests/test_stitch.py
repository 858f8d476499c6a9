"""Stitched references: bridges that join clips without a jump, labels on every frame, files that
round-trip, and clear errors for unknown clips and transitions the graph does not allow."""

import numpy as np
import pytest

from pdp.cli import main
from pdp.motion.clip import ClipError
from pdp.motion.io import load_npz
from pdp.motion.library import MotionLibrary
from pdp.motion.rotations import yaw
from pdp.motion.stitch import StitchConfig, allowed, frame_labels, random_sequence, stitch

LIB = MotionLibrary.default()


def _steps(seq):
    q = seq.qpos
    joint = np.abs(np.diff(q[:, 7:], axis=0)).max(axis=1)
    root = np.linalg.norm(np.diff(q[:, :3], axis=0), axis=1)
    turn = np.abs(np.angle(np.exp(1j * np.diff(yaw(q[:, 3:7])))))
    return joint, root, turn


def test_a_bridge_joins_its_clips_without_a_jump_at_either_end():
    seq = stitch(LIB, [("walk", 3.0), ("kick", 0.0), ("walk", 2.0), ("run", 3.0), ("dance_a", 2.0)])
    joint, root, turn = _steps(seq)
    bridges = [s for s in seq.segments if s.bridge]
    assert [s.clip for s in bridges] == ["walk->kick", "kick->walk", "walk->run", "run->dance_a"]
    for s in bridges:
        assert 0.3 * 30 <= s.end - s.start <= 1.0 * 30  # 0.3-1.0 s
        a, b = (LIB.get(c).resample(30.0) for c in s.clip.split("->"))
        own = max(np.abs(np.diff(c.joints, axis=0)).max() for c in (a, b))  # the clips' own fastest joint
        for step in (s.start - 1, s.end - 1):  # into the bridge's first frame, out of its last
            assert joint[step] <= 1.05 * own and root[step] < 0.15 and turn[step] < np.radians(10), (s, step)
    # Each clip plays its own motion between the bridges: the walk's first frames are the clip's.
    np.testing.assert_allclose(seq.qpos[:30], LIB.get("walk").sample_qpos(np.arange(30) / 30.0), atol=1e-9)


def test_every_frame_is_labelled_with_its_clip_and_the_captions_it_leads_into():
    seq = random_sequence(LIB, ["walk", "run", "kick", "punch", "dance_b"], StitchConfig(seconds=20.0), seed=4)
    labels = frame_labels(seq)
    assert len(labels) == seq.num_frames == 601  # 20 s at 30 fps
    assert [s.start for s in seq.segments] == [0] + [s.end for s in seq.segments[:-1]]  # no gap, no overlap
    for s in seq.segments:
        if s.bridge:
            assert s.captions == s.clip.split("->")[1]  # a bridge carries the captions of what it leads into
        else:
            assert s.captions == s.clip and s.clip in {"walk", "run", "kick", "punch", "dance_b"}
    clips = [s.clip for s in seq.segments if not s.bridge]
    assert len(clips) >= 4 and all(allowed(a, b) for a, b in zip(clips, clips[1:]))
    alone = random_sequence(LIB, ["walk"], StitchConfig(seconds=8.0))
    assert alone.duration == pytest.approx(8.0) and [s.clip for s in alone.segments] == ["walk"]
    assert random_sequence(LIB, ["walk", "run", "kick"], seed=4).qpos.tolist() == \
        random_sequence(LIB, ["walk", "run", "kick"], seed=4).qpos.tolist()  # a seed gives one sequence


def test_a_sequence_round_trips_through_npz_and_bvh(tmp_path):
    assert main(["stitch", "--clips", "walk", "punch", "dance_a", "--seconds", "12", "--seed", "1",
                 "--out", str(tmp_path / "seq.npz")]) == 0
    seq = load_npz(tmp_path / "seq.npz")
    assert seq.segments and seq.duration == pytest.approx(12.0)
    assert main(["export", str(tmp_path / "seq.npz"), "--format", "bvh", "--out", str(tmp_path / "seq.bvh")]) == 0
    from pdp.motion.bvh import load_bvh

    back = load_bvh(tmp_path / "seq.bvh")
    assert back.num_frames == seq.num_frames
    assert np.abs(back.body_pos - seq.body_pos).max() < 1e-3  # within 1 mm


def test_impossible_transitions_and_unknown_clips_are_one_clear_error(capsys, tmp_path):
    assert not allowed("walk", "getup_faceup") and allowed("getup_faceup", "walk")  # getups only start
    assert not allowed("crawl", "walk") and allowed("crawl", "crawl:mirrored")  # crawl stays on the floor
    assert not allowed("kick", "punch") and not allowed("walk", "walk")
    with pytest.raises(ClipError, match="no transition from kick to punch: one-shot clips go through a standing"):
        stitch(LIB, [("walk", 2.0), ("kick", 0.0), ("punch", 0.0)])
    out = str(tmp_path / "x.npz")
    assert main(["stitch", "--clips", "walk", "getup_faceup", "--plan", "--out", out]) == 2
    assert "getup_faceup only starts a sequence" in capsys.readouterr().err
    assert main(["stitch", "--clips", "walk", "moonwalk", "--out", out]) == 2
    assert "unknown clip 'moonwalk'" in capsys.readouterr().err
    assert main(["stitch", "--clips", "walk", "--seconds", "-1", "--out", out]) == 2
    assert "seconds must be positive" in capsys.readouterr().err


def test_an_expert_tracks_a_stitched_sequence_from_its_file(tmp_path):
    from conftest import ROOT

    from pdp.eval.experts import evaluate_expert

    path = tmp_path / "walks.npz"
    assert main(["stitch", "--clips", "walk", "walk:mirrored", "--plan", "--segment", "1", "1.5",
                 "--out", str(path)]) == 0
    r = evaluate_expert(ROOT / "checkpoints" / "experts" / "walk.pt", clips=[str(path)], episodes=4, seed=0)
    assert r["clips"] == [str(path)] and r["episodes"] == 4
    assert r["success_rate"] == 1.0 and r["mpjpe_mm"] < 60  # a walk, a bridge, a mirrored walk: the walk expert follows


def test_failures_count_at_the_transition_they_follow_or_in_the_clip():
    from pdp.eval.stitched import failure_place, transitions

    seq = stitch(LIB, [("walk", 2.0), ("kick", 0.0), ("walk", 3.0)])
    walk, bridge, kick = seq.segments[:3]
    assert transitions(seq) == ["walk -> kick", "kick -> walk"]
    assert failure_place(seq, 5) == "walk"  # inside the first walk
    assert failure_place(seq, bridge.start + 2) == "walk -> kick"  # in the bridge
    assert failure_place(seq, kick.start + 10) == "walk -> kick"  # 0.33 s into the kick: entered badly
    later = kick.start + 33  # 1.1 s into the kick: the kick's own
    assert later < kick.end and failure_place(seq, later) == "kick"


def test_a_transition_counts_as_reached_only_by_the_episodes_still_tracking_at_its_bridge():
    from pdp.eval.stitched import times_reached, transitions_reached

    seq = stitch(LIB, [("walk", 2.0), ("kick", 0.0), ("walk", 3.0)])
    first, second = [s for s in seq.segments if s.bridge]
    assert transitions_reached(seq, None) == ["walk -> kick", "kick -> walk"]  # tracked to the end
    assert transitions_reached(seq, first.start - 1) == []  # lost in the first walk: got to neither
    assert transitions_reached(seq, first.start + 3) == ["walk -> kick"]
    assert transitions_reached(seq, second.start) == ["walk -> kick", "kick -> walk"]
    old = {"transitions": {"walk -> kick": 5}}  # a JSON written before the reached counts
    assert times_reached(old, "walk -> kick") == 5
    assert times_reached({**old, "transitions_reached": {"walk -> kick": 2}}, "walk -> kick") == 2


def test_eval_expert_stitched_counts_each_transition_and_writes_its_json(tmp_path, capsys):
    import json

    from conftest import ROOT

    out = tmp_path / "st.json"
    assert main(["eval-expert", str(ROOT / "checkpoints" / "experts" / "walk.pt"), "--stitched", "3", "--seconds",
                 "6", "--clips", "walk", "walk:mirrored", "--seed", "2", "--json", str(out)]) == 0
    r = json.loads(out.read_text())
    assert r["episodes"] == 3 and r["stitched"] == 3 and 0.0 <= r["success_rate"] <= 1.0  # walks and mirrored walks
    assert set(r["transitions"]) <= {"walk -> walk:mirrored", "walk:mirrored -> walk"} and r["transitions"]
    failed = sum(r["failures_per_transition"].values()) + sum(r["failures_per_clip"].values())
    assert failed == round(3 * (1 - r["success_rate"])) and "3 stitched sequences of 6 s" in capsys.readouterr().out
    for t, n in r["transitions_reached"].items():  # got there at most as often as it came up, and failed no more
        assert r["failures_per_transition"].get(t, 0) <= n <= r["transitions"][t]


def test_a_bridge_from_a_run_into_a_standing_kick_slows_down_no_faster_than_a_person_does():
    from pdp.motion.stitch import BRIDGE_ACCELERATION, BRIDGE_S, bridge_seconds

    run = LIB.get("run")
    seq = stitch(LIB, [("run", 2.0), ("kick", 0.0)])  # run from t = 0: a sequence frame is the run's time
    b = next(s for s in seq.segments if s.bridge)
    seconds = (b.end - b.start + 1) / seq.fps
    # As long as slowing from the run's speed at BRIDGE_ACCELERATION takes (0.43 s asked for 7 m/s^2).
    exit_speed = np.linalg.norm(run.sample_qvel((b.start - 1) / 30.0)[:2])
    assert exit_speed > 2.5 and 0.8 < seconds <= BRIDGE_S[1]  # the pose cost alone gives 0.43 s
    assert bridge_seconds(0.1) == pytest.approx(0.35) and bridge_seconds(0.1, 1.5) == pytest.approx(1.5 / BRIDGE_ACCELERATION)
    assert bridge_seconds(0.1, 0.0, -6.0) == pytest.approx(1.0)


def test_a_bridge_plays_both_clips_and_keeps_the_standing_foot_where_it_is():
    """The cross-fade: the bridge starts as the first clip going on and ends as the next one
    arriving, and a foot on the floor does not slide (a blend of two clips' steps would)."""
    from pdp.character import BODY_NAMES
    from pdp.motion.kinematics import ForwardKinematics
    from pdp.motion.stitch import FOOT_CONTACT_M

    import pdp.motion.stitch as st

    plan = [("walk", 3.0), ("run", 2.0), ("dance_a", 2.0)]
    fk = ForwardKinematics()
    feet = [BODY_NAMES.index("left_ankle"), BODY_NAMES.index("right_ankle")]

    def slide(seq) -> float:
        """Mean speed (m/s) of the lower foot over the bridges' frames where it stands."""
        speeds = []
        for s in (x for x in seq.segments if x.bridge):
            q = seq.qpos[s.start - 1:s.end]
            heights, xy = fk.foot_heights(q), fk.body_pos(q)[:, feet, :2]
            for i in range(1, len(q)):
                f = int(np.argmin(heights[i]))
                if heights[i, f] < FOOT_CONTACT_M and heights[i - 1, f] < FOOT_CONTACT_M:
                    speeds.append(30.0 * np.linalg.norm(xy[i, f] - xy[i - 1, f]))
        assert len(speeds) > 5  # the walk and run put a foot down within their bridges
        return float(np.mean(speeds))

    seq = stitch(LIB, plan)
    planted = slide(seq)
    real = st.plant_feet
    try:
        st.plant_feet = lambda q: q
        unplanted = slide(stitch(LIB, plan))
    finally:
        st.plant_feet = real
    assert planted < 0.6 * unplanted, (planted, unplanted)  # spread over 0.3 s: roughly halved (1.5 -> 0.8 m/s here)
    # Its first frame is the first clip one frame on, its last the next clip's entry.
    first = next(x for x in seq.segments if x.bridge)
    ahead = LIB.get("walk").sample_qpos(np.array([first.start / 30.0]))[0]
    np.testing.assert_allclose(seq.qpos[first.start, 7:], ahead[7:], atol=0.05)


def test_a_clip_file_takes_variants_and_is_entered_at_its_start_in_a_sequence(tmp_path):
    from pdp.motion.clip import MotionClip
    from pdp.motion.io import save_npz
    from pdp.motion.stitch import ENTRY_WINDOW_S, random_sequences
    from pdp.sim.reference import library_clip, reference_library

    q = LIB.get("walk").sample_qpos(np.arange(0.0, 3.0, 1.0 / 30.0))  # a 3 s capture, not a loop
    path = str(save_npz(MotionClip(name="capture", fps=30.0, root_pos=q[:, :3], root_quat=q[:, 3:7], joints=q[:, 7:]),
                        tmp_path / "capture.npz"))
    mirrored = library_clip(f"{path}:mirrored")
    assert np.allclose(mirrored.qpos, library_clip(path).mirrored().qpos)
    names = ["run", "spin", path, f"{path}:mirrored"]
    lib = reference_library(names)
    entries = []
    for seq in random_sequences(lib, names, 12, seconds=20.0, seed=4):
        for s in seq.segments:
            if s.clip.startswith(path) and not s.bridge and s.start > 0:
                clip = lib.get(s.clip)  # where the file's frames were entered: the pose it starts from
                first = seq.qpos[s.start, 7:]
                t = np.arange(0.0, clip.duration, 1.0 / 30.0)
                entries.append(t[np.argmin(np.abs(clip.sample_qpos(t)[:, 7:] - first).sum(axis=1))])
    assert entries and max(entries) <= ENTRY_WINDOW_S + 1e-6


def test_bridge_anchoring_keeps_the_reference_pelvis_under_the_character_through_a_bridge_and_after():
    from pdp.character import CONTROL_DT
    from pdp.sim.reference import ReferenceTable
    from pdp.sim.tracking import TrackingConfig, TrackingSim, anchored_frames

    seq = stitch(LIB, [("walk", 2.0), ("kick", 0.0), ("walk", 3.0)])
    table = ReferenceTable.build(seq, CONTROL_DT, horizon_s=10.0)
    first = next(s for s in seq.segments if s.bridge)
    in_bridges = np.zeros(len(table.qpos), dtype=bool)
    for s in seq.segments:
        in_bridges[s.start:s.end] = s.bridge
    assert np.array_equal(table.bridge, in_bridges) and table.bridge.any()  # every bridge frame, nothing else
    assert not ReferenceTable.build(LIB.get("walk"), CONTROL_DT, horizon_s=2.0).bridge.any()
    after = anchored_frames(table, 0.2)
    assert not anchored_frames(table, None).any() and np.array_equal(anchored_frames(table, 0.0), table.bridge)
    assert after[first.end:first.end + 6].all() and not after[first.end + 6] and not after[first.start - 1]
    gaps = {}
    for anchor in (None, 0.2):
        sim = TrackingSim([table], 1, config=TrackingConfig(bridge_anchor_s=anchor, terminate_distance=9.0),
                          threads=1, seed=0)
        sim.reset(np.ones(1, dtype=bool), clip=np.zeros(1, dtype=int), start=np.array([first.start - 10]))
        gap = []
        for _ in range(first.end - first.start + 30):
            ref = sim.reference("qpos", 1)[:, 7:]
            sim.step(ref)  # PD targets on the joints alone: the pelvis drifts off the reference's path
            gap.append(np.linalg.norm(sim.envs[0].data.qpos[:2] - sim.reference("qpos")[0, :2]))
        gaps[anchor] = np.array(gap)
    anchored = slice(9, 9 + first.end - first.start + 6)  # step k ends on frame start + k + 1: the bridge and 0.2 s
    assert gaps[0.2][anchored].max() < 1e-9 and gaps[None][anchored].max() > 0.02
    assert gaps[0.2][-1] > 1e-4  # then the reference goes its own way from where it got to
    with pytest.raises(ValueError, match="bridge_anchor_s"):
        TrackingConfig(bridge_anchor_s=-0.1)
