"""Serving a diffusion policy's predictions fast on a CPU: ONNX Runtime.

``accelerated(model)`` returns a ``FastDiffusion``: its ``predict`` has ``model.predict``'s
signature and results.

- **Deterministic sampling (DDIM)** runs as one ONNX graph per step count
  (``OnnxSampler``): the observation normalizer, every denoiser call, the diffusers DDIM
  scheduler's update between them (traced from ``DDIMScheduler.step`` itself, its alphas
  becoming constants of the graph) and the clamped, unnormalized actions. A prediction is one
  ONNX Runtime call, with no Python between its steps.
- **Any other sampler** (DDPM draws noise at every step) keeps the model's own loop, with its
  denoiser transformer in ONNX Runtime (``OnnxDenoiser``).

Measured on one core of the 2-core box, ``text.pt`` (batch 1, DDIM 3): see ``docs/design.md``
("Batched inference"). Without ``onnxruntime`` installed, or for a model that is not a
diffusion policy, ``accelerated`` returns the model as it is.
"""

from __future__ import annotations

import copy
import io
import threading
import warnings

import numpy as np
import torch
from torch import nn

from pdp.policy.models import guided, make_scheduler

INTRA_OP_THREADS = 1
"""A server runs one session per checkpoint beside the physics threads: one thread each."""


def _session(module: nn.Module, example: tuple, names: list[str]):
    """An ONNX Runtime session of ``module`` traced on ``example`` (inputs ``names``, output "out";
    the batch axis dynamic)."""
    import onnxruntime as ort

    buffer = io.BytesIO()
    # With gradients on: under no_grad torch runs its fused transformer-layer kernel, which has no
    # ONNX form (a sampler is traced on its first use, inside a no_grad prediction).
    with warnings.catch_warnings(), torch.enable_grad():
        warnings.simplefilter("ignore")  # the tracer's notes on constants (a fixed-shape mask, the timesteps)
        torch.onnx.export(module.eval(), example, buffer, input_names=names, output_names=["out"],
                          dynamic_axes={n: {0: "batch"} for n in [*names, "out"]}, opset_version=17, dynamo=False)
    options = ort.SessionOptions()
    options.intra_op_num_threads = INTRA_OP_THREADS
    options.inter_op_num_threads = 1
    return ort.InferenceSession(buffer.getvalue(), options, providers=["CPUExecutionProvider"])


def _feed(names: list[str], *tensors) -> dict[str, np.ndarray]:
    return {n: t.numpy().astype(np.int64 if t.dtype == torch.long else np.float32) for n, t in zip(names, tensors)}


class OnnxDenoiser(nn.Module):
    """``net(noisy, step, obs, text)`` of a ``DiffusionTransformer``, run by ONNX Runtime."""

    def __init__(self, net: nn.Module, cfg) -> None:
        super().__init__()
        self.uses_text = cfg.text_dim > 0
        example = (torch.zeros(1, cfg.action_horizon, cfg.action_dim), torch.zeros(1, dtype=torch.long),
                   torch.zeros(1, cfg.obs_horizon, cfg.obs_dim))
        self.names = ["noisy", "step", "obs"]
        if self.uses_text:
            example += (torch.zeros(1, cfg.text_dim),)
            self.names.append("text")
        self.session = _session(net, example, self.names)

    def forward(self, noisy: torch.Tensor, step: torch.Tensor, obs: torch.Tensor,
                text: torch.Tensor | None = None) -> torch.Tensor:
        inputs = (noisy, step, obs) + ((text,) if self.uses_text else ())
        return torch.from_numpy(self.session.run(None, _feed(self.names, *inputs))[0])


class _DDIMLoop(nn.Module):
    """What ``DiffusionModel.predict`` computes with DDIM, as one module to trace: normalize the
    observation, denoise through the scheduler's timesteps (``scheduler.step`` between the calls),
    clamp and unnormalize."""

    def __init__(self, model, steps: int, guidance: float = 1.0) -> None:
        super().__init__()
        self.model, self.guidance = model, guidance
        self.scheduler = make_scheduler(model.diffusion, "ddim")
        self.scheduler.set_timesteps(steps)

    def forward(self, noise: torch.Tensor, obs: torch.Tensor, text: torch.Tensor | None = None) -> torch.Tensor:
        m = self.model
        o = m.obs_norm.normalize(obs)
        x = noise
        zero = torch.zeros_like(noise[:, 0, 0], dtype=torch.long)  # (B,): the batch size stays dynamic
        for k in self.scheduler.timesteps:
            pred = guided(m.net, x, zero + int(k), o, text, self.guidance)
            x = self.scheduler.step(pred, int(k), x).prev_sample
        return m.action_norm.unnormalize(x.clamp(-1, 1))


class OnnxSampler:
    """A whole DDIM prediction of ``model`` with ``steps`` steps (and ``guidance``) in one ONNX
    Runtime call."""

    def __init__(self, model, steps: int, guidance: float = 1.0) -> None:
        cfg = model.net_cfg
        self.uses_text = cfg.text_dim > 0
        example = (torch.zeros(1, cfg.action_horizon, cfg.action_dim), torch.zeros(1, cfg.obs_horizon, cfg.obs_dim))
        self.names = ["noise", "obs"]
        if self.uses_text:
            example += (torch.zeros(1, cfg.text_dim),)
            self.names.append("text")
        self.session = _session(_DDIMLoop(model, steps, guidance), example, self.names)

    def __call__(self, noise: torch.Tensor, obs: torch.Tensor, text: torch.Tensor | None = None) -> torch.Tensor:
        inputs = (noise, obs) + ((text,) if self.uses_text else ())
        return torch.from_numpy(self.session.run(None, _feed(self.names, *inputs))[0])


class FastDiffusion:
    """A diffusion policy served by ONNX Runtime: ``predict`` as ``DiffusionModel.predict``."""

    kind = "diffusion"

    def __init__(self, model) -> None:
        self.model = copy.copy(model)  # the same parameters and normalizers; only the net is replaced
        self.model._modules = dict(model._modules)
        self.model._modules["net"] = OnnxDenoiser(model.net, model.net_cfg)
        self._source = model  # the torch model the fused samplers are traced from
        self.net_cfg, self.diffusion = model.net_cfg, model.diffusion
        self._samplers: dict[tuple[int, float], OnnxSampler] = {}
        self._lock = threading.Lock()

    @property
    def net(self) -> nn.Module:
        return self.model.net

    def eval(self) -> FastDiffusion:
        return self

    def sampler(self, steps: int, guidance: float = 1.0) -> OnnxSampler:
        """The fused DDIM graph of ``steps`` steps and ``guidance`` (traced on first use)."""
        with self._lock:
            if (steps, guidance) not in self._samplers:
                self._samplers[steps, guidance] = OnnxSampler(self._source, steps, guidance)
            return self._samplers[steps, guidance]

    @torch.no_grad()
    def predict(self, obs, text=None, *, steps: int | None = None, sampler: str | None = None,
                generator: torch.Generator | None = None, noise: torch.Tensor | None = None,
                guidance: float | None = None) -> torch.Tensor:
        guidance = self.diffusion.guidance if guidance is None else guidance
        if (sampler or self.diffusion.sampler) != "ddim":
            return self.model.predict(obs, text, steps=steps, sampler=sampler, generator=generator, noise=noise,
                                      guidance=guidance)
        if noise is None:
            noise = torch.randn((len(obs), self.net_cfg.action_horizon, self.net_cfg.action_dim), generator=generator)
        return self.sampler(steps or self.diffusion.inference_steps, guidance)(noise, obs, text)


def accelerated(model):
    """``model`` served by ONNX Runtime (``FastDiffusion``), or ``model`` itself where that does
    not apply (no onnxruntime, not a diffusion policy)."""
    if getattr(model, "kind", "") != "diffusion":
        return model
    try:
        import onnxruntime  # noqa: F401
    except ImportError:
        return model
    return FastDiffusion(model)
