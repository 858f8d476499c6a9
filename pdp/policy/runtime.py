"""The denoiser in ONNX Runtime: what serves a diffusion policy's predictions fastest on a CPU.

``accelerated(model)`` exports a diffusion policy's denoiser transformer (``model.net``) to ONNX
and puts an ONNX Runtime session (one intra-op thread) in its place; everything around it (the
normalizers, the diffusers scheduler, the noise) stays torch. Measured on one core of the
2-core box, ``text.pt``: 0.79 ms per denoiser call against torch's 2.50 ms (the outputs agree
within 1e-6), so a DDIM-3 prediction costs about 3 ms instead of 6-9. Without ``onnxruntime``
installed, or for a model that is not a diffusion policy, the model is returned as it is.
"""

from __future__ import annotations

import copy
import io
import warnings

import numpy as np
import torch
from torch import nn


class OnnxDenoiser(nn.Module):
    """``net(noisy, step, obs, text)`` of a ``DiffusionTransformer``, run by ONNX Runtime."""

    def __init__(self, net: nn.Module, cfg) -> None:
        super().__init__()
        import onnxruntime as ort

        self.uses_text = cfg.text_dim > 0
        example = (torch.zeros(1, cfg.action_horizon, cfg.action_dim), torch.zeros(1, dtype=torch.long),
                   torch.zeros(1, cfg.obs_horizon, cfg.obs_dim))
        names = ["noisy", "step", "obs"]
        if self.uses_text:
            example += (torch.zeros(1, cfg.text_dim),)
            names.append("text")
        buffer = io.BytesIO()
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # the exporter's notes on tracing a fixed-shape mask
            torch.onnx.export(net.eval(), example, buffer, input_names=names, output_names=["out"],
                              dynamic_axes={n: {0: "batch"} for n in [*names, "out"]}, opset_version=17, dynamo=False)
        options = ort.SessionOptions()
        options.intra_op_num_threads = 1  # a server runs one of these per checkpoint beside the physics threads
        options.inter_op_num_threads = 1
        self.session = ort.InferenceSession(buffer.getvalue(), options, providers=["CPUExecutionProvider"])
        self.names = names

    def forward(self, noisy: torch.Tensor, step: torch.Tensor, obs: torch.Tensor,
                text: torch.Tensor | None = None) -> torch.Tensor:
        feed = {"noisy": noisy.numpy().astype(np.float32), "step": step.numpy().astype(np.int64),
                "obs": obs.numpy().astype(np.float32)}
        if self.uses_text:
            feed["text"] = text.numpy().astype(np.float32)
        return torch.from_numpy(self.session.run(None, feed)[0])


def accelerated(model):
    """A copy of ``model`` whose denoiser runs in ONNX Runtime (``OnnxDenoiser``), or ``model``
    itself where that does not apply (no onnxruntime, not a diffusion policy)."""
    if getattr(model, "kind", "") != "diffusion":
        return model
    try:
        import onnxruntime  # noqa: F401
    except ImportError:
        return model
    fast = copy.copy(model)  # the same parameters and normalizers; only the net is replaced
    fast._modules = dict(model._modules)
    fast._modules["net"] = OnnxDenoiser(model.net, model.net_cfg)
    return fast
