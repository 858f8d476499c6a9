"""End to end at toy scale: expert -> noisy-clean dataset -> diffusion policy -> simulation."""

import numpy as np

from pdp.data.collect import CollectConfig, collect
from pdp.eval.runner import evaluate
from pdp.expert.config import ExpertConfig
from pdp.expert.train import Trainer
from pdp.policy.train import BCTrainer, TrainConfig


def _tracking_error(checkpoint, seed=0) -> float:
    """Mean distance (m) of the 15 bodies to the reference over 4 episodes of 1.5 s of walk."""
    from pdp.eval.runner import run_episodes
    from pdp.policy.controller import load_controller

    trajectories = run_episodes(load_controller(checkpoint, steps=2, sampler="ddim"), clips=["walk"], episodes=4,
                                seconds=1.5, seed=seed)
    return float(np.mean([np.linalg.norm(t.body_pos - t.ref_body_pos, axis=-1).mean() for t in trajectories]))


def test_expert_to_dataset_to_policy_to_simulation(tmp_path):
    expert = ExpertConfig(clips=("walk",), num_envs=8, steps_per_iter=16, total_samples=8 * 16 * 2, hidden=(32, 32),
                          checkpoint_every_s=1e9)
    Trainer(expert, tmp_path / "expert").run(progress=False)
    collect([tmp_path / "expert"], tmp_path / "d.zarr",
            CollectConfig(episodes=6, episode_seconds=1.0, num_envs=6, noise=0.1), progress=False)
    for task in ("track", "push"):
        cfg = TrainConfig(dataset=str(tmp_path / "d.zarr"), out=str(tmp_path / f"{task}.pt"), task=task, steps=10,
                          batch=32, emb=32, encoder_layers=1, decoder_layers=1, checkpoint_every_s=1e9)
        BCTrainer(cfg).run(progress=False)
        r = evaluate(tmp_path / f"{task}.pt", episodes=2, seconds=1.0, steps=2, sampler="ddim")
        assert r["episodes"] == 2 and r["clips"] == ["walk"] and r["checkpoint"] == str(tmp_path / f"{task}.pt")
        assert len(r["failure_clip_times_s"].get("walk", [])) == round(2 * (1 - r["success_rate"]))


def _tracking_error(checkpoint, seed=0) -> float:
    """Mean distance (m) of the 15 bodies to the reference over 4 episodes of 2 s of walk."""
    from pdp.eval.runner import run_episodes
    from pdp.policy.controller import load_controller

    trajectories = run_episodes(load_controller(checkpoint, steps=2, sampler="ddim"), clips=["walk"], episodes=4,
                                seconds=2.0, seed=seed)
    return float(np.mean([np.linalg.norm(t.body_pos - t.ref_body_pos, axis=-1).mean() for t in trajectories]))


def test_a_policy_cloned_from_the_walk_expert_plays_the_walk_back_closer_than_an_untrained_one(tmp_path):
    """The whole chain carries what the expert does: the shipped walk expert's noisy-clean data
    teaches a small policy to follow the walk, where the same network one step into training
    leaves it."""
    from conftest import ROOT

    collect([ROOT / "checkpoints" / "experts" / "walk.pt"], tmp_path / "walk.zarr",
            CollectConfig(episodes=16, episode_seconds=2.0, num_envs=8, noise=0.1, recovery_fraction=0.0),
            progress=False)
    # One torch thread: on a loaded 2-core machine two threads made this training 60x slower.
    cfg = TrainConfig(dataset=str(tmp_path / "walk.zarr"), out=str(tmp_path / "trained.pt"), task="track", steps=1500,
                      batch=64, emb=64, encoder_layers=1, decoder_layers=1, lr=1e-3, checkpoint_every_s=1e9, threads=1)
    BCTrainer(cfg).run(progress=False)
    BCTrainer(TrainConfig(**{**cfg.__dict__, "out": str(tmp_path / "untrained.pt"), "steps": 1})).run(progress=False)
    trained, untrained = _tracking_error(tmp_path / "trained.pt"), _tracking_error(tmp_path / "untrained.pt")
    assert trained < 0.15 < 0.3 < untrained, (trained, untrained)  # measured: 0.075 m against 0.68 m


def test_push_plans():
    from pdp.eval.runner import ID_DIRECTIONS_DEG, push_plan

    rng = np.random.default_rng(0)
    limit = np.full(16, 300)
    idp = push_plan("id", 16, limit, rng)
    pairs = set(zip(idp.relative_deg.tolist(), idp.fraction.tolist()))
    assert len(pairs) == 8 and set(idp.relative_deg) == set(ID_DIRECTIONS_DEG) and np.all(idp.step == 30)
    ood = push_plan("ood", 200, np.full(200, 300), rng)
    assert ood.step.min() >= 0 and ood.step.max() <= 60
    assert 0.075 <= ood.fraction.min() and ood.fraction.max() <= 0.15
    assert push_plan(None, 3, limit[:3], rng).step.tolist() == [-1, -1, -1]


def test_eval_cli_on_the_shipped_walk_expert(tmp_path):
    import json

    from pdp.cli import main

    out = tmp_path / "r.json"
    assert main(["eval", "--checkpoint", "checkpoints/experts/walk.pt", "--task", "push", "--pushes", "id",
                 "--episodes", "8", "--seconds", "3", "--json", str(out)]) == 0
    r = json.loads(out.read_text())
    assert r["episodes"] == 8 and r["pushes"] == "id"
    assert r["survival_rate"] >= 0.75  # the walk expert stays up after most in-distribution pushes
    assert sorted(r["left_touchdowns"]) == sorted(f"{d:g}/{f:g}" for d in (0, 90, 180, 270) for f in (0.075, 0.15))
    # Which conditions fell: one episode each here, the falls adding up to the survival rate.
    assert sorted(r["falls_per_condition"]) == sorted(r["left_touchdowns"])
    assert all(n == 1 for _, n in r["falls_per_condition"].values())
    assert sum(f for f, _ in r["falls_per_condition"].values()) == round(8 * (1 - r["survival_rate"]))
    assert {"g_mpjpe_mm", "mpjpe_mm", "vel_mm", "acc_mm", "survival_rate"} <= set(r)
