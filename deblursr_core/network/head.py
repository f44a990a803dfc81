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

At CPU inference (float32, no autograd, no autocast) the MLP runs a few rows of pixels at a time
(``_forward_rows``): each chunk's activations stay in the cache through every layer, updated in
place, and the output layer writes straight into the result. Over whole frames each layer made a
new (pixels x 64) tensor of 23 MB at 260 x 346, which the allocator maps fresh on every call (a
page fault every 4 kB: 22 k a call), and the output layer's 190 columns ran 2x slower in the GEMM
than 192: its weights are padded to a multiple of 16 there. ``default``'s head at 260 x 346, one
thread, on the network's own features: 167 -> 100 ms (paired, docs/PERFORMANCE.md).
``forward_chunks`` hands each chunk's output over channel-first instead, for the fused renderer
to take while it is in the cache (`default`'s whole deblur on one thread 0.96x).
"""

from __future__ import annotations

from collections.abc import Callable, Iterator

import torch
from torch import nn

from deblursr_core.errors import InputError
from deblursr_core.network.linear import linear_last

__all__ = ['ROW_PIXELS', 'PixelHead', 'ResidualMLP', 'padded_width']

# pixels a chunk of the row-wise inference holds (whole rows, at least one): 64 channels of 1,536
# float32 pixels are 384 kB, in a core's L2 with the hidden layer's
ROW_PIXELS = 1536
_PAD = 16  # output columns padded to a multiple of this in the row-wise GEMM


def padded_width(channels: int) -> int:
    """The row-wise inference's output width for ``channels`` parameters (``PixelHead(out=)``)."""
    return -(-channels // _PAD) * _PAD


def _chunk_rows(width: int) -> int:
    """Rows of pixels in a chunk of the row-wise CPU inference (whole rows, at least one)."""
    return max(1, ROW_PIXELS // width)


def _cpu_inference(features: torch.Tensor) -> bool:
    """Whether the head runs its row-wise CPU inference on ``features``: float32 on the CPU,
    no autograd, no autocast."""
    return (
        features.device.type == 'cpu'
        and features.dtype == torch.float32
        and not torch.is_grad_enabled()
        and not torch.is_autocast_enabled('cpu')
    )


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
        self._packed: tuple | None = None  # (key of the weights, their row-wise layout)

    def forward(
        self,
        features: torch.Tensor,
        coords: torch.Tensor,
        skip: torch.Tensor | None = None,
        planes: bool = False,
        out: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """``planes``: return (B, P, H, W) instead, the output layer computed channel-first (one
        batched GEMM on the transposed pixel-last activations): no transposing copy of the
        P-channel output, forward or backward, as permuting (B, H, W, P) would need. ``out``: a
        (B, H, W, padded_width(P)) float32 buffer for the row-wise CPU inference's result (a
        view of it is returned), pixel-last only."""
        if _cpu_inference(features):
            return self._forward_rows(features, coords, skip, planes, out)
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

    def _packed_weights(self) -> tuple:
        """Every layer as (in, out) matrices for x @ W, the output layer's padded with zero
        columns to ``padded_width``; remade when a weight changes (version counter or storage)."""
        params = [self.coords.weight, self.coords.bias]
        for block in self.blocks:
            params += [block.fc1.weight, block.fc1.bias, block.fc2.weight, block.fc2.bias]
        params += [self.out.weight, self.out.bias]
        key = tuple((t._version, t.data_ptr()) for t in params)
        if self._packed is None or self._packed[0] != key:
            mats = [
                t.detach().flatten(1).t().contiguous() if t.dim() > 1 else t.detach()
                for t in params
            ]
            out_w, out_b = mats[-2], mats[-1]
            width = padded_width(out_w.shape[1])
            padded_w = out_w.new_zeros(out_w.shape[0], width)
            padded_w[:, : out_w.shape[1]] = out_w
            padded_b = out_b.new_zeros(width)
            padded_b[: out_b.shape[0]] = out_b
            blocks = [tuple(mats[2 + 4 * i : 6 + 4 * i]) for i in range(len(self.blocks))]
            # the output layer channel-first for forward_chunks: (P, d) and its bias as a column
            channel_first = (out_w.t().contiguous(), out_b[:, None].contiguous())
            self._packed = (key, (mats[0], mats[1], blocks, padded_w, padded_b, channel_first))
        return self._packed[1]

    def forward_chunks(
        self,
        features: torch.Tensor,
        coords: torch.Tensor,
        skip: torch.Tensor | None,
        sink: Callable[[int, int, int, torch.Tensor], None],
    ) -> None:
        """``forward`` at CPU inference (float32, no autograd, no autocast) handed over a chunk
        of rows at a time, channel-first: ``sink(i, r0, r1, planes)`` with image i's rows r0 ..
        r1 - 1 as planes (P, r1 - r0, W), one buffer reused for every chunk. Its consumer (the
        fused renderer, ``render_cpu.render_planes``) reads them while they are in the cache:
        ``default``'s 190 parameters a pixel are never written out whole (69 MB at 260 x 346)
        nor read back pixel by pixel. The output layer is one GEMM a chunk, (P, d) x (d, m),
        the same products as ``forward``'s up to float32 rounding."""
        if not _cpu_inference(features):
            raise InputError('forward_chunks is the CPU float32 inference path (no autograd)')
        *_, (weight, bias) = self._packed_weights()
        w = features.shape[-1]
        channels = weight.shape[0]
        planes = features.new_empty(channels * _chunk_rows(w) * w)
        for i, r0, r1, x in self._hidden_chunks(features, coords, skip):
            m = (r1 - r0) * w
            chunk = planes[: channels * m].view(channels, m)
            torch.addmm(bias, weight, x.t(), out=chunk)
            sink(i, r0, r1, chunk.view(channels, r1 - r0, w))

    def _forward_rows(
        self,
        features: torch.Tensor,
        coords: torch.Tensor,
        skip: torch.Tensor | None,
        planes: bool,
        out: torch.Tensor | None,
    ) -> torch.Tensor:
        """``forward`` a chunk of rows at a time (module docstring): the same arithmetic up to
        float32 rounding (the biases are added in another order)."""
        *_, out_w, out_b, _ = self._packed_weights()
        b, _, h, w = features.shape
        channels = self.out.out_channels
        width = out_w.shape[1]
        if planes:
            result = features.new_empty(b, channels, h, w)
        elif out is None:
            result = features.new_empty(b, h, w, width)
        else:
            if (
                out.shape != (b, h, w, width)
                or out.dtype != torch.float32
                or not out.is_contiguous()
            ):
                raise InputError(
                    f'out must be a contiguous float32 {(b, h, w, width)}, got {tuple(out.shape)}'
                )
            result = out
        chunk_out = features.new_empty(_chunk_rows(w) * w, width) if planes else None
        for i, r0, r1, x in self._hidden_chunks(features, coords, skip):
            m = (r1 - r0) * w
            if planes:
                o = torch.addmm(out_b, x, out_w, out=chunk_out[:m])
                result[i, :, r0:r1].copy_(o[:, :channels].t().view(channels, r1 - r0, w))
            else:
                torch.addmm(out_b, x, out_w, out=result[i, r0:r1].view(m, width))
        return result if planes else result[..., :channels]

    def _hidden_chunks(
        self, features: torch.Tensor, coords: torch.Tensor, skip: torch.Tensor | None
    ) -> Iterator[tuple[int, int, int, torch.Tensor]]:
        """The row-wise inference's last hidden activations, (i, r0, r1, x): image i's rows r0 ..
        r1 - 1 as x (m, d), pixel-last, in one buffer reused for every chunk."""
        coords_w, coords_b, blocks, *_ = self._packed_weights()
        b, d, h, w = features.shape
        rows = _chunk_rows(w)
        x_buf = features.new_empty(rows * w, d)
        hidden_buf = features.new_empty(rows * w, d)
        feature_last = features.permute(0, 2, 3, 1)
        coords_last = coords.permute(0, 2, 3, 1)
        skip_last = None if skip is None else skip.permute(0, 2, 3, 1)
        # where the feature grid is the output grid the coordinates are exact zeros
        # (coordinate_grid), and their product adds nothing: x = features + bias in one pass
        # (the copy, the bias and the K = 2 product were 3 of `default`'s 208 ms)
        still = not bool(coords.any())
        for i in range(b):
            c = min(i, coords_last.shape[0] - 1)  # coordinates broadcast over the batch
            for r0 in range(0, h, rows):
                r1 = min(h, r0 + rows)
                m = (r1 - r0) * w
                x = x_buf[:m]
                if still and skip_last is None:
                    torch.add(feature_last[i, r0:r1], coords_b, out=x.view(r1 - r0, w, d)).relu_()
                else:
                    x.view(r1 - r0, w, d).copy_(feature_last[i, r0:r1])
                    if skip_last is not None:
                        x.view(r1 - r0, w, d).add_(skip_last[i, r0:r1])
                    x.add_(coords_b)
                    if not still:
                        x.addmm_(coords_last[c, r0:r1].reshape(m, -1), coords_w)
                    x.relu_()
                for w1, b1, w2, b2 in blocks:
                    hidden = torch.addmm(b1, x, w1, out=hidden_buf[:m]).relu_()
                    x.add_(b2).addmm_(hidden, w2).relu_()
                yield i, r0, r1, x
