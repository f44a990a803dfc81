"""The per-pixel head: coordinate embedding + residual MLP regressing the representation's
parameters.

    x = relu(feature [+ skip] + Linear(2 -> d)(coords))
    x = relu(x + Linear(relu(Linear(x))))      (head_depth times)
    params = Linear(d -> P)(x)                 (zero-initialized: the identity rendering at init)

The layers are stored as 1x1 convolutions (the checkpoint format) but run as matrix products on
pixel-last (B, H, W, C) views: one GEMM per layer, in-place activations, and no layout copy when
the features are in channels_last memory (as a channels_last model produces them). The output is
pixel-last (B, H, W, P): each pixel's parameters contiguous, as the fused CPU renderer reads them.

The coordinate weights start at zero too (see ``__init__``).
"""

from __future__ import annotations

import torch
from torch import nn

from deblursr_core.network.linear import linear_last

__all__ = ['PixelHead', 'ResidualMLP']


class ResidualMLP(nn.Module):
    """One residual block of a per-pixel MLP, pixel-last: x -> relu(x + fc2(relu(fc1(x))))."""

    def __init__(self, dim: int) -> None:
        super().__init__()
        self.fc1 = nn.Conv2d(dim, dim, 1)
        self.fc2 = nn.Conv2d(dim, dim, 1)

    def forward(self, x_last: torch.Tensor) -> torch.Tensor:
        hidden = linear_last(x_last, self.fc1, relu=True)
        return linear_last(hidden, self.fc2, relu=True, add=x_last)


class PixelHead(nn.Module):
    """(B, d, H, W) features + (1 or B, 2, H, W) coordinates [+ (B, d, H, W) skip features]
    -> (B, H, W, P) raw parameters, pixel-last."""

    def __init__(self, dim: int, out_channels: int, depth: int) -> None:
        super().__init__()
        self.coords = nn.Conv2d(2, dim, 1)
        self.blocks = nn.ModuleList([ResidualMLP(dim) for _ in range(depth)])
        self.out = nn.Conv2d(dim, out_channels, 1)
        # Zero output layer: every raw parameter starts at 0, which the representation maps to
        # the blurry frame at every t (slopes 0, identity kernel, equal segments).
        nn.init.zeros_(self.out.weight)
        nn.init.zeros_(self.out.bias)
        # Zero coordinate weights: a model trained only on its feature grid (where 'local'
        # offsets are all 0) super-resolves by interpolating features, not by untrained noise.
        nn.init.zeros_(self.coords.weight)

    def forward(
        self,
        features: torch.Tensor,
        coords: torch.Tensor,
        skip: torch.Tensor | None = None,
        planes: bool = False,
    ) -> torch.Tensor:
        """``planes``: return (B, P, H, W) instead, the output layer computed channel-first (one
        batched GEMM on the transposed pixel-last activations): no transposing copy of the
        P-channel output, forward or backward, as permuting (B, H, W, P) would need."""
        x = linear_last(coords.permute(0, 2, 3, 1), self.coords)  # (1 or B, H, W, d)
        x = x + features.permute(0, 2, 3, 1)  # broadcast over the batch; a new tensor
        if skip is not None:
            x += skip.permute(0, 2, 3, 1)
        x = x.relu_()
        for block in self.blocks:
            x = block(x)
        if not planes:
            return linear_last(x, self.out)
        b, h, w, d = x.shape
        weight = self.out.weight.flatten(1)  # (P, d)
        out = torch.baddbmm(
            self.out.bias[:, None],
            weight.expand(b, -1, -1),
            x.reshape(b, h * w, d).transpose(1, 2),
        )
        return out.view(b, -1, h, w)
