"""Per-dimension range normalizer, an nn.Module so a checkpoint carries its statistics."""

from __future__ import annotations

import torch
from torch import nn


class RangeNormalizer(nn.Module):
    """Maps each dimension's [min, max] over the training data to [-1, 1]; a dimension that
    never changes is only shifted."""

    def __init__(self, size: int) -> None:
        super().__init__()
        self.register_buffer("lo", torch.full((size,), -1.0))
        self.register_buffer("hi", torch.full((size,), 1.0))

    @torch.no_grad()
    def fit(self, x: torch.Tensor) -> RangeNormalizer:
        """Fit on (N, ..., D) data."""
        flat = x.reshape(-1, x.shape[-1]).float()
        self.lo.copy_(flat.min(0).values)
        self.hi.copy_(flat.max(0).values)
        return self

    def _scale(self) -> tuple[torch.Tensor, torch.Tensor]:
        span = self.hi - self.lo
        half = torch.where(span > 1e-6, span / 2, torch.ones_like(span))
        return (self.hi + self.lo) / 2, half

    def normalize(self, x: torch.Tensor) -> torch.Tensor:
        mid, half = self._scale()
        return (x - mid) / half

    def unnormalize(self, y: torch.Tensor) -> torch.Tensor:
        mid, half = self._scale()
        return y * half + mid
