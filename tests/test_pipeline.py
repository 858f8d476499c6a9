"""End to end at toy scale: expert -> noisy-clean dataset -> diffusion policy -> simulation."""

import numpy as np

from pdp.data.collect import CollectConfig, collect
from pdp.eval.runner import evaluate
from pdp.expert.config import ExpertConfig
from pdp.expert.train import Trainer
from pdp.policy.train import BCTrainer, TrainConfig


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
        assert 0.0 <= r["success_rate"] <= 1.0 and r["episodes"] == 2 and r["clips"] == ["walk"]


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
    assert r["episodes"] == 8 and r["pushes"] == "id" and 0 <= r["success_rate"] <= 1
    assert {"g_mpjpe_mm", "mpjpe_mm", "vel_mm", "acc_mm", "survival_rate"} <= set(r)
