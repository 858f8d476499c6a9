"""The CLI calls that make each of a report's artifacts (``pdp collect``, ``pdp train``,
``pdp eval``), as its README lists them. A setting at its default is left out (the CLI's
default is the same)."""

from __future__ import annotations

import dataclasses
from pathlib import Path

COLLECT_FLAGS = {"episode_seconds": "episode-seconds", "recovery_fraction": "recovery-fraction",
                 "transition_fraction": "transition-fraction", "transition_seconds": "transition-seconds",
                 "entry_from": "entry-from", "entry_anchor_s": "entry-anchor", "sequences": "sequences",
                 "sequence_seconds": "sequence-seconds", "sequence_seed": "sequence-seed",
                 "caption_lead_s": "caption-lead", "clips": "clips", "drop_failed": "drop-failed",
                 "balance_clips": "balance-clips", "actor": "actor", "retime_s": "retime", "anchor_actor": "anchor-actor",
                 "num_envs": "envs"}
"""CollectConfig fields `pdp collect` sets beyond strategy, noise, episodes and seed; the others
(the recovery offsets, the failure margin) have no flag, and a command that changes them says so."""

TRAIN_FLAGS = {"checkpoint_every_s": "checkpoint-every"}
"""TrainConfig fields whose `pdp train` flag is not the field's name with dashes."""


def _arg(flag: str, v) -> str:
    if isinstance(v, bool):
        return f" --{flag}" if v else ""
    if isinstance(v, (tuple, list)):
        return f" --{flag} {' '.join(map(str, v))}"
    return f" --{flag} {v:g}" if isinstance(v, float) else f" --{flag} {v}"


def _changed(cfg) -> dict:
    """The fields of a config dataclass that differ from their defaults."""
    return {f.name: getattr(cfg, f.name) for f in dataclasses.fields(cfg)
            if f.default is dataclasses.MISSING or getattr(cfg, f.name) != f.default}


def collect_command(experts: list[str], cfg, out: Path) -> str:
    """``pdp collect`` of a ``CollectConfig`` into ``out``."""
    changed = _changed(cfg)
    unflagged = [f"{k} {v:g}" if isinstance(v, float) else f"{k} {v}" for k, v in changed.items()
                 if k not in COLLECT_FLAGS and k not in ("strategy", "noise", "episodes", "seed")]
    return (f"pdp collect --experts {' '.join(experts)} --strategy {cfg.strategy} --noise {cfg.noise:g} "
            f"--episodes {cfg.episodes}" + "".join(_arg(flag, changed[k]) for k, flag in COLLECT_FLAGS.items()
                                                   if k in changed) + f" --seed {cfg.seed} --out {out}"
            + (f"  # with {', '.join(unflagged)} (no pdp collect flag: the report's [collect])" if unflagged
               else ""))


def train_command(cfg) -> str:
    """``pdp train`` of a ``TrainConfig`` (a C-VAE's beta always shown)."""
    changed = _changed(cfg)
    if cfg.policy == "cvae":
        changed["beta"] = cfg.beta
    extra = "".join(_arg(TRAIN_FLAGS.get(k, k.replace("_", "-")), v) for k, v in changed.items()
                    if k not in ("dataset", "out", "policy", "task", "seed"))
    return (f"pdp train --dataset {cfg.dataset} --policy {cfg.policy} --task {cfg.task}{extra} --seed {cfg.seed} "
            f"--out {cfg.out}")


def eval_command(ckpt: Path, *, episodes: int, seconds: float, seed: int, pushes: str | None, out: Path,
                 action_noise: float = 0.0) -> str:
    """``pdp eval`` of a tracking (or, with ``pushes``, push) evaluation into ``out``."""
    return (f"pdp eval --checkpoint {ckpt} --task {'push' if pushes else 'track'} --episodes {episodes} "
            f"--seconds {seconds:g} --seed {seed}{' --pushes ' + pushes if pushes else ''}"
            f"{f' --action-noise {action_noise:g}' if action_noise else ''} --json {out}")


def text_eval_command(ckpt: Path, *, episodes: int, seconds: float, seed: int, prompts_file: str | None,
                      out: Path) -> str:
    """``pdp eval --task text`` of a text policy into ``out``."""
    return (f"pdp eval --checkpoint {ckpt} --task text --episodes {episodes} --seconds {seconds:g} --seed {seed}"
            f"{' --prompts ' + prompts_file if prompts_file else ''} --json {out}")
