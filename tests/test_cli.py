import json
import os

import numpy as np
import pytest

from conftest import ROOT

from pdp.cli import main
from pdp.motion.bvh import load_bvh
from pdp.motion.io import load_npz
from pdp.motion.library import MotionLibrary


def test_clips_lists_the_library(capsys):
    assert main(["clips", "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)
    assert len(rows) == 15
    walk = next(r for r in rows if r["name"] == "walk")
    assert walk["loop"] and walk["duration_s"] > 1.0 and len(walk["captions"]) >= 5
    assert main(["clips"]) == 0
    assert "a person walks forward" in capsys.readouterr().out


def test_export_and_import_round_trip(tmp_path, capsys):
    bvh = tmp_path / "kick.bvh"
    assert main(["export", "kick", "--out", str(bvh)]) == 0
    assert load_bvh(bvh).num_frames == MotionLibrary.default().get("kick").num_frames
    out = tmp_path / "kick.npz"
    assert main(["import", str(bvh), "--out", str(out), "--name", "kick2", "--fps", "30"]) == 0
    clip = load_npz(out)
    assert clip.name == "kick2" and clip.fps == 30.0
    ref = MotionLibrary.default().get("kick")
    assert np.abs(clip.sample_body_pos(0.5) - ref.sample_body_pos(0.5)).max() < 1e-3
    assert main(["export", "walk", "--format", "npz", "--out", str(tmp_path / "walk.npz")]) == 0


def test_export_mp4_renders_every_frame_of_the_clip(tmp_path, capsys):
    imageio = pytest.importorskip("imageio.v2")
    out = tmp_path / "x.mp4"
    code = main(["export", "walk", "--format", "mp4", "--out", str(out)])
    err = capsys.readouterr().err
    if code != 0 and "offscreen rendering" in err and os.environ.get("CI") != "true":
        pytest.skip(err.strip())  # no EGL or OSMesa on this machine; CI must render
    assert code == 0, err
    walk = MotionLibrary.default().get("walk")
    with imageio.get_reader(out) as reader:
        frames = [f for f in reader]
        assert reader.get_meta_data()["codec"] == "h264"
        assert reader.get_meta_data()["fps"] == pytest.approx(walk.fps, rel=1e-3)
    assert len(frames) == round(walk.duration * walk.fps) + 1 == walk.num_frames
    assert frames[0].shape == (480, 640, 3) and frames[0].std() > 5  # not a blank image
    assert [p.name for p in tmp_path.iterdir()] == ["x.mp4"]  # no temp file left
    assert main(["export", "walk", "--out", str(tmp_path / "x.gif")]) == 2
    assert "mp4" in capsys.readouterr().err


def test_bad_input_is_one_line_and_exit_2(tmp_path, capsys):
    bad = tmp_path / "broken.bvh"
    bad.write_text("HIERARCHY\nROOT Hips\n")
    for args in (["import", str(bad), "--out", str(tmp_path / "x.npz")],
                 ["export", "moonwalk", "--out", str(tmp_path / "x.bvh")],
                 ["import", str(tmp_path / "missing.bvh"), "--out", str(tmp_path / "x.npz")],
                 ["train-expert", "--clips", "walk", "--out", str(tmp_path / "run"), "--blend-starts", "0.5"],
                 ["train-expert", "--clips", "walk", "--out", str(tmp_path / "run"), "--focus-failures", "1.5"],
                 ["train-expert", "--clips", "walk", "--out", str(tmp_path / "run"),
                  "--demos", str(tmp_path / "no.pt")],
                 ["train-expert", "--clips", "walk", "--out", str(tmp_path / "run"), "--demos", str(bad),
                  "--demo-weight", "-1"],
                 ["eval", "--checkpoint", str(ROOT / "checkpoints" / "push.pt"), "--task", "push", "--guidance", "2"],
                 ["eval", "--checkpoint", str(ROOT / "checkpoints" / "push.pt"), "--task", "push",
                  "--action-noise", "-0.1"],
                 ["eval", "--checkpoint", str(ROOT / "checkpoints" / "text.pt"), "--task", "text", "--guidance", "2",
                  "--episodes", "1"],  # text.pt was trained without --text-dropout
                 ["eval", "--checkpoint", str(ROOT / "checkpoints" / "text.pt"), "--task", "text", "--chain", "2",
                  "--walk-after", "3"],
                 ["eval", "--checkpoint", str(ROOT / "checkpoints" / "text.pt"), "--task", "text", "--walk-after", "-1",
                  "--episodes", "1"]):
        try:  # in this process (an exception that escaped would fail the test as a traceback would)
            code = main(args)
        except SystemExit as stop:  # argparse's own refusals
            code = stop.code
        err = capsys.readouterr().err
        assert code == 2, err
        assert len(err.strip().splitlines()) == 1 and "error:" in err, err
    assert not (tmp_path / "x.npz").exists()


def test_bench_env_writes_json(tmp_path, capsys):
    out = tmp_path / "bench.json"
    assert main(["bench", "env", "--seconds", "0.3", "--json", str(out)]) == 0
    r = json.loads(out.read_text())
    assert r["control_steps_per_s"] > 0 and r["mj_steps_per_s"] > 0 and r["substeps"] == 4
    assert "control steps / s" in capsys.readouterr().out


def test_train_expert_resumes_with_the_runs_own_settings(tmp_path, capsys):
    from pdp.checkpoint import load_checkpoint

    run = tmp_path / "run"
    small = ["--envs", "4", "--steps", "8", "--checkpoint-every", "1e9", "--threads", "1", "--quiet"]
    assert main(["train-expert", "--clips", "kick", "--out", str(run), "--samples", "32", "--gamma", "0.99",
                 "--terminate-on", "mean", "--heading", "twist", "--reward", "body=0.2", "--reward", "pose=0.3",
                 "--no-phase", "--sequences", "2", "--sequence-seconds", "4", "--critic-warmup", "1",
                 "--hidden", "16", "16", "--lr", "3e-5", *small]) == 0
    assert "reward_body" in (run / "log.csv").read_text().splitlines()[0]
    # A later sitting names only the folder: the run's clips, gamma, termination and frame carry on.
    assert main(["train-expert", "--out", str(run), "--resume", "--samples", "64", "--threads", "2", "--quiet"]) == 0
    ck = load_checkpoint(run / "checkpoint.pt", expect="pdp-expert-run")
    assert ck["samples"] == 64 and ck["iteration"] == 2
    cfg = ck["config"]
    assert tuple(cfg["clips"]) == ("kick",) and cfg["ppo"]["gamma"] == 0.99 and cfg["tracking"]["terminate_on"] == "mean"
    assert cfg["tracking"]["heading"] == "twist" and cfg["tracking"]["phase"] is False
    assert (cfg["sequences"], cfg["sequence_seconds"], cfg["critic_warmup"]) == (2, 4.0, 1)
    assert tuple(cfg["hidden"]) == (16, 16) and cfg["ppo"]["lr"] == 3e-5
    assert cfg["rewards"]["body"] == 0.2 and cfg["rewards"]["pose"] == 0.3
    assert cfg["num_envs"] == 4 and cfg["threads"] == 2
    capsys.readouterr()
    # Without --samples a sitting keeps the run's own total (64, not the 20 M of a new run): done, it says so.
    assert main(["train-expert", "--out", str(run), "--resume", "--max-minutes", "0.01", "--quiet"]) == 0
    assert "already has 64 samples, its --samples is 64: give a larger --samples" in capsys.readouterr().err
    assert load_checkpoint(run / "checkpoint.pt", expect="pdp-expert-run")["iteration"] == 2
    assert main(["train-expert", "--out", str(run), "--resume", "--gamma", "0.9", "--samples", "96"]) == 2
    err = capsys.readouterr().err
    assert "ppo.gamma 0.99 (now 0.9)" in err and "drop those flags" in err
    with pytest.raises(SystemExit):
        main(["train-expert", "--clips", "kick", "--out", str(tmp_path / "w"), "--reward", "bodies=0.2"])
    assert "'bodies=0.2': give NAME=VALUE, VALUE >= 0, NAME one of pose, velocity" in capsys.readouterr().err
    assert main(["train-expert", "--out", str(tmp_path / "none"), "--resume"]) == 2
    assert "no run to resume" in capsys.readouterr().err
    assert main(["train-expert", "--out", str(tmp_path / "x")]) == 2
    assert "name the --clips" in capsys.readouterr().err
    # A warm start's exploration noise: only with --init, and not below the floor.
    assert main(["train-expert", "--clips", "kick", "--out", str(tmp_path / "y"), "--init-std", "0.3"]) == 2
    assert "give --init" in capsys.readouterr().err
    assert main(["train-expert", "--clips", "kick", "--out", str(tmp_path / "y"), "--init", str(run), "--init-std",
                 "0.1", *small]) == 2
    assert "--init-std 0.1 is below --min-std 0.2" in capsys.readouterr().err
    # Clip variants train like clips; an unknown one is one clear error.
    assert main(["train-expert", "--clips", "kick:slow", "--out", str(tmp_path / "z")]) == 2
    assert "unknown clip variant 'slow'" in capsys.readouterr().err


def test_flags_take_their_defaults_and_help_from_the_config_dataclasses():
    from pdp.cli import _expert_config, _train_config, build_parser
    from pdp.configs import field_docs
    from pdp.data.collect import CollectConfig
    from pdp.expert.config import ExpertConfig
    from pdp.policy.train import TrainConfig

    parser = build_parser()
    args = parser.parse_args(["train-expert", "--clips", "walk", "--out", "x"])
    assert _expert_config(args, ("walk",)) == ExpertConfig(clips=("walk",), total_samples=20_000_000)
    collect = parser.parse_args(["collect", "--experts", "e.pt", "--out", "d.zarr"])
    assert (collect.noise, collect.episodes, collect.envs, collect.recovery_fraction) == (
        CollectConfig.noise, CollectConfig.episodes, CollectConfig.num_envs, CollectConfig.recovery_fraction)
    train = parser.parse_args(["train", "--dataset", "d", "--out", "p.pt"])
    assert (train.steps, train.emb, train.lr, train.checkpoint_every) == (
        TrainConfig.steps, TrainConfig.emb, TrainConfig.lr, TrainConfig.checkpoint_every_s)
    assert _train_config(train) == TrainConfig(dataset="d", out="p.pt")
    # every flag reaches the config (a flag the config call forgot trains as if it were not given)
    given = _train_config(parser.parse_args(["train", "--dataset", "d", "--out", "p.pt", "--task", "text",
                                             "--text-dropout", "0.2", "--dropout", "0.05", "--steps", "7"]))
    assert (given.text_dropout, given.dropout, given.steps) == (0.2, 0.05, 7)
    # A field's docstring is its flag's help, with the default.
    assert field_docs(ExpertConfig)["num_envs"] == "Environments stepped together."
    help_text = parser._subparsers._group_actions[0].choices["collect"].format_help()
    assert "Share of episodes that start from a pose of another clip" not in help_text  # the flag's own help wins
    assert "(default: 0.1)" in help_text


def test_eval_tracks_library_names_variants_and_clip_files(tmp_path):
    import json

    from pdp.cli import main

    assert main(["stitch", "--clips", "walk", "--seconds", "2", "--out", str(tmp_path / "w.npz")]) == 0
    out = tmp_path / "r.json"
    assert main(["eval", "--checkpoint", "checkpoints/track_walk.pt", "--task", "track", "--clips",
                 f"walk:mirrored,{tmp_path / 'w.npz'}", "walk", "--episodes", "6", "--seconds", "0.5", "--quiet",
                 "--json", str(out)]) == 0
    r = json.loads(out.read_text())
    assert r["clips"] == ["walk:mirrored", str(tmp_path / "w.npz"), "walk"] and r["episodes"] == 6
    assert main(["eval", "--checkpoint", "checkpoints/track_walk.pt", "--clips", "walk:sideways", "--episodes",
                 "2"]) == 2  # an unknown variant: one error line


def test_eval_puts_the_action_noise_on_an_experts_actions(tmp_path):
    """``pdp eval --action-noise``: the push expert under noise (the report's reference row) lands
    elsewhere than without it, from the same pushes and seed."""
    from pdp.cli import main

    landings = {}
    for noise in ("0", "0.1"):
        out = tmp_path / f"n{noise}.json"
        assert main(["eval", "--checkpoint", "checkpoints/experts/push.pt", "--task", "push", "--pushes", "id",
                     "--episodes", "2", "--seconds", "2", "--seed", "3", "--action-noise", noise, "--quiet",
                     "--json", str(out)]) == 0
        r = json.loads(out.read_text())
        assert r["action_noise"] == float(noise)
        landings[noise] = r["left_touchdowns"]
    assert landings["0"] and landings["0"] != landings["0.1"]
