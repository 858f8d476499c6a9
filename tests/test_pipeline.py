"""End to end at toy scale: expert -> noisy-clean dataset -> diffusion policy -> simulation."""

import numpy as np

from pdp.data.collect import CollectConfig, collect
from pdp.expert.train import ExpertConfig, Trainer
from pdp.policy.rollout import evaluate_policy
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
        r = evaluate_policy(tmp_path / f"{task}.pt", episodes=2, seconds=1.0, steps=2, sampler="ddim")
        assert 0.0 <= r["success_rate"] <= 1.0 and np.isfinite(r["mpjpe_mm"]) and r["task"] == task
