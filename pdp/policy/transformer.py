"""The noise-prediction network: a Diffusion-Policy-style time-series transformer.

Encoder over the condition tokens, decoder over the (noisy) action tokens with a causal mask,
cross-attending to the encoder (paper, "Model Architecture"). Two ways to build the
condition:
    Block A (observations; task information inside the observation):
        [diffusion-step token, observation tokens]
    Block B (text): the text embedding goes through an MLP, the diffusion step is embedded into
        the same space and added; a FiLM layer scales and shifts each observation embedding
        with that; the step embedding is concatenated in front: [step token, FiLM(obs tokens)].
Shapes: obs (B, To, Do), actions (B, Ta, Da), step (B,), text (B, Dt).
"""

from __future__ import annotations

import dataclasses
import math

import torch
from torch import nn


@dataclasses.dataclass(frozen=True)
class TransformerConfig:
    obs_dim: int
    action_dim: int
    obs_horizon: int = 4
    action_horizon: int = 1
    emb: int = 256
    encoder_layers: int = 2
    decoder_layers: int = 4
    heads: int = 4
    attn_dropout: float = 0.1
    text_dim: int = 0
    """Size of the text embedding (0: no text, Block A)."""

    def __post_init__(self) -> None:
        if self.emb % self.heads:
            raise ValueError(f"emb ({self.emb}) must be divisible by heads ({self.heads})")
        for f in ("obs_dim", "action_dim", "obs_horizon", "action_horizon", "emb"):
            if getattr(self, f) < 1:
                raise ValueError(f"{f} must be >= 1, got {getattr(self, f)}")


class SinusoidalEmbedding(nn.Module):
    def __init__(self, dim: int) -> None:
        super().__init__()
        self.dim = dim

    def forward(self, t: torch.Tensor) -> torch.Tensor:
        half = self.dim // 2
        freq = torch.exp(-math.log(10000.0) * torch.arange(half, device=t.device, dtype=torch.float32) / (half - 1))
        angle = t.float()[:, None] * freq[None]
        return torch.cat([angle.sin(), angle.cos()], dim=-1)


def _layer(cfg: TransformerConfig, decoder: bool) -> nn.Module:
    kw = dict(d_model=cfg.emb, nhead=cfg.heads, dim_feedforward=4 * cfg.emb, dropout=cfg.attn_dropout,
              activation="gelu", batch_first=True, norm_first=True)
    return nn.TransformerDecoderLayer(**kw) if decoder else nn.TransformerEncoderLayer(**kw)


class ConditionEncoder(nn.Module):
    """Block A / Block B: the condition tokens, encoded. Returns (B, 1 + To, E)."""

    def __init__(self, cfg: TransformerConfig) -> None:
        super().__init__()
        self.cfg = cfg
        self.step = nn.Sequential(SinusoidalEmbedding(cfg.emb), nn.Linear(cfg.emb, 4 * cfg.emb), nn.Mish(),
                                  nn.Linear(4 * cfg.emb, cfg.emb))
        self.obs = nn.Linear(cfg.obs_dim, cfg.emb)
        if cfg.text_dim:
            self.text = nn.Sequential(nn.Linear(cfg.text_dim, cfg.emb), nn.Mish(), nn.Linear(cfg.emb, cfg.emb))
            self.film = nn.Linear(cfg.emb, 2 * cfg.emb)
        self.pos = nn.Parameter(torch.zeros(1, 1 + cfg.obs_horizon, cfg.emb))
        self.encoder = nn.TransformerEncoder(_layer(cfg, False), cfg.encoder_layers, enable_nested_tensor=False)

    def forward(self, step: torch.Tensor, obs: torch.Tensor, text: torch.Tensor | None = None) -> torch.Tensor:
        s = self.step(step)  # (B, E)
        o = self.obs(obs)  # (B, To, E)
        if self.cfg.text_dim:
            if text is None:
                raise ValueError("this network is conditioned on text: pass a text embedding")
            scale, shift = self.film(self.text(text) + s).chunk(2, dim=-1)
            o = o * (1 + scale[:, None]) + shift[:, None]
        tokens = torch.cat([s[:, None], o], dim=1) + self.pos
        return self.encoder(tokens)


class DiffusionTransformer(nn.Module):
    """Predicts the denoising target (here the clean action sequence) from noisy actions."""

    def __init__(self, cfg: TransformerConfig) -> None:
        super().__init__()
        self.cfg = cfg
        self.condition = ConditionEncoder(cfg)
        self.action_in = nn.Linear(cfg.action_dim, cfg.emb)
        self.action_pos = nn.Parameter(torch.zeros(1, cfg.action_horizon, cfg.emb))
        self.decoder = nn.TransformerDecoder(_layer(cfg, True), cfg.decoder_layers)
        self.norm = nn.LayerNorm(cfg.emb)
        self.head = nn.Linear(cfg.emb, cfg.action_dim)
        mask = torch.triu(torch.full((cfg.action_horizon, cfg.action_horizon), float("-inf")), diagonal=1)
        self.register_buffer("causal", mask, persistent=False)
        nn.init.normal_(self.condition.pos, std=0.02)
        nn.init.normal_(self.action_pos, std=0.02)

    def forward(self, noisy: torch.Tensor, step: torch.Tensor, obs: torch.Tensor,
                text: torch.Tensor | None = None) -> torch.Tensor:
        memory = self.condition(step, obs, text)
        x = self.action_in(noisy) + self.action_pos
        x = self.decoder(x, memory, tgt_mask=self.causal)
        return self.head(self.norm(x))
