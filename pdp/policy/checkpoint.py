"""Policy checkpoints: one .pt file with weights, EMA weights, normalizers, config, task,
text encoder and the dataset's metadata; loaded with ``torch.load(weights_only=True)``."""

from __future__ import annotations

import dataclasses
from pathlib import Path


from pdp.checkpoint import CheckpointError, load_checkpoint, save_atomic
from pdp.policy.models import MODELS, DiffusionConfig
from pdp.policy.transformer import TransformerConfig

FORMAT = "pdp-policy"
VERSION = 1


def policy_payload(model, ema_state: dict, *, task: str, text_encoder: dict | None, dataset_meta: dict,
                   train_state: dict) -> dict:
    return {
        "format": FORMAT, "version": VERSION, "policy": model.kind, "task": task,
        "net": dataclasses.asdict(model.net_cfg),
        "diffusion": dataclasses.asdict(model.diffusion) if hasattr(model, "diffusion") else None,
        "cvae": {"latent": model.latent, "beta": model.beta} if model.kind == "cvae" else None,
        "model": model.state_dict(), "ema": ema_state, "text_encoder": text_encoder,
        "dataset_meta": dataset_meta, "train": train_state,
    }


def build_model(kind: str, net: dict, diffusion: dict | None = None, cvae: dict | None = None):
    if kind not in MODELS:
        raise ValueError(f"unknown policy {kind!r}; use one of {', '.join(MODELS)}")
    net_cfg = TransformerConfig(**net)
    if kind == "diffusion":
        return MODELS[kind](net_cfg, DiffusionConfig(**(diffusion or {})))
    if kind == "cvae":
        return MODELS[kind](net_cfg, **(cvae or {}))
    return MODELS[kind](net_cfg)


def load_policy(path: str | Path, *, ema: bool = True):
    """(model, checkpoint dict) of a policy file; the EMA weights by default."""
    return policy_from(load_checkpoint(path, expect=FORMAT), path, ema=ema)


def policy_from(ck: dict, path: str | Path, *, ema: bool = True):
    """(model, ``ck``) of a policy file's contents ``ck`` (read from ``path``); the EMA weights by default."""
    if ck.get("version", 0) > VERSION:
        raise CheckpointError(f"{path}: written by a newer pdp (policy format {ck['version']}); upgrade pdp")
    try:
        model = build_model(ck["policy"], ck["net"], ck["diffusion"], ck.get("cvae"))
        model.load_state_dict(ck["ema"] if ema and ck.get("ema") else ck["model"])
    except (KeyError, TypeError, RuntimeError, ValueError) as e:
        raise CheckpointError(f"{path}: a policy checkpoint this version cannot read ({e})") from None
    return model.eval(), ck


__all__ = ["CheckpointError", "load_policy", "policy_from", "policy_payload", "save_atomic"]
