"""The per-pixel head: coordinate embedding + residual MLP regressing the representation's
parameters (1x1 convolutions, so it runs on any grid and in channels_last).

    x = relu(feature + Linear(2 -> d)(coords))
    x = relu(x + Linear(relu(Linear(x))))      (head_depth times)
    params = Linear(d -> P)(x)                 (zero-initialized: the identity rendering at init)

The coordinate weights start at zero too (see ``__init__``).
"""

from __future__ import annotations

import torch
from torch import nn

__all__ = ['PixelHead']


class _Block(nn.Module):
    def __init__(self, dim: int) -> None:
        super().__init__()
        self.fc1 = nn.Conv2d(dim, dim, 1)
        self.fc2 = nn.Conv2d(dim, dim, 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return torch.relu(x + self.fc2(torch.relu(self.fc1(x))))


class PixelHead(nn.Module):
    """(B, d, H, W) features + (1 or B, 2, H, W) coordinates -> (B, P, H, W) raw parameters."""

    def __init__(self, dim: int, out_channels: int, depth: int) -> None:
        super().__init__()
        self.coords = nn.Conv2d(2, dim, 1)
        self.blocks = nn.Sequential(*[_Block(dim) for _ in range(depth)])
        self.out = nn.Conv2d(dim, out_channels, 1)
        # Zero output layer: every raw parameter starts at 0, which the representation maps to
        # the blurry frame at every t (slopes 0, identity kernel, equal segments).
        nn.init.zeros_(self.out.weight)
        nn.init.zeros_(self.out.bias)
        # Zero coordinate weights: a model trained only on its feature grid (where 'local'
        # offsets are all 0) super-resolves by interpolating features, not by untrained noise.
        nn.init.zeros_(self.coords.weight)

    def forward(self, features: torch.Tensor, coords: torch.Tensor) -> torch.Tensor:
        x = torch.relu(features + self.coords(coords))
        return self.out(self.blocks(x))
