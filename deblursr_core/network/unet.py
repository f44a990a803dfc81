"""The UNet backbone (after the authors' code), for any H x W: the input is padded to a multiple
of 2^levels inside and the output cropped back.

Encoder: stride-2 k x k convs + ReLU; bottleneck: residual blocks (3x3 conv, norm, ReLU, 3x3 conv,
norm, skip); decoder: stride-2 upsampling + ReLU with skip concatenation; a final 1x1 conv over
[decoder output, raw input] gives the d-dimensional per-pixel embedding.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from deblursr_core.network import layout_cpu
from deblursr_core.network.linear import matmul_last, mkldnn_has

__all__ = ['ResidualBlock', 'UNet', 'conv_relu']


_FUSED = mkldnn_has('_convolution_pointwise', '_convolution_transpose_pointwise')


def conv_relu(conv: nn.Conv2d | nn.ConvTranspose2d, x: torch.Tensor) -> torch.Tensor:
    """relu(conv(x)). At inference on a CPU in float32 (no autocast), through oneDNN's
    convolution with the ReLU as its post-op: the same numbers (bitwise, measured) without a
    second pass over the output; `default`'s last transposed convolution writes a 12 MB map at
    272 x 352, and its separate ReLU took 3.7 of its 207 ms (11.1 -> 9.8 ms for both)."""
    if not (
        _FUSED
        and x.device.type == 'cpu'
        and x.dtype == torch.float32
        and conv.weight.dtype == torch.float32
        and not torch.is_grad_enabled()
        and not torch.is_autocast_enabled('cpu')
        and isinstance(conv.padding, tuple)  # not 'same' / 'valid'
        and conv.padding_mode == 'zeros'
    ):
        return torch.relu(conv(x))
    args = (list(conv.padding), list(conv.stride), list(conv.dilation), conv.groups)
    if isinstance(conv, nn.ConvTranspose2d):
        padding, stride, dilation, groups = args
        return torch.ops.mkldnn._convolution_transpose_pointwise(
            x, conv.weight, conv.bias, padding, list(conv.output_padding), stride, dilation,
            groups, 'relu', [], '',
        )  # fmt: skip
    return torch.ops.mkldnn._convolution_pointwise(
        x, conv.weight, conv.bias, *args, 'relu', [], ''
    )


class ResidualBlock(nn.Module):
    def __init__(self, channels: int, norm: str = 'batch') -> None:
        super().__init__()
        use_norm = norm == 'batch'
        self.conv1 = nn.Conv2d(channels, channels, 3, padding=1, bias=not use_norm)
        self.conv2 = nn.Conv2d(channels, channels, 3, padding=1, bias=not use_norm)
        self.norm1 = nn.BatchNorm2d(channels) if use_norm else nn.Identity()
        self.norm2 = nn.BatchNorm2d(channels) if use_norm else nn.Identity()

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = torch.relu(self.norm1(self.conv1(x)))
        return x + self.norm2(self.conv2(y))


class _Up(nn.Module):
    """x2 upsampling: a transposed conv (the authors') or nearest resize + conv (no checkerboard,
    cheaper on a CPU), then ReLU, then the skip concatenated.

    At inference on a CPU the resize + 3x3 conv runs as one 2x2 conv on the input grid with four
    times the outputs: output pixel (2i + a, 2j + b) of a 3x3 conv over the nearest-upsampled y
    sees y's rows i - 1, i, i (a = 0) or i, i, i + 1 (a = 1), and the same for columns, so each
    of the four phases (a, b) is a 2x2 conv of y whose taps are sums of the 3x3 ones; zero
    padding of the upsampled grid is zero padding of y. The same sums in another order, 0.44x
    the arithmetic and no upsampled copy: `fast`'s two larger levels took 1.7 + 3.6 ms and take
    0.9 + 1.9 (260 x 346 input, one thread, AVX2).
    """

    def __init__(self, cin: int, cout: int, kernel: int, mode: str) -> None:
        super().__init__()
        self.mode = mode
        if mode == 'transpose':
            self.conv = nn.ConvTranspose2d(
                cin, cout, kernel, stride=2, padding=kernel // 2, output_padding=1
            )
        else:
            self.conv = nn.Conv2d(cin, cout, kernel, padding=kernel // 2)
        self._phases: tuple | None = None  # (weight version, data pointer, weight, bias)

    def forward(self, x: torch.Tensor, skip: torch.Tensor | None = None) -> torch.Tensor:
        if (
            self.mode != 'transpose'
            and self.conv.kernel_size == (3, 3)
            and not torch.is_grad_enabled()
            and x.device.type == 'cpu'
        ):
            return self._phased(x, skip)
        if self.mode != 'transpose':
            x = F.interpolate(x, scale_factor=2.0, mode='nearest')
        y = conv_relu(self.conv, x)
        return y if skip is None else torch.cat([y, skip], 1)

    def _phase_weights(self) -> tuple[torch.Tensor, torch.Tensor]:
        """The (4 cout, cin, 2, 2) phase kernels, phase 2a + b, and their bias; remade when the
        3x3 weights change (a new version counter or storage)."""
        weight, bias = self.conv.weight, self.conv.bias
        key = (weight._version, weight.data_ptr())
        if self._phases is None or self._phases[:2] != key:
            w = weight.detach()
            # taps over the upsampled grid's offsets -1, 0, +1 -> over y's: (a = 0) y[i - 1]
            # gets tap -1, y[i] taps 0 and +1; (a = 1) y[i] gets taps -1 and 0, y[i + 1] tap +1
            rows = (
                torch.stack([w[:, :, 0], w[:, :, 1] + w[:, :, 2]], 2),
                torch.stack([w[:, :, 0] + w[:, :, 1], w[:, :, 2]], 2),
            )
            phases = [
                torch.stack(
                    [r[..., 0], r[..., 1] + r[..., 2]]
                    if b == 0
                    else [r[..., 0] + r[..., 1], r[..., 2]],
                    3,
                )
                for r in rows
                for b in (0, 1)
            ]
            bias4 = None if bias is None else bias.detach().repeat(4)
            self._phases = (*key, torch.cat(phases, 0).contiguous(), bias4)
        return self._phases[2], self._phases[3]

    def _phased(self, x: torch.Tensor, skip: torch.Tensor | None) -> torch.Tensor:
        """relu(conv(upsample(x))) [+ skip] through the phase kernels, channels-last out."""
        weight, bias = self._phase_weights()
        b, _, h, w = x.shape
        cout = self.conv.out_channels
        # padding 1 on a 2x2 kernel: (h + 1) x (w + 1) outputs; phase a starts at row a
        grid = F.conv2d(x, weight, bias, padding=1)
        interleaved = layout_cpu.interleave_phases(grid, skip, cout)  # ReLU in the same pass
        if interleaved is not None:
            return interleaved
        grid = grid.relu_().permute(0, 2, 3, 1)
        total = cout + (0 if skip is None else skip.shape[1])
        out = torch.empty((b, h, 2, w, 2, total), dtype=grid.dtype, device=x.device)
        for a in (0, 1):
            for c in (0, 1):
                phase = 2 * a + c
                out[:, :, a, :, c, :cout] = grid[
                    :, a : a + h, c : c + w, phase * cout : (phase + 1) * cout
                ]
        flat = out.view(b, 2 * h, 2 * w, total)
        if skip is not None:
            flat[..., cout:] = skip.permute(0, 2, 3, 1)
        return flat.permute(0, 3, 1, 2)


class UNet(nn.Module):
    """(B, C_in, H, W) -> (B, out_dim, H, W) for any H, W."""

    def __init__(
        self,
        in_channels: int,
        out_dim: int,
        widths: tuple[int, ...] = (64, 128, 256, 512),
        kernel: int = 5,
        res_blocks: int = 2,
        norm: str = 'batch',
        up: str = 'transpose',
        decoder_out: int = 32,
    ) -> None:
        super().__init__()
        self.levels = len(widths)
        self.encoder = nn.ModuleList()
        previous = in_channels
        for width in widths:
            self.encoder.append(nn.Conv2d(previous, width, kernel, stride=2, padding=kernel // 2))
            previous = width
        self.bottleneck = nn.Sequential(
            *[ResidualBlock(previous, norm) for _ in range(res_blocks)]
        )
        self.decoder = nn.ModuleList()
        skips = list(widths[:-1])[::-1]  # skip widths, deepest first
        outs = [*skips, decoder_out]
        cin = previous
        for j, cout in enumerate(outs):
            self.decoder.append(_Up(cin, cout, kernel, up))
            cin = cout + (skips[j] if j < len(skips) else 0)
        self.project = nn.Conv2d(cin + in_channels, out_dim, 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        h, w = x.shape[-2:]
        multiple = 2**self.levels
        pad_h, pad_w = (-h) % multiple, (-w) % multiple
        padded = F.pad(x, (0, pad_w, 0, pad_h), mode='replicate') if pad_h or pad_w else x
        y = padded
        skips = []
        for conv in self.encoder:
            y = conv_relu(conv, y)
            skips.append(y)
        y = self.bottleneck(y)
        skips = skips[:-1][::-1]
        for j, up in enumerate(self.decoder):
            y = up(y, skips[j] if j < len(skips) else None)
        return self._project(y, padded)[..., :h, :w]

    def _project(self, y: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
        """The final 1x1 conv over [y, x]. At inference on channels-last tensors (the real-time
        model on a CPU) as two pixel-last products, without making the concatenation: torch's
        1x1 conv over it took a slow path and a layout copy there. The second is added into the
        first's result in place (`default` at 272 x 352: 13.6-16 -> 10 ms for both, against
        oneDNN's fused add into a new tensor; `fast`'s the same either way)."""
        channels_last = torch.channels_last
        if (
            torch.is_grad_enabled()
            or y.device.type != 'cpu'
            or not y.is_contiguous(memory_format=channels_last)
            or not x.is_contiguous(memory_format=channels_last)
        ):
            return self.project(torch.cat([y, x], 1))
        weight = self.project.weight.flatten(1)
        cy = y.shape[1]
        out = matmul_last(y.permute(0, 2, 3, 1), weight[:, :cy].contiguous(), self.project.bias)
        out = matmul_last(
            x.permute(0, 2, 3, 1), weight[:, cy:].contiguous(), add=out, in_place=True
        )
        return out.permute(0, 3, 1, 2)
