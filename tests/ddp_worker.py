"""Run by test_policy.py under torchrun: trains a few steps and writes this rank's weights."""

import sys

import torch

from pdp.policy.train import BCTrainer, TrainConfig

dataset, out, rank_file = sys.argv[1:4]
cfg = TrainConfig(dataset=dataset, out=out, task="push", steps=6, batch=16, emb=32, decoder_layers=1,
                  encoder_layers=1, checkpoint_every_s=1e9)
trainer = BCTrainer(cfg)
trainer.run(progress=False)
params = torch.cat([p.detach().flatten() for p in trainer.model.parameters()])
torch.save(params, f"{rank_file}.{trainer.rank}")
