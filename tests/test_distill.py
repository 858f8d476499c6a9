"""DAgger distillation of specialists into one student expert."""

import numpy as np
import pytest
import torch

from conftest import ROOT

from pdp.expert.checkpoint import load_expert
from pdp.expert.distill import DistillConfig, Distiller

EXPERTS = ROOT / "checkpoints" / "experts"
SMALL = dict(teachers=(str(EXPERTS / "walk.pt"), str(EXPERTS / "kick.pt")), num_envs=8, steps_per_iter=32,
             total_samples=8 * 32 * 6, hidden=(64, 64), teacher_iters=2, epochs=4, minibatch=256, lr=1e-3,
             threads=1, checkpoint_every_s=1e9)


def test_each_state_is_labelled_by_its_clips_teacher_in_the_students_units(tmp_path):
    d = Distiller(DistillConfig(**SMALL), tmp_path / "run")
    rows = d.sim.state_rows()
    labels = d.labels(rows)
    for k, teacher in enumerate(d.teachers):
        mine = d.teacher_of_clip[d.sim.clip] == k
        if mine.any():
            sub = {key: v[mine] for key, v in rows.items()}
            expected = teacher.residual(teacher.features(sub))  # both act in 0.5 rad units around the reference
            np.testing.assert_allclose(labels[mine], expected, atol=1e-9)
    assert set(d.clips) == {"walk", "kick"} and d.sim.config.phase is False  # no clip phase in its observation
    d.sim.close()


def test_the_student_learns_the_teachers_actions_and_ships_as_an_expert(tmp_path):
    d = Distiller(DistillConfig(**SMALL), tmp_path / "run")
    probe_obs = torch.from_numpy(d.sim.observe())
    probe_labels = torch.from_numpy(d.labels(d.sim.state_rows()))
    with torch.no_grad():
        before = ((d.model.act(probe_obs) - probe_labels) ** 2).sum(-1).mean().item()
    row = d.run()
    with torch.no_grad():
        after = ((d.model.act(probe_obs) - probe_labels) ** 2).sum(-1).mean().item()
    assert after < 0.5 * before, (before, after)  # on states it was never shown: it learnt the mapping
    assert row["samples"] == 8 * 32 * 6 and row["buffer"] == 8 * 32 * 6 and np.isfinite(row["loss"])
    model, cfg = load_expert(tmp_path / "run" / "expert.pt")  # an expert file like any other
    assert cfg.clips == ("walk", "kick") and cfg.tracking.heading == "twist" and not cfg.tracking.phase
    with torch.no_grad():
        assert torch.allclose(model.act(probe_obs), d.model.act(probe_obs))
    lineage = torch.load(tmp_path / "run" / "expert.pt", weights_only=True)["lineage"]
    assert [t["file"] for t in lineage["teachers"]] == ["walk.pt", "kick.pt"]
    assert [(s["from"], s["to"]) for s in lineage["sittings"]] == [(0, 8 * 32 * 6)]
    from pdp.eval.experts import evaluate_expert

    r = evaluate_expert(tmp_path / "run", clips=["walk"], episodes=2, seconds=0.5)
    assert r["clips"] == ["walk"] and r["episodes"] == 2


def test_a_resumed_run_continues_its_counters_and_refuses_other_settings(tmp_path):
    first = Distiller(DistillConfig(**{**SMALL, "total_samples": 8 * 32 * 2}), tmp_path / "run")
    first.run()
    resumed = Distiller(DistillConfig(**SMALL), tmp_path / "run", resume=True)  # a longer --samples is free
    assert resumed.iteration == 2 and resumed.samples == 8 * 32 * 2
    assert torch.equal(resumed.model.actor[0].weight, first.model.actor[0].weight)
    resumed.run()
    assert resumed.samples == 8 * 32 * 6
    with pytest.raises(ValueError, match="other settings"):
        Distiller(DistillConfig(**{**SMALL, "lr": 5e-4}), tmp_path / "run", resume=True)
    with pytest.raises(ValueError, match="no teacher tracks run"):
        Distiller(DistillConfig(**{**SMALL, "clips": ("walk", "run")}), tmp_path / "other")


def test_the_dagger_set_holds_the_students_own_states_with_their_teachers_labels_as_demonstrations(tmp_path):
    from pdp.expert.demos import load_demos, save_demos

    d = Distiller(DistillConfig(**SMALL), tmp_path / "run")
    obs, labels = d.dagger_set(100)
    assert obs.shape == (100, d.sim.obs_size) and labels.shape == (100, 28)
    assert d.samples == 0 and len(d.obs_buf) == 0  # the run itself did not move
    # The label of a row is its teacher's action at that state: replay the first step by hand.
    fresh = Distiller(DistillConfig(**SMALL), tmp_path / "again")
    np.testing.assert_allclose(obs[:8], fresh.sim.observe(), atol=1e-6)
    np.testing.assert_allclose(labels[:8], fresh.labels(fresh.sim.state_rows()), atol=1e-5)
    assert not np.allclose(obs[8:16], obs[:8])  # the student stepped on between rows
    save_demos(tmp_path / "dagger.pt", obs, labels, {"samples": d.samples})
    demos = load_demos([str(tmp_path / "dagger.pt")], d.sim.obs_size, 28)  # what train-expert --demos reads
    assert demos["obs"].shape == (100, d.sim.obs_size)
    d.sim.close()
    fresh.sim.close()


def test_pdp_distill_writes_the_dagger_set_of_a_run_for_train_expert(tmp_path, capsys):
    from pdp.cli import main

    run = tmp_path / "run"
    teachers = [str(EXPERTS / "walk.pt"), str(EXPERTS / "kick.pt")]
    small = ["--envs", "4", "--steps", "8", "--hidden", "32", "32", "--threads", "1"]
    assert main(["distill", "--teachers", *teachers, "--out", str(run), "--samples", "32", *small]) == 0
    assert main(["distill", "--teachers", *teachers, "--out", str(run), "--resume", *small,
                 "--demos-out", str(tmp_path / "dagger.pt"), "--demo-rows", "40"]) == 0
    assert "40 states the student visits" in capsys.readouterr().out
    ck = torch.load(tmp_path / "dagger.pt", weights_only=True)
    assert ck["obs"].shape[0] == 40 and ck["meta"]["samples"] == 32


def test_the_dagger_set_of_a_student_trained_on_since_comes_from_its_own_weights(tmp_path, capsys):
    from pdp.cli import main

    teachers = [str(EXPERTS / "walk.pt"), str(EXPERTS / "kick.pt")]
    small = ["--envs", "4", "--steps", "8", "--threads", "1"]
    student = tmp_path / "ppo"  # a student as PPO leaves it: no phase, twist heading, its own weights
    assert main(["train-expert", "--clips", "walk", "kick", "--out", str(student), "--samples", "32", "--hidden",
                 "32", "32", "--no-phase", "--heading", "twist", "--checkpoint-every", "1e9", "--quiet", *small]) == 0
    d = Distiller(DistillConfig(**{**SMALL, "hidden": (32, 32)}), tmp_path / "run")
    d.take_student(student / "expert.pt")
    model, _ = load_expert(student / "expert.pt")
    obs = torch.from_numpy(d.sim.observe())
    with torch.no_grad():
        assert torch.equal(d.model.act(obs), model.act(obs))
    d.sim.close()
    out = tmp_path / "dagger.pt"
    assert main(["distill", "--teachers", *teachers, "--out", str(tmp_path / "run2"), "--hidden", "32", "32", *small,
                 "--student", str(student / "expert.pt"), "--demos-out", str(out), "--demo-rows", "16"]) == 0
    assert torch.load(out, weights_only=True)["meta"]["student"] == str(student / "expert.pt")
    capsys.readouterr()
    phased = tmp_path / "phased"  # a specialist observes its clip's phase: not this run's observation
    assert main(["train-expert", "--clips", "walk", "--out", str(phased), "--samples", "32", "--hidden", "32", "32",
                 "--checkpoint-every", "1e9", "--quiet", *small]) == 0
    assert main(["distill", "--teachers", *teachers, "--out", str(tmp_path / "run3"), "--hidden", "32", "32", *small,
                 "--student", str(phased / "expert.pt"), "--demos-out", str(out)]) == 2
    assert "heading, phase True" in capsys.readouterr().err
    assert main(["distill", "--teachers", *teachers, "--out", str(tmp_path / "run4"), *small,
                 "--student", str(student / "expert.pt")]) == 2
