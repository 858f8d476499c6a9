"""Expert files: the trained policy alone (what evaluation, collection and the sandbox load),
written and read through ``pdp.checkpoint``.

Versions: 1 held the task settings as one ``task`` dict; 2 holds ``action_scale``,
``tracking``, ``rewards`` and ``curriculum`` apart (``pdp.expert.config.migrate`` reads 1).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from pdp.character import NUM_JOINTS
from pdp.checkpoint import CheckpointError, load_checkpoint
from pdp.expert import ppo
from pdp.expert.config import ExpertConfig

EXPERT_FORMAT = "pdp-expert"
EXPERT_VERSION = 2


def build_model(cfg: ExpertConfig, obs_size: int) -> ppo.ActorCritic:
    """The actor-critic network an expert config describes."""
    return ppo.ActorCritic(obs_size, NUM_JOINTS, cfg.hidden, cfg.log_std_init, float(np.log(cfg.min_std)))


def expert_payload(model, cfg: ExpertConfig, obs_size: int, stats: dict, lineage: dict | None = None) -> dict:
    """What a trained expert ships as: weights (with the normalizer), config, layout, stats and
    its lineage (``pdp.checkpoint.lineage_of``)."""
    return {"format": EXPERT_FORMAT, "version": EXPERT_VERSION, "config": cfg.to_dict(),
            "model": model.state_dict(), "obs_size": obs_size, "clips": list(cfg.clips), "stats": stats,
            "lineage": lineage or {}}


def expert_file(path: str | Path) -> Path:
    """The expert file of ``path``: itself, or the ``expert.pt`` of a run folder."""
    path = Path(path)
    return path / "expert.pt" if path.is_dir() else path


def load_expert(path: str | Path) -> tuple[ppo.ActorCritic, ExpertConfig]:
    """(model, config) of an expert file (or a run folder holding expert.pt), in eval mode."""
    path = expert_file(path)
    return expert_from(load_checkpoint(path, expect=EXPERT_FORMAT), path)


def expert_from(ck: dict, path: str | Path) -> tuple[ppo.ActorCritic, ExpertConfig]:
    """(model, config) of an expert file's contents ``ck`` (read from ``path``), in eval mode."""
    if ck.get("version", 1) > EXPERT_VERSION:
        raise CheckpointError(f"{path}: written by a newer pdp (expert format {ck['version']}); upgrade pdp")
    try:
        cfg = ExpertConfig.from_dict(ck["config"])
        model = build_model(cfg, int(ck["obs_size"]))
        model.load_state_dict(ck["model"])
    except (KeyError, TypeError, RuntimeError, ValueError) as e:
        raise CheckpointError(f"{path}: an expert file from an incompatible version ({e})") from None
    model.eval()
    return model, cfg
