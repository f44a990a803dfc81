"""DeblurSRNet: UNet backbone + coordinate embedding + per-pixel head + the representation.

``forward`` = ``predict`` (network -> per-pixel parameters on the output grid) then ``render``
(parameters -> frames at any timestamps); the two halves are public so that a caller can predict
once and render many timestamps in chunks.
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn

from deblursr_core.errors import ConfigError, InputError
from deblursr_core.network import layout_cpu
from deblursr_core.network.config import ModelConfig
from deblursr_core.network.head import PixelHead
from deblursr_core.network.linear import matmul_last
from deblursr_core.network.subpixel import SubpixelHead, depth_to_space
from deblursr_core.network.unet import UNet
from deblursr_core.polynomial import render_polynomial
from deblursr_core.spiking import keypoints_from_logits, render_spikes
from deblursr_core.voxel import BinnedEvents

__all__ = [
    'PRECISIONS',
    'DeblurSRNet',
    'NetworkBase',
    'Representation',
    'autocast_dtype_for',
    'check_network_inputs',
    'coordinate_grid',
    'output_frame',
]

# The autocast dtype of each precision (`deblursr train --precision`, `Deblurrer(precision=)`).
# bfloat16 keeps float32's range, so training needs no loss scaling (float16 would);
# docs/PERFORMANCE.md, "Training on the CPU", has the measured speeds.
PRECISIONS: dict[str, torch.dtype | None] = {'fp32': None, 'bf16': torch.bfloat16}


def autocast_dtype_for(precision: str) -> torch.dtype | None:
    """The autocast dtype of a precision name, or a ConfigError naming the choices."""
    if precision not in PRECISIONS:
        raise ConfigError(f'precision must be one of {sorted(PRECISIONS)}, got {precision!r}')
    return PRECISIONS[precision]


@dataclass
class Representation:
    """Per-pixel parameters on the output grid (B, ., Ho, Wo), ready to render."""

    blurry: torch.Tensor  # (B, 1, Ho, Wo): the blurry frame on the output grid
    keypoints: torch.Tensor | None = None  # (B, n+1, Ho, Wo)   spike
    slopes: torch.Tensor | None = None  # (B, n, k*k, Ho, Wo)  spike
    intercepts: torch.Tensor | None = None  # (B, n, k*k, Ho, Wo)  spike
    coefficients: torch.Tensor | None = None  # (B, D, Ho, Wo)   poly
    # (B, 1, Ho, Wo), super-resolution models (sr_scale > 1): the predicted residual on the
    # bicubic frame, already in ``blurry``; kept so that a caller who swaps the normalization
    # target (a denoised frame) can add it again
    detail: torch.Tensor | None = None


def coordinate_grid(
    out_hw: tuple[int, int], grid_hw: tuple[int, int], like: torch.Tensor
) -> torch.Tensor:
    """(1, 2, Ho, Wo) coordinates (y, x) of the output pixel centres: the offset from the nearest
    pixel centre of the ``grid_hw`` feature grid, in units of half a feature pixel ([-1, 1]). It
    is zero when the grids coincide and tells the head where between features a super-resolved
    pixel lies, whatever the image size (the authors' absolute [-1, 1] image position ties the
    head to one image size).
    """
    axes = []
    for size_out, size_grid in zip(out_hw, grid_hw, strict=True):
        index = torch.arange(size_out, device=like.device, dtype=torch.int64)
        # Feature-grid position of the output centre, times 2*size_out to stay in integers:
        # (i + 1/2) * size_grid / size_out - 1/2. Exact zeros when the grids coincide.
        twice = 2 * size_out
        numerator = (2 * index + 1) * size_grid - size_out
        nearest = torch.div(numerator + size_out, twice, rounding_mode='floor')
        axes.append((numerator - nearest * twice).double() / size_out)
    yy, xx = torch.meshgrid(axes[0], axes[1], indexing='ij')
    return torch.stack([yy, xx], 0).unsqueeze(0).to(like.dtype)


def check_network_inputs(
    cfg: ModelConfig, blurry: torch.Tensor, voxel: torch.Tensor, scale: int
) -> None:
    """The tensors every network of the project takes: blurry (B, 1, H, W), voxel (B, 2m, H, W)
    with m = cfg.bins, a positive integer scale; else an InputError naming the shape."""
    if blurry.dim() != 4 or blurry.shape[1] != 1:
        raise InputError(f'blurry must be (B, 1, H, W), got shape {tuple(blurry.shape)}')
    expected = (blurry.shape[0], cfg.event_channels, *blurry.shape[2:])
    if tuple(voxel.shape) != expected:
        raise InputError(
            f'voxel must be {expected} (2 x bins={cfg.bins} channels), '
            f'got shape {tuple(voxel.shape)}'
        )
    if not isinstance(scale, int) or isinstance(scale, bool) or scale < 1:
        raise InputError(f'scale must be a positive integer, got {scale!r}')


def output_frame(blurry: torch.Tensor, scale: int) -> torch.Tensor:
    """The blurry frame on the output grid, as a representation holds it: bicubic and clipped to
    [0, 1] when super-resolving, else itself."""
    if scale == 1:
        return blurry
    out_hw = (blurry.shape[-2] * scale, blurry.shape[-1] * scale)
    return F.interpolate(blurry, out_hw, mode='bicubic', align_corners=False).clamp(0.0, 1.0)


class NetworkBase(nn.Module):
    """What every network behind ``Deblurrer`` shares: its config, the mixed-precision setting,
    the parameter count and the output grid of the blurry frame."""

    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__()
        self.cfg = cfg
        # Mixed precision (a run-time setting, not part of the weights): None, or the dtype the
        # network runs in under torch.autocast (Deblurrer's precision, `deblursr train
        # --precision bf16`). Representations are decoded and rendered in float32 either way.
        self.autocast_dtype: torch.dtype | None = None

    @property
    def parameter_count(self) -> int:
        return sum(p.numel() for p in self.parameters())

    output_frame = staticmethod(output_frame)

    def _autocast(self, device: torch.device) -> contextlib.AbstractContextManager:
        if self.autocast_dtype is None:
            return contextlib.nullcontext()
        return torch.autocast(device.type, dtype=self.autocast_dtype)


class DeblurSRNet(NetworkBase):
    """The DeblurSR network (or the polynomial baseline) for any input size."""

    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__(cfg)
        self.taps = cfg.kernel_size * cfg.kernel_size
        if cfg.representation == 'poly':
            self.n_params = cfg.poly_degree
        else:
            widths = cfg.n_segments if cfg.keypoints == 'auto' else 0
            self.n_params = widths + 2 * cfg.n_segments * self.taps
        self.backbone = UNet(
            cfg.input_channels,
            cfg.feature_dim,
            widths=cfg.unet_widths,
            kernel=cfg.unet_kernel,
            res_blocks=cfg.unet_res_blocks,
            norm=cfg.unet_norm,
            up=cfg.unet_up,
            decoder_out=cfg.decoder_out,
        )
        if cfg.head_grid == 'subpixel':
            self.head = SubpixelHead(
                cfg.feature_dim,
                cfg.input_channels,
                cfg.head_hidden or cfg.feature_dim,
                self.n_params,
                cfg.head_depth,
                cfg.backbone_scale,
                cfg.backbone_scale * cfg.sr_scale,
            )
        else:
            self.head = PixelHead(cfg.feature_dim, self.n_params, cfg.head_depth)
        # The authors' last 1x1 conv sees the raw input at full resolution; with a coarse backbone
        # (backbone_scale > 1) this projection gives the head the same pixel-exact view.
        self.skip = nn.Conv2d(cfg.input_channels, cfg.feature_dim, 1) if cfg.input_skip else None

    def _check_inputs(self, blurry: torch.Tensor, voxel: torch.Tensor, scale: int) -> None:
        check_network_inputs(self.cfg, blurry, voxel, scale)

    def predict(
        self,
        blurry: torch.Tensor,
        voxel: torch.Tensor,
        scale: int = 1,
        keypoints: torch.Tensor | None = None,
    ) -> Representation:
        """Run backbone and head; returns the parameters on the (H*scale, W*scale) grid."""
        cfg = self.cfg
        self._check_inputs(blurry, voxel, scale)
        if cfg.keypoints == 'auto' and keypoints is not None:
            raise InputError("keypoints are predicted (keypoints='auto'): do not pass them")
        h, w = blurry.shape[-2:]
        out_hw = (h * scale, w * scale)
        with self._autocast(blurry.device):
            raw, grid_hw, keypoints = self._raw(blurry, voxel, scale, keypoints)
        raw = raw.to(blurry.dtype)  # a no-op unless the head ran under autocast
        if grid_hw != out_hw:
            raw = F.interpolate(raw, out_hw, mode='bilinear', align_corners=False)
        blurry = self.output_frame(blurry, scale)
        detail = None
        if cfg.sr_scale > 1:  # the last raw channel: the residual on the bicubic frame
            raw, detail = raw[:, :-1], raw[:, -1:]
            blurry = blurry + detail
        if cfg.representation == 'poly':
            return Representation(blurry=blurry, coefficients=raw, detail=detail)
        rep = self._spike_parameters(raw, blurry, out_hw, keypoints)
        rep.detail = detail
        return rep

    def _raw(
        self,
        blurry: torch.Tensor,
        voxel: torch.Tensor,
        scale: int,
        keypoints: torch.Tensor | None,
    ) -> tuple[torch.Tensor, tuple[int, int], torch.Tensor | None]:
        """Backbone and head: the raw parameter planes (B, P, Hg, Wg) on the grid ``grid_hw``,
        and the keypoints where the sub-pixel head's grid is coarser than the output and they
        have been decoded already."""
        cfg = self.cfg
        h, w = blurry.shape[-2:]
        out_hw = (h * scale, w * scale)
        features, event_cells, voxel = self._backbone(blurry, voxel)
        if cfg.head_grid == 'output':
            return self._cells(blurry, voxel, features, scale, planes=True), out_hw, keypoints
        # 'subpixel': parameters on the input grid, from the coarse one; a super-resolution model
        # adds its residuals on the sr_scale x finer grid to them, interpolated there
        cells = self._cells(blurry, voxel, features, 1, event_cells=event_cells)
        native_hw = (h, w)
        if cfg.sr_scale > 1:
            cells, fine = cells
            native_hw = (h * cfg.sr_scale, w * cfg.sr_scale)
            coarse = depth_to_space(cells, (h, w))
            coarse = F.interpolate(coarse, native_hw, mode='bilinear', align_corners=False)
            fine = depth_to_space(fine, native_hw)
            raw = torch.cat([coarse + fine[:, :-1], fine[:, -1:]], 1)
        else:
            raw = depth_to_space(cells, native_hw)
        if cfg.representation == 'spike' and cfg.keypoints == 'auto' and native_hw != out_hw:
            # Keypoints on the head's grid, then interpolated: a convex combination of monotone
            # sequences is monotone, and the ends are re-pinned to -1 and +1.
            n = cfg.n_segments
            inner = keypoints_from_logits(raw[:, :n].to(blurry.dtype))[:, 1:-1]
            inner = F.interpolate(inner, out_hw, mode='bilinear', align_corners=False)
            ones = torch.ones_like(inner[:, :1])
            keypoints = torch.cat([-ones, inner, ones], 1)
            raw = raw[:, n:]
        return raw, native_hw, keypoints

    def predict_cells(
        self, blurry: torch.Tensor, voxel: torch.Tensor, out: torch.Tensor | None = None
    ) -> torch.Tensor:
        """The raw head output for the input grid (scale 1) before any decoding, as
        (B, Hb, Wb, s, s, P) cells, each output pixel's P parameters together (s = 1 unless
        head_grid='subpixel'): the input of the fused CPU renderer (render_cpu.py), which decodes
        and renders them in one pass. ``predict`` = these cells decoded into planes. ``out``:
        the per-pixel head's result buffer at CPU inference (``PixelHead.forward``; the cells
        are a view of it), ignored by the sub-pixel head."""
        self._check_inputs(blurry, voxel, 1)
        if self.cfg.sr_scale > 1:
            raise InputError(
                f'predict_cells decodes the input grid; this is an x{self.cfg.sr_scale} '
                'super-resolution model: use predict'
            )
        with self._autocast(blurry.device):
            features, event_cells, voxel = self._backbone(blurry, voxel)
            cells = self._cells(blurry, voxel, features, 1, out=out, event_cells=event_cells)
        return cells.to(blurry.dtype)  # a no-op unless the head ran under autocast

    def predict_chunks(
        self,
        blurry: torch.Tensor,
        voxel: torch.Tensor | BinnedEvents,
        sink: Callable[[int, int, int, torch.Tensor], None],
    ) -> None:
        """``predict_cells`` of the per-pixel head at CPU inference (float32, no autograd),
        handed over a chunk of rows at a time as channel-first planes (P, R, W) instead of
        whole (``PixelHead.forward_chunks``): ``sink(i, r0, r1, planes)`` for image i's rows
        r0 .. r1 - 1, the buffer reused for the next chunk."""
        self._check_inputs(blurry, voxel, 1)
        if self.cfg.sr_scale > 1 or self.cfg.head_grid != 'output':
            raise InputError(
                'predict_chunks is the per-pixel head on the input grid; this model has '
                f'head_grid={self.cfg.head_grid!r}, sr_scale={self.cfg.sr_scale}: use predict_cells'
            )
        features, _, voxel = self._backbone(blurry, voxel)
        self._cells(blurry, voxel, features, 1, sink=sink)

    def _backbone(
        self, blurry: torch.Tensor, voxel: torch.Tensor | BinnedEvents
    ) -> tuple[torch.Tensor, layout_cpu.EventCells | None, torch.Tensor | BinnedEvents]:
        """Backbone features (B, d, Hb, Wb) of [blurry, log(1 + counts)] (the log tames hot
        pixels); where the CPU inference layout read them on the way, the event tensor's
        non-empty cells for the sub-pixel head's event input (else None); and the event input
        the head is to take: ``voxel``, or where it came binned (``BinnedEvents``) and the
        binned pass did not apply or the head reads the tensor, its tensor written out."""
        cfg = self.cfg
        subpixel = cfg.head_grid == 'subpixel'
        if isinstance(voxel, BinnedEvents) and self.skip is not None:  # the skip reads the tensor
            voxel = voxel.dense()
        if isinstance(self.backbone, UNet):
            # at inference on a CPU: pooling, log, concatenation and the UNet's padding in one
            # pass, channels-last (at backbone_scale 1 too: the UNet's last 1x1 conv then takes
            # its two products instead of a concatenation and torch's slow 1x1 path, 38 -> 9 ms
            # for `default` at 260 x 346); the sub-pixel head's event cells in the same pass
            made = layout_cpu.pooled_input_and_cells(
                blurry,
                voxel,
                cfg.backbone_scale,
                2**self.backbone.levels,
                cells=subpixel,
            )
            # binned events reach the sub-pixel head only with their cells (it reads no tensor)
            if made is not None and (
                made[1] is not None or not (subpixel and isinstance(voxel, BinnedEvents))
            ):
                h, w = (-(-n // cfg.backbone_scale) for n in blurry.shape[-2:])
                return self.backbone(made[0])[..., :h, :w], made[1], voxel
        if isinstance(voxel, BinnedEvents):  # not taken by the compiled input pass
            return self._backbone(blurry, voxel.dense())
        if cfg.backbone_scale > 1:  # pool first: the concatenation and the log see fewer pixels
            pooled = F.avg_pool2d(blurry, cfg.backbone_scale, ceil_mode=True)
            events = F.avg_pool2d(voxel, cfg.backbone_scale, ceil_mode=True)
        else:
            pooled, events = blurry, voxel
        events = torch.log1p(events.clamp_min(0))
        return self.backbone(torch.cat([pooled, events], 1)), None, voxel

    def _cells(
        self,
        blurry: torch.Tensor,
        voxel: torch.Tensor,
        features: torch.Tensor,
        scale: int,
        planes: bool = False,
        out: torch.Tensor | None = None,
        event_cells: layout_cpu.EventCells | None = None,
        sink: Callable[[int, int, int, torch.Tensor], None] | None = None,
    ) -> torch.Tensor | None:
        """The head's raw parameters as (B, Hb, Wb, s, s, P) cells; with ``planes`` (the
        'output' head only) as the (B, P, H, W) planes ``predict`` decodes; ``out``: see
        ``predict_cells``; ``event_cells``: ``voxel``'s, from ``_backbone``; ``sink``: the
        'output' head's chunks of rows handed to it instead (``predict_chunks``; None returned)."""
        if self.cfg.head_grid == 'subpixel':
            groups = [(blurry, 'replicate', False), (voxel, 'constant', True)]
            return self.head(features, groups, event_cells=event_cells)
        h, w = blurry.shape[-2:]
        out_hw = (h * scale, w * scale)
        grid_hw = tuple(features.shape[-2:])
        if grid_hw != out_hw:
            features = F.interpolate(features, out_hw, mode='bilinear', align_corners=False)
        skip = None
        if self.skip is not None:
            skip = self._input_skip(blurry, voxel)  # (B, d, H, W)
            if skip.shape[-2:] != features.shape[-2:]:
                skip = F.interpolate(skip, out_hw, mode='bilinear', align_corners=False)
        coords = coordinate_grid(out_hw, grid_hw, features)
        if sink is not None:
            self.head.forward_chunks(features, coords, skip, sink)
            return None
        if planes:
            return self.head(features, coords, skip, planes=True)
        return self.head(features, coords, skip, out=out)[:, :, :, None, None]

    def _input_skip(self, blurry: torch.Tensor, voxel: torch.Tensor) -> torch.Tensor:
        """The 1x1 projection of the full-resolution input [blurry, log(1 + counts)], without
        concatenating it: the weight is split by input group, the events are one pixel-last GEMM
        and the blurry frame (one channel) a broadcast multiply-add."""
        weight = self.skip.weight.flatten(1)  # (d, C_in): blurry | 2m events
        events = voxel.clamp_min(0).log1p_()
        out = matmul_last(events.permute(0, 2, 3, 1), weight[:, 1:], self.skip.bias)
        out.addcmul_(blurry.permute(0, 2, 3, 1), weight[:, 0])
        return out.permute(0, 3, 1, 2)

    def _spike_parameters(
        self,
        raw: torch.Tensor,
        blurry: torch.Tensor,
        out_hw: tuple[int, int],
        keypoints: torch.Tensor | None,
    ) -> Representation:
        cfg = self.cfg
        b, n, taps = raw.shape[0], cfg.n_segments, self.taps
        if cfg.keypoints == 'auto':
            if keypoints is None:  # else predict() already made them on the coarse grid
                logits, raw = raw.split([n, raw.shape[1] - n], 1)
                keypoints = keypoints_from_logits(logits)
        else:
            if keypoints is None:
                raise InputError(
                    "keypoints='heuristic' needs keypoints (B, n+1, H, W) from "
                    'heuristic_keypoints(events, ...)'
                )
            expected = (b, n + 1)
            if tuple(keypoints.shape[:2]) != expected or keypoints.dim() != 4:
                raise InputError(
                    f'keypoints must be (B={b}, n+1={n + 1}, H, W), got {tuple(keypoints.shape)}'
                )
            if tuple(keypoints.shape[-2:]) != out_hw:
                keypoints = F.interpolate(keypoints, out_hw, mode='nearest')
            keypoints = keypoints.to(raw.dtype)
        # split, not slicing: autograd then joins the parts' gradients in one concatenation
        slopes, intercepts = raw.split(n * taps, 1)
        slopes = slopes.reshape(b, n, taps, *out_hw)
        # Residual intercepts: the raw value is the offset from the identity kernel (centre tap 1).
        intercepts = intercepts.reshape(b, n, taps, *out_hw)
        identity = torch.zeros(taps, dtype=raw.dtype, device=raw.device)
        identity[taps // 2] = 1.0
        intercepts = intercepts + identity.view(1, 1, taps, 1, 1)
        return Representation(
            blurry=blurry, keypoints=keypoints, slopes=slopes, intercepts=intercepts
        )

    def render(self, rep: Representation, tau: torch.Tensor) -> torch.Tensor:
        """Frames (B, N, Ho, Wo) at normalized times tau (B, N) or (N,) in [-1, 1]; unclipped."""
        if self.cfg.representation == 'poly':
            return render_polynomial(rep.coefficients, rep.blurry, tau)
        softness = self.cfg.keypoint_softness if self.training else 0.0
        return render_spikes(
            rep.keypoints,
            rep.slopes,
            rep.intercepts,
            rep.blurry,
            tau,
            self.cfg.normalization,
            softness,
        )

    def forward(
        self,
        blurry: torch.Tensor,
        voxel: torch.Tensor,
        tau: torch.Tensor,
        scale: int = 1,
        keypoints: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """blurry (B, 1, H, W) in [0, 1]; voxel (B, 2m, H, W) raw counts; tau (B, N) or (N,) in
        [-1, 1]; keypoints (B, n+1, H, W) only for keypoints='heuristic'.
        Returns (B, N, H*scale, W*scale), NOT clipped (training needs the unclipped values)."""
        return self.render(self.predict(blurry, voxel, scale, keypoints), tau)
