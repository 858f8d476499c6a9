"""Behaviour-cloning models over one backbone: the diffusion policy and the MLP regressor.

Every model maps an observation history (B, To, Do) (and, for text, an embedding (B, Dt)) to
an action sequence (B, Ta, Da), normalizes both inside itself, and exposes ``loss`` for
training and ``predict`` for acting.
"""

from __future__ import annotations

import dataclasses

import torch
from torch import nn

from pdp.policy.normalizer import RangeNormalizer
from pdp.policy.transformer import ConditionEncoder, DiffusionTransformer, TransformerConfig


@dataclasses.dataclass(frozen=True)
class DiffusionConfig:
    train_steps: int = 10
    """DDPM steps in training (the authors' release uses 10, squared-cosine betas)."""
    beta_schedule: str = "squaredcos_cap_v2"
    prediction: str = "sample"
    """What the network predicts: the clean "sample" (as released) or the noise "epsilon"."""
    inference_steps: int = 10
    sampler: str = "ddpm"
    """"ddpm" or "ddim" (DDIM allows fewer inference steps than training steps)."""
    guidance: float = 1.0
    """A text policy's classifier-free guidance scale when a caller sets none (1: none; a policy
    trained with ``text_dropout``)."""

    def __post_init__(self) -> None:
        if self.sampler not in ("ddpm", "ddim"):
            raise ValueError(f"sampler must be ddpm or ddim, got {self.sampler!r}")
        if self.prediction not in ("sample", "epsilon"):
            raise ValueError(f"prediction must be sample or epsilon, got {self.prediction!r}")
        if not 1 <= self.inference_steps <= self.train_steps:
            raise ValueError(f"inference_steps must be in [1, train_steps={self.train_steps}], got {self.inference_steps}")


def make_scheduler(cfg: DiffusionConfig, sampler: str | None = None):
    """A diffusers scheduler (DDPM or DDIM) configured like the training one."""
    from diffusers import DDIMScheduler, DDPMScheduler

    kind = DDIMScheduler if (sampler or cfg.sampler) == "ddim" else DDPMScheduler
    return kind(num_train_timesteps=cfg.train_steps, beta_schedule=cfg.beta_schedule, prediction_type=cfg.prediction,
                clip_sample=True)


def guided(net: nn.Module, x, k, o, text, guidance: float = 1.0) -> torch.Tensor:
    """``net(x, k, o, text)``, with classifier-free guidance when ``guidance`` is not 1: the
    prediction for the null text (zeros: what a policy trained with ``text_dropout`` sees for a
    dropped caption) moved ``guidance`` times the way the text moves it, both in one batch."""
    if guidance == 1.0 or text is None:
        return net(x, k, o, text)
    cond, null = net(torch.cat([x, x]), torch.cat([k, k]), torch.cat([o, o]),
                     torch.cat([text, torch.zeros_like(text)])).chunk(2)
    return null + guidance * (cond - null)


class BCModel(nn.Module):
    """Shared parts: normalizers and the transformer configuration."""

    def __init__(self, net_cfg: TransformerConfig) -> None:
        super().__init__()
        self.net_cfg = net_cfg
        self.obs_norm = RangeNormalizer(net_cfg.obs_dim)
        self.action_norm = RangeNormalizer(net_cfg.action_dim)

    def fit_normalizers(self, obs: torch.Tensor, actions: torch.Tensor) -> None:
        self.obs_norm.fit(obs)
        self.action_norm.fit(actions)

    def forward(self, obs, actions, text=None, valid=None, generator=None, next_obs=None) -> torch.Tensor:
        """The training loss (so DistributedDataParallel can wrap the model)."""
        return self.loss(obs, actions, text, valid, generator, next_obs=next_obs)


def _masked_mean(err: torch.Tensor, valid: torch.Tensor | None) -> torch.Tensor:
    """Mean of (B, Ta) errors over the actions that are not padding."""
    if valid is None:
        return err.mean()
    return (err * valid).sum() / valid.sum().clamp(min=1)


class DiffusionModel(BCModel):
    kind = "diffusion"

    def __init__(self, net_cfg: TransformerConfig, diffusion: DiffusionConfig = DiffusionConfig()) -> None:
        super().__init__(net_cfg)
        self.diffusion = diffusion
        self.net = DiffusionTransformer(net_cfg)
        self.train_scheduler = make_scheduler(diffusion, "ddpm")
        self._samplers: dict[tuple[str, int], object] = {}  # per (sampler, steps); building one takes ~0.1 s

    def loss(self, obs, actions, text=None, valid=None, generator: torch.Generator | None = None,
             next_obs=None) -> torch.Tensor:
        """DDPM loss on normalized actions; ``valid`` (B, Ta) masks padded actions."""
        x0 = self.action_norm.normalize(actions)
        o = self.obs_norm.normalize(obs)
        noise = torch.randn(x0.shape, generator=generator)
        k = torch.randint(0, self.diffusion.train_steps, (len(x0),), generator=generator)
        noisy = self.train_scheduler.add_noise(x0, noise, k)
        pred = self.net(noisy, k, o, text)
        target = x0 if self.diffusion.prediction == "sample" else noise
        return _masked_mean(((pred - target) ** 2).mean(-1), valid)

    @torch.no_grad()
    def predict(self, obs, text=None, *, steps: int | None = None, sampler: str | None = None,
                generator: torch.Generator | None = None, noise: torch.Tensor | None = None,
                guidance: float | None = None) -> torch.Tensor:
        """Sample an action sequence (B, Ta, Da) by denoising from Gaussian noise: ``noise``
        (B, Ta, Da) when given (each row drawn by its own episode's generator, so a batch of
        episodes from several callers samples what each would alone), else drawn here.
        ``guidance``: classifier-free guidance of a text policy (``guided``; None: the config's)."""
        guidance = self.diffusion.guidance if guidance is None else guidance
        key = (sampler or self.diffusion.sampler, steps or self.diffusion.inference_steps)
        if key not in self._samplers:  # set up once: its step() then reads it and changes nothing
            scheduler = make_scheduler(self.diffusion, key[0])
            scheduler.set_timesteps(key[1])
            self._samplers[key] = scheduler
        scheduler = self._samplers[key]
        o = self.obs_norm.normalize(obs)
        memory_text = text
        x = noise if noise is not None else torch.randn(
            (len(obs), self.net_cfg.action_horizon, self.net_cfg.action_dim), generator=generator)
        for k in scheduler.timesteps:
            pred = guided(self.net, x, k.expand(len(x)), o, memory_text, guidance)
            x = scheduler.step(pred, k, x, generator=generator).prev_sample
        return self.action_norm.unnormalize(x.clamp(-1, 1))


class MLPModel(BCModel):
    """Deterministic regressor on the same condition encoder (step token fixed at 0)."""

    kind = "mlp"

    def __init__(self, net_cfg: TransformerConfig) -> None:
        super().__init__(net_cfg)
        self.encoder = ConditionEncoder(net_cfg)
        self.head = nn.Sequential(nn.LayerNorm(net_cfg.emb), nn.Linear(net_cfg.emb, 4 * net_cfg.emb), nn.Mish(),
                                  nn.Linear(4 * net_cfg.emb, net_cfg.action_horizon * net_cfg.action_dim))

    def _forward(self, obs, text):
        o = self.obs_norm.normalize(obs)
        memory = self.encoder(torch.zeros(len(o), dtype=torch.long), o, text)
        return self.head(memory[:, 0]).view(len(o), self.net_cfg.action_horizon, self.net_cfg.action_dim)

    def loss(self, obs, actions, text=None, valid=None, generator=None, next_obs=None) -> torch.Tensor:
        return _masked_mean(((self._forward(obs, text) - self.action_norm.normalize(actions)) ** 2).mean(-1), valid)

    @torch.no_grad()
    def predict(self, obs, text=None, **_) -> torch.Tensor:
        return self.action_norm.unnormalize(self._forward(obs, text))


class CVAEModel(BCModel):
    """Conditional VAE baseline. The posterior encodes the observation history and the next
    observation into a latent; the decoder takes a latent (FiLM, as the text path of Block B)
    and the history. Acting samples the latent from the prior N(0, I). Loss = reconstruction
    + beta x KL (beta small keeps the latent informative; large collapses it to an MLP)."""

    kind = "cvae"

    def __init__(self, net_cfg: TransformerConfig, latent: int = 32, beta: float = 1e-3) -> None:
        super().__init__(net_cfg)
        self.latent, self.beta = latent, beta
        self.posterior = ConditionEncoder(dataclasses.replace(net_cfg, obs_horizon=net_cfg.obs_horizon + 1, text_dim=0))
        self.to_latent = nn.Linear(net_cfg.emb, 2 * latent)
        self.decoder = ConditionEncoder(dataclasses.replace(net_cfg, text_dim=latent))
        self.head = nn.Sequential(nn.LayerNorm(net_cfg.emb), nn.Linear(net_cfg.emb, 4 * net_cfg.emb), nn.Mish(),
                                  nn.Linear(4 * net_cfg.emb, net_cfg.action_horizon * net_cfg.action_dim))

    def _decode(self, o, z):
        memory = self.decoder(torch.zeros(len(o), dtype=torch.long), o, z)
        return self.head(memory[:, 0]).view(len(o), self.net_cfg.action_horizon, self.net_cfg.action_dim)

    def loss(self, obs, actions, text=None, valid=None, generator=None, next_obs=None) -> torch.Tensor:
        if next_obs is None:
            raise ValueError("the C-VAE trains on the next observation too: pass next_obs (B, Do)")
        o = self.obs_norm.normalize(obs)
        both = torch.cat([o, self.obs_norm.normalize(next_obs)[:, None]], dim=1)
        mu, logvar = self.to_latent(self.posterior(torch.zeros(len(o), dtype=torch.long), both)[:, 0]).chunk(2, -1)
        z = mu + torch.exp(0.5 * logvar) * torch.randn(mu.shape, generator=generator)
        recon = _masked_mean(((self._decode(o, z) - self.action_norm.normalize(actions)) ** 2).mean(-1), valid)
        kl = -0.5 * torch.mean(torch.sum(1 + logvar - mu**2 - logvar.exp(), dim=-1))
        return recon + self.beta * kl

    @torch.no_grad()
    def predict(self, obs, text=None, *, generator=None, **_) -> torch.Tensor:
        o = self.obs_norm.normalize(obs)
        z = torch.randn((len(o), self.latent), generator=generator)
        return self.action_norm.unnormalize(self._decode(o, z))


MODELS = {"diffusion": DiffusionModel, "mlp": MLPModel, "cvae": CVAEModel}
