"""`pdp report` end to end on the tiny config (every table and the figure), and FPC on rollouts."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from conftest import ROOT
from pdp.eval.report import ReportError
from pdp.eval.runner import Trajectory, first_touchdowns, fpc, score
from pdp.eval.experts import failure_summary
from pdp.sim.reference import build_tables
from pdp.motion.library import MotionLibrary


def _traj(condition, *landings):
    return Trajectory(np.zeros((2, 15, 3)), np.zeros((2, 15, 3)), 30, condition=condition,
                      touchdowns=[(foot, x, y, 0.1 * i) for i, (foot, x, y) in enumerate(landings)])


def test_failures_are_placed_at_their_clip_time_wrapping_a_cyclic_clip():
    ref = np.zeros((60, 15, 3))
    lost = ref.copy()
    lost[20:, :, 0] = 1.0  # 1 m off from frame 20, the state after 21 steps (0.7 s)
    trajectories = [Trajectory(lost, ref, None, clip="spin", start_s=4.0, cycle_s=4.4),  # past the seam
                    Trajectory(lost, ref, None, clip="kick", start_s=0.5),  # one-shot: no wrap
                    Trajectory(ref, ref, None, clip="spin", start_s=1.0)]  # tracked to the end
    r = score(trajectories)
    assert r["success_rate"] == pytest.approx(1 / 3)
    assert r["survival_rate"] == 1.0  # the pelvis low where the reference's is as low: no fall
    standing = ref.copy()
    standing[:, 0, 2] = 0.9
    fallen = standing.copy()
    fallen[30:, 0, 2] = 0.2
    getup = standing.copy()  # a getup: the reference itself lies for the first 40 frames
    getup[:40, 0, 2] = 0.1
    stays_down = standing.copy()
    stays_down[:, 0, 2] = 0.1
    assert score([Trajectory(fallen, standing, None), Trajectory(standing, standing, None)])["survival_rate"] == 0.5
    assert score([Trajectory(getup, getup, None)])["survival_rate"] == 1.0
    assert score([Trajectory(stays_down, getup, None)])["survival_rate"] == 0.0  # down once the reference stood
    late = getup.copy()
    late[:44, 0, 2] = 0.1  # rising 4 frames behind the reference: no fall
    assert score([Trajectory(late, getup, None)])["survival_rate"] == 1.0
    from pdp.eval.metrics import fall_time

    assert fall_time(fallen[:, 0, 2], standing[:, 0, 2], 1 / 30) == pytest.approx(1.0)  # from frame 30 on
    assert fall_time(late[:, 0, 2], getup[:, 0, 2], 1 / 30) is None
    end = standing[:, 0, 2].copy()
    end[-3:] = 0.2  # down in the last frames: a fall, however short the rest of the episode
    assert fall_time(end, standing[:, 0, 2], 1 / 30) == pytest.approx(57 / 30)
    assert r["failure_clip_times_s"] == {"spin": [pytest.approx(0.3)], "kick": [pytest.approx(1.2)]}
    assert r["failure_start_times_s"] == {"spin": [4.0], "kick": [0.5]}
    assert r["failure_elapsed_s"] == {"spin": [pytest.approx(0.7)], "kick": [pytest.approx(0.7)]}
    assert failure_summary(r) == ("kick 1 (1.2 s; 1 within 1 s of starting at 0.5 s); "
                                  "spin 1 (0.3 s; 1 within 1 s of starting at 4.0 s)")
    many = {"failure_clip_times_s": {"spin": [0.1, 0.2, 0.3, 0.4, 0.5, 2.0]},
            "failure_start_times_s": {"spin": [3.0, 1.9, 0.0, 0.2, 4.1, 1.5]},
            "failure_elapsed_s": {"spin": [1.5, 2.7, 0.3, 0.2, 8.8, 0.5]}}
    assert failure_summary(many) == ("spin 6 (min, quartiles, max 0.1, 0.2, 0.3, 0.5, 2.0 s; "
                                     "3 within 1 s of starting at 0.0, 0.2, 1.5 s)")
    # Results written before the start times were kept still summarise.
    assert failure_summary({"failure_clip_times_s": {"spin": [0.1]}}) == "spin 1 (0.1 s)"
    assert failure_summary({"failure_clip_times_s": {}}) == ""
    # The reference wraps at the clip's own length, which is no whole number of control steps.
    table = build_tables(("spin",), 1.0 / 30.0, 0.5)[0]
    assert table.duration == MotionLibrary.default().get("spin").duration
    assert abs(table.num_starts * table.dt - table.duration) > 0.01


def test_fpc_of_rollouts_uses_the_first_left_landing_per_push_condition():
    truth_rollouts = [_traj((90.0, 0.15), ("right", 5.0, 5.0), ("left", 0.5, 0.2)),
                      _traj((90.0, 0.15), ("left", 0.7, 0.2)),
                      _traj((0.0, 0.15), ("left", 0.9, 0.1))]
    truth = first_touchdowns(truth_rollouts)
    assert set(truth) == {(90.0, 0.15), (0.0, 0.15)} and len(truth[(90.0, 0.15)]) == 2
    assert fpc(truth_rollouts, truth) == 0.0  # identical landings
    moved = [_traj((90.0, 0.15), ("left", 0.5, 0.3), ("left", 9.0, 9.0)),  # 10 cm from its nearest
             _traj((0.0, 0.15), ("left", 0.9, 0.1))]  # exact
    assert fpc(moved, truth) == pytest.approx(50.0)
    assert np.isnan(fpc([_traj(None, ("left", 0.0, 0.0))], truth))  # no id push: no FPC


def test_report_on_the_tiny_config_writes_every_table_and_the_figure(tmp_path):
    out, work = tmp_path / "results", tmp_path / "work"
    cmd = [sys.executable, "-m", "pdp.cli", "report", "--config", str(ROOT / "configs" / "report_tiny.toml"),
           "--out", str(out), "--work", str(work), "--quiet"]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=600, cwd=ROOT)
    assert r.returncode == 0, r.stdout + r.stderr
    page = (out / "README.md").read_text()
    for title in ("Sampling strategies", "Baselines on pushes", "Noise level and action horizon",
                  "Tracking: MLP vs PDP", "Text to motion: PDP vs MLP", "Foot placement", "## Datasets", "## Commands"):
        assert title in page, title
    for row in ("| noisy | clean |", "| C-VAE | 0.001 |", "| C-VAE | 1 |", "| MLP | – |", "| PDP | – |",
                "| 0.1 | 2 |", "| PDP | mirrored (held out): walk:mirrored |", "pdp train --dataset",
                "| someone throws a punch * | someone throws punches in front of them | punch |", "| 32, 1 + 1 |", "| 48, 1 + 1 |", "| prompted → judged |", "--transition-fraction 0.25"):
        assert row in page, row
    assert (out / "foot_contacts.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    results = json.loads((out / "results.json").read_text())
    assert len(results["datasets"]) == 7  # 3 strategies x 2 tasks, and the text data
    evals = list((work / "evals").glob("push-*-id.json"))
    assert evals and all(np.isfinite(json.loads(e.read_text())["fpc_mm"]) for e in evals)
    # A second run reuses every artifact: nothing is trained again; a text evaluation made
    # under an older protocol of the prompt evaluation is made again.
    policies = {p: p.stat().st_mtime for p in (work / "policies").glob("*.pt")}
    assert len(policies) == 14  # 11 for pushes and tracking, a larger tracking net, MLP and PDP for text
    older = sorted((work / "evals").glob("*-prompts.json"))[0]
    older.write_text(json.dumps({**json.loads(older.read_text()), "protocol": 1}))
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=600, cwd=ROOT)
    assert r.returncode == 0 and {p: p.stat().st_mtime for p in policies} == policies
    assert json.loads(older.read_text())["protocol"] == 2


def test_a_bad_config_is_one_clear_error(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text('title = "x"\ncolour = "red"\n')
    r = subprocess.run([sys.executable, "-m", "pdp.cli", "report", "--config", str(bad), "--out", str(tmp_path)],
                       capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert r.returncode != 0 and "colour" in r.stderr and "Traceback" not in r.stderr


def test_a_text_section_needs_its_experts_and_known_keys(tmp_path):
    from pdp.eval.report import ReportConfig

    bad = tmp_path / "t.toml"
    bad.write_text('[text]\nprompts = { "a person dances" = "dance_a" }\n')
    with pytest.raises(ReportError, match="experts"):
        ReportConfig.load(bad)
    bad.write_text('[experts]\ntext = ["w.pt"]\n[text]\nprompt = "x"\n')
    with pytest.raises(ReportError, match="prompt"):
        ReportConfig.load(bad)


def test_a_changed_config_recollects_and_retrains_instead_of_reusing_stale_artifacts(tmp_path):
    from pdp.data.dataset import Dataset
    from pdp.eval.report import Report, ReportConfig

    import shutil

    expert = tmp_path / "expert.pt"
    shutil.copy(ROOT / "checkpoints/experts/walk.pt", expert)

    def report(episodes: int, steps: int) -> Report:
        cfg = ReportConfig(work=str(tmp_path / "work"), experts={"track": [str(expert)]},
                           collect={"episodes": episodes, "episode_seconds": 0.5, "num_envs": 2},
                           train={"steps": steps, "emb": 16, "encoder_layers": 1, "decoder_layers": 1, "batch": 8,
                                  "threads": 1})
        return Report(cfg, tmp_path / "out")

    first = report(2, 2).policy("track")
    stamp = first.stat().st_mtime_ns
    assert report(2, 2).policy("track").stat().st_mtime_ns == stamp  # same settings: reused
    again = report(3, 2).policy("track")  # more episodes: new data, so a new policy
    assert Dataset(tmp_path / "work/data/track-noisy-clean-n0.1.zarr").num_episodes == 3
    assert again.stat().st_mtime_ns != stamp
    import torch

    stamp = again.stat().st_mtime_ns
    last = report(3, 4).policy("track")  # more steps: trained again
    assert last.stat().st_mtime_ns != stamp and torch.load(last, weights_only=True)["train"]["step"] == 4
    stamp = last.stat().st_mtime_ns
    assert report(3, 4).policy("track").stat().st_mtime_ns == stamp
    shutil.copy(ROOT / "checkpoints/experts/push.pt", expert)  # an expert retrained under the same name
    assert report(3, 4).policy("track").stat().st_mtime_ns != stamp  # its data collected again, then trained


def test_older_stamps_are_read_as_what_they_meant():
    import json

    from pdp.eval.report import _same_settings

    data = {"experts": ["walk.pt"], "episodes": 3}
    new_data = json.dumps({**data, "expert_files": {"walk.pt": "ab"}}, sort_keys=True)
    assert _same_settings("", new_data)  # an unstamped artifact is trusted once
    assert _same_settings(json.dumps(data, sort_keys=True), new_data)  # no digests yet: the files as they are
    assert not _same_settings(json.dumps({**data, "expert_files": {"walk.pt": "cd"}}), new_data)  # retrained
    assert not _same_settings(json.dumps({**data, "episodes": 4}), new_data)
    policy = {"task": "track", "action_horizon": 1, "dataset_settings": new_data}
    old_policy = {**policy, "action_horizon": None, "dataset_settings": json.dumps(data, sort_keys=True)}
    assert _same_settings(json.dumps(old_policy), json.dumps(policy, sort_keys=True))
    text = {**policy, "task": "text"}
    assert not _same_settings(json.dumps({**old_policy, "task": "text"}), json.dumps(text))  # it planned 12
    # Before the dropout option every policy trained with 0.1: so does a stamp without it.
    assert _same_settings(json.dumps(old_policy), json.dumps({**policy, "dropout": 0.1}, sort_keys=True))
    assert not _same_settings(json.dumps(old_policy), json.dumps({**policy, "dropout": 0.0}, sort_keys=True))
