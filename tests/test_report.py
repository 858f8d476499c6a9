"""`pdp report` end to end on the tiny config (every table and the figure), and FPC on rollouts."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from conftest import ROOT
from pdp.eval.report import ReportError
from pdp.eval.prompts import PROTOCOL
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
    evals = list((work / "evals").glob("push-*-id-*.json"))
    assert evals and all(np.isfinite(json.loads(e.read_text())["fpc_mm"]) for e in evals)
    # A second run reuses every artifact: nothing is trained again; a text evaluation whose
    # stamp says it was made under an older protocol of the prompt evaluation is made again.
    policies = {p: p.stat().st_mtime for p in (work / "policies").glob("*.pt")}
    assert len(policies) == 14  # 11 for pushes and tracking, a larger tracking net, MLP and PDP for text
    older = sorted((work / "evals").glob("*-prompts-*.json"))[0]
    for f in (older, older.with_suffix(".done")):
        f.write_text(json.dumps({**json.loads(f.read_text()), "protocol": 1}))
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=600, cwd=ROOT)
    assert r.returncode == 0 and {p: p.stat().st_mtime for p in policies} == policies
    assert json.loads(older.read_text())["protocol"] == PROTOCOL
    assert json.loads((out / "results.json").read_text())["config"]["collect"] == {
        "episodes": 4, "episode_seconds": 2.0, "num_envs": 4, "recovery_fraction": 0.25}  # as the TOML sets it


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
    assert Dataset(report(3, 2).dataset("track", "noisy-clean")).num_episodes == 3
    assert again.stat().st_mtime_ns != stamp
    import torch

    stamp = again.stat().st_mtime_ns
    last = report(3, 4).policy("track")  # more steps: trained again
    assert last.stat().st_mtime_ns != stamp and torch.load(last, weights_only=True)["train"]["step"] == 4
    stamp = last.stat().st_mtime_ns
    assert report(3, 4).policy("track").stat().st_mtime_ns == stamp
    shutil.copy(ROOT / "checkpoints/experts/push.pt", expert)  # an expert retrained under the same name
    assert report(3, 4).policy("track").stat().st_mtime_ns != stamp  # its data collected again, then trained


def test_table_renderers_write_the_exact_rows_of_known_results():
    from pdp.eval import report_tables as t

    track = {"success_rate": 0.875, "g_mpjpe_mm": 78.84, "mpjpe_mm": 23.8, "vel_mm": 9.411, "acc_mm": 7.96}
    assert t.strategy_row("noisy-clean", track, {"survival_rate": 0.9, "fpc_mm": 45.66}) == \
        "| noisy | clean | 87.5 | 78.8 | 23.8 | 9.41 | 7.96 | 90.0 | 45.7 |"
    assert t.strategy_row("clean-clean", {**track, "mpjpe_mm": float("nan")}, {}) == \
        "| clean | clean | 87.5 | 78.8 | – | 9.41 | 7.96 | – | – |"  # no push experts, no finite error
    assert t.baselines_table([("C-VAE", "0.001", {"survival_rate": 0.85, "fpc_mm": 57.24, "coverage_mm": 207.25},
                               {"survival_rate": 1.0}),
                              ("MLP", "–", {"survival_rate": 0.875}, {"survival_rate": 0.925})]) == (
        "| Method | Beta | Success ID (%) ↑ | Success OOD (%) ↑ | FPC (mm) ↓ | Coverage (mm) ↓ |\n"
        "|---|---|---|---|---|---|\n"
        "| C-VAE | 0.001 | 85.0 | 100.0 | 57.2 | 207.2 |\n| MLP | – | 87.5 | 92.5 | – | – |")
    assert t.ablation_table([("0.1", "4", {"survival_rate": 0.5, "fpc_mm": 117.6}, {"survival_rate": 0.25})]).split(
        "\n")[0::2] == ["| Noise level | Horizon | Success ID (%) ↑ | Success OOD (%) ↑ | FPC (mm) ↓ | Coverage (mm) ↓ |",
                        "| 0.1 | 4 | 50.0 | 25.0 | 117.6 | – |"]
    lost = {"success_rate": 0.0, "g_mpjpe_mm": None, "mpjpe_mm": None, "vel_mm": None, "acc_mm": None}
    assert t.tracking_table([("PDP", "mirrored (held out)", ["walk:mirrored"], lost)]).split("\n")[2] == \
        "| PDP | mirrored (held out): walk:mirrored | 0.0 | – | – | – | – |"
    bench = {"parameters": 110_000, "samples_per_s": 3556.2, "final_loss": 0.48181, "ms_per_action": 5.0}
    assert t.network_row((48, 1, 1), bench, {"success_rate": 0.5, "mpjpe_mm": 23.84, "g_mpjpe_mm": 78.8}) == \
        "| 48, 1 + 1 | 0.11 M | 3,556 | 0.4818 | 5.00 | 50.0 | 23.8 | 78.8 |"
    mlp = {"success_rate": 0.25, "prompts": {"a person walks": {"success_rate": 0.5, "fall_rate": 0.5}}}
    pdp = {"success_rate": 0.75, "confusion": {"walk": {"walk": 2}, "kick": {"kick": 3, "walk": 1}},
           "prompts": {"a person walks": {"clip": "walk", "success_rate": 1.0, "fall_rate": 0.0, "judged": {"walk": 2},
                                          "taken_as": "a person is walking"},
                       "someone kicks": {"clip": "kick", "success_rate": 0.5, "fall_rate": 0.5,
                                         "judged": {"walk": 1, "kick": 3}}}}
    page = t.text_to_motion_table(mlp, pdp, episodes=2, seconds=2.0,
                                  captions={"walk": ["a person is walking"], "kick": ["someone kicks"]}).split("\n")
    assert page[0].startswith("2 episodes of 2 s per prompt")
    assert page[4:7] == ["| a person walks * | a person is walking | walk | 50.0 | 50.0 | 100.0 | 0.0 | walk 2 |",
                         "| someone kicks | = | kick | – | – | 50.0 | 50.0 | kick 3, walk 1 |",
                         "| **all** | | | 25.0 | 50.0 | 75.0 | 25.0 | |"]
    assert page[-4:] == ["| prompted → judged | kick | walk |", "|---|---|---|", "| walk | 0 | 2 |",
                         "| kick | 3 | 1 |"]
    assert t.datasets_table({"a.zarr": {"rows": 20000, "episodes": 150, "strategy": "noisy-clean", "noise": 0.1}}) \
        .split("\n")[2] == "| a.zarr | 20,000 | 150 | noisy-clean | 0.1 |"


def test_the_figure_draws_hand_made_landings(tmp_path):
    from pdp.eval.report_figure import foot_contacts_figure

    truth = {(90.0, 0.15): np.array([[0.5, 0.2], [0.6, 0.1]]), (0.0, 0.3): np.array([[0.1, 0.0]])}
    md = foot_contacts_figure(truth, [("PDP", {"90/0.15": [[0.5, 0.3]]}), ("MLP", {})], tmp_path / "f.png")
    assert md == "![Left-foot landings after a 15 % push](f.png)"
    assert (tmp_path / "f.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_an_artifact_key_changes_exactly_when_a_setting_does(tmp_path):
    import dataclasses

    from pdp.eval.report import ReportConfig
    from pdp.eval.report_cache import settings_key

    data = {"experts": ["walk.pt"], "expert_files": {"walk.pt": "ab"}, "episodes": 3, "noise": 0.1}
    assert settings_key(data) == settings_key(dict(reversed(data.items())))  # the same settings, in any order
    assert settings_key({**data, "episodes": 4}) != settings_key(data)
    assert settings_key({**data, "expert_files": {"walk.pt": "cd"}}) != settings_key(data)  # an expert retrained

    def key(**collect) -> str:
        c = ReportConfig(collect=collect).collect_config("track", "noisy-clean")
        return settings_key(dataclasses.asdict(c))

    assert key() == key(episodes=100)  # CollectConfig's default, written out or not: the same dataset
    assert key(episodes=101) != key() and key(noise=0.2) != key()


def test_the_cache_reuses_an_artifact_remakes_a_changed_one_and_continues_a_stopped_one(tmp_path):
    import json

    from pdp.eval.report_cache import ArtifactCache

    cache, made = ArtifactCache(tmp_path), []

    def make(path):
        made.append(path.exists())
        path.write_text("partial" if len(made) == 3 else "done")
        if len(made) == 3:
            raise KeyboardInterrupt("stopped")

    a = cache.fetch("policies", "p", {"steps": 2}, ".pt", make)
    assert cache.fetch("policies", "p", {"steps": 2}, ".pt", make) == a and made == [False]  # reused
    b = cache.fetch("policies", "p", {"steps": 4}, ".pt", make)  # a changed setting: another artifact
    assert b != a and made == [False, False] and a.exists()
    with pytest.raises(KeyboardInterrupt):
        cache.fetch("policies", "p", {"steps": 8}, ".pt", make)
    c = cache.fetch("policies", "p", {"steps": 8}, ".pt", make)  # the stopped one is made again where it stopped
    assert made == [False, False, False, True] and c.read_text() == "done"
    assert json.loads(c.with_suffix(".done").read_text()) == {"steps": 8}
    c.with_suffix(".done").write_text(json.dumps({"steps": 7}))  # a stamp of other settings is not trusted
    cache.fetch("policies", "p", {"steps": 8}, ".pt", make)
    assert len(made) == 5
    assert cache.fetch_json("evals", "e", {"n": 1}, lambda: {"success_rate": 0.5}) == {"success_rate": 0.5}
    assert cache.fetch_json("evals", "e", {"n": 1}, lambda: pytest.fail("made again")) == {"success_rate": 0.5}


def test_a_bad_key_or_value_names_the_file_section_and_key(tmp_path):
    from pdp.eval.report import ReportConfig

    bad = tmp_path / "bad.toml"
    for toml, words in [('[collect]\nepisode = 3\n', ("[collect]", "'episode'", "episodes")),
                        ('[experts]\ntext = ["w.pt"]\n[text]\nprompts = "p.txt"\n[text.collect]\ntransition = 0.2\n',
                         ("[text.collect]", "'transition'")),
                        ('[experts]\nwalk = ["w.pt"]\n', ("[experts]", "'walk'")),
                        ('[eval]\nepisodes = 0\n', ("[eval] episodes must be >= 1, got 0",)),
                        ('[train]\nsteps = "many"\n', ("[train] steps must be an integer, got 'many'",)),
                        ('[tables]\nstrategies = ["noisy-clean", "clean"]\n', ("[tables] strategies", "'clean'")),
                        ('[collect]\nrecovery_fraction = 1.5\n', ("[collect] recovery_fraction", "1.5")),
                        ('[collect]\nclips = ["walk", "moonwalk"]\n', ("[collect] clips: moonwalk", "pdp clips")),
                        ('[experts]\ntext = ["w.pt"]\n[text]\nprompts = "p.txt"\n[text.collect]\n'
                         'transition_fraction = 0.3\nentry_from = ["tango"]\n', ("[text.collect] entry_from: tango",))]:
        bad.write_text(toml)
        with pytest.raises(ReportError) as e:
            ReportConfig.load(bad)
        assert str(e.value).startswith(f"{bad}: ") and all(w in str(e.value) for w in words), (toml, str(e.value))


def test_the_config_sections_are_typed_frozen_and_cover_the_configs_they_feed():
    import dataclasses

    from pdp.data.collect import CollectConfig
    from pdp.eval.report import ReportConfig
    from pdp.eval.report_config import CollectSection, TrainSection
    from pdp.policy.train import TrainConfig

    for shipped in (ROOT / "configs").glob("report_*.toml"):  # every config the README names loads
        ReportConfig.load(shipped)
    text_only = ReportConfig.load(ROOT / "configs" / "report_text.toml")
    assert text_only.collect_config("text", "noisy-clean").clips[-1] == "crawl" and not text_only.tables.strategies
    cfg = ReportConfig.load(ROOT / "configs" / "report_reduced.toml")
    assert cfg.tables.network_sizes == ((128, 2, 2), (256, 2, 4)) and cfg.tables.baseline_betas[0] == 1e-4
    text = cfg.collect_config("text", "noisy-clean")
    assert (text.episodes, text.transition_fraction, text.num_envs, text.noise) == (1500, 0.4, 32, 0.1)
    # a universal tracker's clips: [text.collect] clips reaches the text data's CollectConfig alone
    narrowed = ReportConfig(experts={"text": ["u.pt"]},
                            text={"prompts": "p.txt", "collect": {"clips": ["walk", "crawl"]}})
    assert narrowed.collect_config("text", "noisy-clean").clips == ("walk", "crawl")
    assert narrowed.collect_config("push", "noisy-clean").clips == ()
    assert cfg.train_config("text", "mlp").steps == 10000 and cfg.train_config("push", "mlp").steps == 3000
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.eval.episodes = 3
    assert ReportConfig(collect={"noise": 0}).collect.noise == 0.0  # a TOML integer for a float setting
    # Every CollectConfig / TrainConfig field a report does not set per artifact is a [collect] / [train] key.
    # (a report collects from the experts alone: no actor, nor its retime or anchor.)
    assert {f.name for f in dataclasses.fields(CollectSection)} == \
        {f.name for f in dataclasses.fields(CollectConfig)} - {"strategy", "seed", "actor", "retime_s", "anchor_actor"}
    # (init warm-starts one run from another policy: a report trains each of its policies afresh;
    # text_dropout is for a guided text policy, and a report samples without guidance)
    assert {f.name for f in dataclasses.fields(TrainSection)} == \
        {f.name for f in dataclasses.fields(TrainConfig)} - {"dataset", "out", "policy", "task", "seed", "init",
                                                            "text_dropout"}


def test_the_commands_are_the_cli_calls_with_the_settings_off_their_defaults():
    from pdp.eval.report_commands import train_command
    from pdp.policy.train import TrainConfig

    cfg = TrainConfig(dataset="d.zarr", out="p.pt", policy="cvae", task="push", steps=20, checkpoint_every_s=600.0)
    assert train_command(cfg) == ("pdp train --dataset d.zarr --policy cvae --task push --steps 20 "
                                  "--checkpoint-every 600 --beta 0.001 --seed 0 --out p.pt")



def test_a_collect_command_gives_back_its_config_through_the_cli():
    """Every setting `pdp collect` has a flag for is written (lists, switches and all), so the
    README's command collects what the report did; a setting without a flag is named."""
    import dataclasses
    import shlex

    from pdp.cli import build_parser, collect_config
    from pdp.data.collect import CollectConfig
    from pdp.eval.report_commands import collect_command

    cfg = CollectConfig(strategy="clean-clean", noise=0.2, episodes=40, episode_seconds=3.0, recovery_fraction=0.1,
                        transition_fraction=0.5, transition_seconds=2.0, entry_from=("walk", "run"),
                        entry_anchor_s=2.0, sequences=0, caption_lead_s=0.5, clips=("walk", "run", "kick"),
                        drop_failed=True, balance_clips=True, actor="text.pt", retime_s=0.25, num_envs=8, seed=9)
    line = collect_command(["e.pt"], cfg, "d.zarr")
    args = build_parser().parse_args(shlex.split(line)[1:])
    assert collect_config(args) == cfg and args.experts == ["e.pt"] and args.out == "d.zarr"
    seq = dataclasses.replace(cfg, balance_clips=False, sequences=30, sequence_seconds=8.0, sequence_seed=4)
    assert collect_config(build_parser().parse_args(shlex.split(collect_command(["e.pt"], seq, "d.zarr"))[1:])) == seq
    odd = collect_command(["e.pt"], dataclasses.replace(cfg, recovery_offset_m=0.3), "d.zarr")
    assert "# with recovery_offset_m 0.3 (no pdp collect flag" in odd


def test_a_finished_push_policy_is_taken_only_with_the_data_it_learnt_from(tmp_path, monkeypatch):
    import dataclasses

    from pdp.eval.report import Report, ReportConfig

    monkeypatch.chdir(ROOT)  # the config's paths are the repository's
    cfg = ReportConfig.load(ROOT / "configs" / "report_push.toml")
    report = Report(dataclasses.replace(cfg, work=str(tmp_path / "work")), tmp_path / "out")
    collected = []
    monkeypatch.setattr(report, "dataset", lambda *a, **k: collected.append(a))  # no 2,400 episodes here
    assert str(report.push_checkpoint()) == "checkpoints/push.pt" and collected == [("push", "noisy-clean")]
    # Another collection (fewer episodes, another seed, another expert) is not the data it learnt from.
    for change, words in [({"collect": dataclasses.replace(cfg.collect, episodes=40)}, ("episodes 2400", "40")),
                          ({"seed": 0}, ("seed 11", "(the report's 0)")),
                          ({"experts": {"push": ["checkpoints/experts/walk.pt"]}}, ("experts",))]:
        other = Report(dataclasses.replace(cfg, work=str(tmp_path / "work"), **change), tmp_path / "out")
        with pytest.raises(ReportError) as e:
            other.push_checkpoint()
        assert str(e.value).startswith("[tables] push_policy: checkpoints/push.pt was trained on other data") \
            and all(w in str(e.value) for w in words), str(e.value)
    # Not a push policy: the text checkpoint, or not a checkpoint at all.
    for path, words in [("checkpoints/text.pt", ("not a push policy", "task 'text'")),
                        (str(tmp_path / "missing.pt"), ("missing.pt",))]:
        tables = dataclasses.replace(cfg.tables, push_policy=path)
        with pytest.raises(ReportError) as e:
            Report(dataclasses.replace(cfg, tables=tables, work=str(tmp_path / "work")), tmp_path / "out").push_checkpoint()
        assert all(w in str(e.value) for w in words), str(e.value)


def test_the_shipped_push_policy_is_a_row_and_a_panel_beside_the_reports_own(tmp_path, monkeypatch):
    import dataclasses
    from pathlib import Path

    from pdp.eval import report_figure
    from pdp.eval.report import Report, ReportConfig

    monkeypatch.chdir(ROOT)
    cfg = ReportConfig.load(ROOT / "configs" / "report_push.toml")
    cfg = dataclasses.replace(cfg, tables=dataclasses.replace(cfg.tables, train_pdp=True))
    report = Report(dataclasses.replace(cfg, work=str(tmp_path / "work")), tmp_path / "out")
    monkeypatch.setattr(report, "dataset", lambda *a, **k: None)
    trained = []
    monkeypatch.setattr(report, "policy", lambda task, kind="diffusion", **kw: trained.append(kind) or Path(f"runs/{task}-{kind}-{kw.get('beta')}.pt"))
    fpc_of = {"push-cvae-0.001": 60.0, "push-mlp-None": 110.0, "push-diffusion-None": 50.0, "push": 40.0}
    noisy = []  # (checkpoint, pushes, action noise) of every evaluation

    def evaluation(ckpt, pushes=None, fpc=False, action_noise=0.0, **kw):
        noisy.append((str(ckpt), pushes, action_noise))
        return {"survival_rate": 1.0, "fpc_mm": 70.0 if action_noise else fpc_of[ckpt.stem],
                "left_touchdowns": {"0/0.15": [[0.1, 0.2]]}}

    monkeypatch.setattr(report, "evaluation", evaluation)
    # Two truth landings for the push: one where every policy lands, one a step (1 m) on that
    # none reaches, so each row's coverage is 500 mm, from the landings its evaluation stores.
    monkeypatch.setattr(report, "truth", lambda: {(0.0, 0.15): np.array([[0.1, 0.2], [1.1, 0.2]])})
    table = report.baselines()
    rows = [r for r in table.splitlines() if r.startswith("| ") and "Method" not in r]
    assert [r.split(" | ")[0] for r in rows] == ["| C-VAE", "| MLP", "| PDP", "| PDP, checkpoints/push.pt",
                                                 "| Reference: push expert push.pt + noise 0.1 (the truth's process, "
                                                 "the policies' seed)"]
    assert rows[-2].rstrip(" |").endswith("40.0 | 500.0") and rows[2].rstrip(" |").endswith("50.0 | 500.0")
    # the reference row: the report's push expert under the collection noise, id and ood; the
    # policies without noise
    assert rows[-1].rstrip(" |").endswith("70.0 | 500.0")
    assert [n for n in noisy if n[2]] == [("checkpoints/experts/push.pt", "id", 0.1),
                                          ("checkpoints/experts/push.pt", "ood", 0.1)]
    assert len(noisy) == 2 * len(rows)
    panels = []
    monkeypatch.setattr(report, "truth", lambda: {})
    monkeypatch.setattr(report_figure, "foot_contacts_figure", lambda truth, p, path: panels.extend(p) or "fig")
    report.figure(tmp_path / "f.png")
    assert [label for label, _ in panels] == ["PDP", "PDP, push.pt", "C-VAE beta 0.001"]
    # train_pdp = false: the shipped policy is the PDP of the table and the figure; none is trained.
    alone = Report(dataclasses.replace(cfg, work=str(tmp_path / "work"),
                                       tables=dataclasses.replace(cfg.tables, train_pdp=False)), tmp_path / "out")
    for name in ("dataset", "policy", "evaluation", "truth"):
        monkeypatch.setattr(alone, name, getattr(report, name))
    trained.clear()
    rows = [r for r in alone.baselines().splitlines() if r.startswith("| ") and "Method" not in r]
    assert [r.split(" | ")[0] for r in rows][:3] == ["| C-VAE", "| MLP", "| PDP, checkpoints/push.pt"]
    panels.clear()
    alone.figure(tmp_path / "f.png")
    assert [label for label, _ in panels] == ["PDP, push.pt", "C-VAE beta 0.001"] and "diffusion" not in trained


def test_a_report_that_trains_no_pdp_needs_a_finished_one(tmp_path):
    path = tmp_path / "r.toml"
    path.write_text('title = "t"\n[experts]\npush = ["checkpoints/experts/push.pt"]\n'
                    '[tables]\nstrategies = []\nbaseline_betas = [0.001]\ntrain_pdp = false\n')
    from pdp.eval.report import ReportConfig

    with pytest.raises(ReportError, match=r"\[tables\].*train_pdp = false needs push_policy"):
        ReportConfig.load(path)
