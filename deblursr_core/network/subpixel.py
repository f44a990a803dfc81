"""The sub-pixel head (``head_grid='subpixel'``): the real-time head for a coarse backbone.

Every backbone pixel predicts the representation's parameters of the s x s output pixels it
covers, from its backbone features and the full-resolution input of exactly those pixels, laid
out as channels (space-to-depth). The per-pixel parameters still see pixel-exact events, as with
a full-resolution input skip, but no full-resolution feature map is ever made: every matrix
product runs on the coarse grid and the only full-resolution passes are the input's layout change
and the parameters' way back (depth-to-space), into the (B, P, H, W) planes the renderer reads.

    x = relu(W_f features + W_in s2d(input) + b)     (per backbone pixel, hidden width D)
    x = relu(x + fc2(relu(fc1(x))))                  (depth times)
    params = d2s(W_out x)                 (s*s*P -> P per output pixel; zero-initialized)

A super-resolution head (``out_scale`` S = s * r > s) predicts, besides those parameters of its
s x s input pixels, a residual for each of the S x S output pixels they cover (``fine``, P + 1
channels, zero-initialized): the model adds it to the input grid's parameters interpolated to the
output grid, and takes the extra channel as a residual on the bicubic frame. At initialization it
renders what the deblurring model it starts from renders with its parameters interpolated.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from deblursr_core.network import layout_cpu
from deblursr_core.network.head import ResidualMLP
from deblursr_core.network.linear import linear_last, matmul_last

__all__ = ['SubpixelHead', 'depth_to_space', 'space_to_depth_last']


def space_to_depth_last(x: torch.Tensor, scale: int, mode: str = 'constant') -> torch.Tensor:
    """(B, C, H, W), any memory format -> (B, ceil(H/s), ceil(W/s), s*s*C) pixel-last, channel
    index (dy * s + dx) * C + c. The input is padded at the bottom and right to a multiple of s
    (``mode``: 'constant' zeros, or 'replicate')."""
    b, c, h, w = x.shape
    pad_h, pad_w = -h % scale, -w % scale
    if pad_h or pad_w:
        x = F.pad(x, (0, pad_w, 0, pad_h), mode=mode)
    hb, wb = x.shape[-2] // scale, x.shape[-1] // scale
    last = x.permute(0, 2, 3, 1)  # a view when x is channels_last
    blocks = last.reshape(b, hb, scale, wb, scale, c).permute(0, 1, 3, 2, 4, 5)
    return blocks.reshape(b, hb, wb, scale * scale * c)


def depth_to_space(cells: torch.Tensor, out_hw: tuple[int, int]) -> torch.Tensor:
    """(B, Hb, Wb, s, s, P) cells (output pixel (hb * s + dy, wb * s + dx), its P parameters
    contiguous, as the fused CPU renderer reads them) -> (B, P, H, W) planes cropped to
    ``out_hw``: a view of the same memory when s = 1, else one contiguous copy."""
    b, hb, wb, s, _, p = cells.shape
    if s == 1:
        # a reshape, not indexing [..., 0, 0, :]: its gradient is a view, not a zero-filled copy
        planes = cells.reshape(b, hb, wb, p).permute(0, 3, 1, 2)
    else:
        planes = cells.permute(0, 5, 1, 3, 2, 4).reshape(b, p, hb * s, wb * s)
    h, w = out_hw
    if planes.shape[-2:] != (h, w):
        planes = planes[..., :h, :w]
    return planes if s == 1 else planes.contiguous()


class SubpixelHead(nn.Module):
    """(B, d, Hb, Wb) features + full-resolution input groups -> (B, Hb, Wb, s, s, P) raw
    parameters: cell (hb, wb, dy, dx) holds input pixel (hb * s + dy, wb * s + dx); with
    ``out_scale`` S > s also the (B, Hb, Wb, S, S, P + 1) residuals of the output pixels."""

    def __init__(
        self,
        feature_dim: int,
        input_channels: int,
        hidden: int,
        out_channels: int,
        depth: int,
        scale: int,
        out_scale: int | None = None,
    ) -> None:
        super().__init__()
        self.scale = scale
        self.out_scale = scale if out_scale is None else out_scale
        self.input_channels = input_channels
        self.features = nn.Conv2d(feature_dim, hidden, 1)
        self.inputs = nn.Conv2d(scale * scale * input_channels, hidden, 1)
        self.blocks = nn.ModuleList([ResidualMLP(hidden) for _ in range(depth)])
        self.out = nn.Conv2d(hidden, out_channels * scale * scale, 1)
        # Zero output layer: every raw parameter starts at 0, the identity rendering.
        nn.init.zeros_(self.out.weight)
        nn.init.zeros_(self.out.bias)
        self.fine = None
        if self.out_scale > scale:
            self.fine = nn.Conv2d(hidden, (out_channels + 1) * self.out_scale**2, 1)
            nn.init.zeros_(self.fine.weight)
            nn.init.zeros_(self.fine.bias)

    def _input_weight(self, start: int, stop: int) -> torch.Tensor:
        """The columns of the input weight that read input channels [start, stop) at every
        sub-pixel position, in space_to_depth_last's order."""
        c, s2 = self.input_channels, self.scale * self.scale
        index = (
            torch.arange(s2, device=self.inputs.weight.device)[:, None] * c
            + torch.arange(start, stop, device=self.inputs.weight.device)[None, :]
        ).reshape(-1)
        return self.inputs.weight.flatten(1)[:, index]

    def forward(
        self,
        features: torch.Tensor,
        groups: list[tuple[torch.Tensor, str, bool]],
        event_cells: layout_cpu.EventCells | None = None,
    ) -> torch.Tensor | tuple[torch.Tensor, torch.Tensor]:
        """``groups``: the full-resolution input split as (B, C_g, H, W) tensors in input channel
        order, each with its padding mode and whether log1p applies (done on the laid-out copy);
        each group is laid out and multiplied on its own, so the input is never concatenated at
        full resolution. ``event_cells``: a log1p group's non-empty cells already laid out at
        CPU inference (``layout_cpu.pooled_input_and_cells``), used where they are its own."""
        s = self.scale
        # both layers' biases with the features' product: every input group then adds its
        # product to x in place
        bias = self.features.bias + self.inputs.bias
        x = matmul_last(features.permute(0, 2, 3, 1), self.features.weight.flatten(1), bias)
        start = 0
        for i, (tensor, mode, log1p) in enumerate(groups):
            stop = start + tensor.shape[1]
            last = i == len(groups) - 1
            weight = self._input_weight(start, stop)
            if log1p and mode == 'constant':
                # the event group at inference on a CPU: one update per non-empty cell
                summed = layout_cpu.sparse_log1p_product(
                    tensor, s, weight, x, relu=last, cells=event_cells
                )
                if summed is not None:
                    x, start = summed, stop
                    continue
            # a dense event group on a CPU: layout and log1p in one compiled pass
            cells = (
                layout_cpu.space_to_depth_log1p(tensor, s)
                if log1p and mode == 'constant'
                else None
            )
            if cells is None and not log1p:  # the frame group on a CPU: one compiled pass
                cells = layout_cpu.space_to_depth(tensor, s, mode)
            if cells is None:
                cells = space_to_depth_last(tensor, s, mode)
                if log1p:  # in place on the laid-out copy (s > 1 always copies)
                    cells = cells.log1p_() if s > 1 and not cells.requires_grad else cells.log1p()
            x = matmul_last(cells, weight, relu=last, add=x, in_place=True)
            start = stop
        for block in self.blocks:
            x = block(x)
        cells = linear_last(x, self.out).unflatten(-1, (s, s, -1))
        if self.fine is None:
            return cells
        so = self.out_scale
        return cells, linear_last(x, self.fine).unflatten(-1, (so, so, -1))
