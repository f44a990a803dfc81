"""The paper's event tensor: m time bins x (positive, negative) counts over the exposure.

Channels are ordered ``[bin0+, bin0-, bin1+, bin1-, ...]`` (2m channels, m = 13 by default), as
the authors voxelize them. ``mode='count'`` puts every event in the bin that holds its time (the
exposure end belongs to the last bin); ``mode='bilinear'`` splits each event between the two bins
whose centres surround it, linearly in time (an event before the first or after the last centre
goes to the edge bin whole). Both are vectorized (``np.bincount``) and keep the total count.
"""

from __future__ import annotations

import numpy as np
import torch
from numpy.typing import NDArray

from deblursr_core.errors import InputError
from deblursr_core.events import slice_window, validate_events

__all__ = ['VOXEL_MODES', 'voxelize_events', 'voxelize_events_torch']

VOXEL_MODES = ('count', 'bilinear')


def _check_args(t0_ns: int, t1_ns: int, height: int, width: int, bins: int, mode: str) -> None:
    if t1_ns <= t0_ns:
        raise InputError(f'exposure end t1={t1_ns} ns must be after its start t0={t0_ns} ns')
    if height < 1 or width < 1:
        raise InputError(f'image size must be positive, got {height} x {width}')
    if bins < 1:
        raise InputError(f'bins must be >= 1, got {bins}')
    if mode not in VOXEL_MODES:
        raise InputError(f'voxel mode must be one of {VOXEL_MODES}, got {mode!r}')


def voxelize_events(
    events: NDArray,
    t0_ns: int,
    t1_ns: int,
    height: int,
    width: int,
    bins: int = 13,
    mode: str = 'count',
    channels_last: bool = False,
) -> NDArray[np.float32]:
    """Voxelize the events of the closed exposure [t0, t1] into a (2*bins, H, W) float32 tensor.

    Events outside the exposure are ignored; the rest must lie inside the image. With
    ``channels_last`` the (2*bins, H, W) result is a transposed view of (H, W, 2*bins) memory,
    which ``torch.from_numpy`` turns into a channels_last tensor without a copy.
    """
    _check_args(t0_ns, t1_ns, height, width, bins, mode)
    window = slice_window(events, t0_ns, t1_ns)
    validate_events(window, height, width)
    pixel = window['y'].astype(np.int64) * width + window['x'].astype(np.int64)
    negative = (window['p'] < 0).astype(np.int64)
    offset = window['t'] - np.int64(t0_ns)
    duration = np.int64(t1_ns - t0_ns)
    plane, channels = height * width, 2 * bins

    def flat(index: NDArray[np.int64]) -> NDArray[np.int64]:
        channel = 2 * index + negative
        return pixel * channels + channel if channels_last else channel * plane + pixel

    def shaped(grid: NDArray) -> NDArray[np.float32]:
        grid = grid.astype(np.float32)
        if channels_last:
            return grid.reshape(height, width, channels).transpose(2, 0, 1)
        return grid.reshape(channels, height, width)

    if mode == 'count':
        # Integer arithmetic: an event exactly on a bin edge goes to the later bin, t1 to the last.
        index = np.minimum(offset * bins // duration, bins - 1)
        return shaped(np.bincount(flat(index), minlength=channels * plane))
    position = offset.astype(np.float64) * (bins / float(duration)) - 0.5  # in bin-centre units
    position = np.clip(position, 0.0, bins - 1.0)
    lower = np.floor(position).astype(np.int64)
    upper = np.minimum(lower + 1, bins - 1)
    weight_upper = position - lower
    grid = np.bincount(flat(lower), weights=1.0 - weight_upper, minlength=channels * plane)
    grid += np.bincount(flat(upper), weights=weight_upper, minlength=channels * plane)
    return shaped(grid)


def voxelize_events_torch(
    events: NDArray,
    t0_ns: int,
    t1_ns: int,
    height: int,
    width: int,
    bins: int = 13,
    mode: str = 'count',
    device: str | torch.device = 'cpu',
    layout: str = 'chw',
) -> torch.Tensor:
    """``voxelize_events`` computed on ``device`` (scatter-add straight into float32).

    Same bins and weights as the numpy version. ``layout='chw'`` returns (2*bins, H, W);
    ``'hwc'`` returns (H, W, 2*bins), whose ``.unsqueeze(0).permute(0, 3, 1, 2)`` is a
    channels_last (1, 2*bins, H, W) tensor without a copy.
    """
    _check_args(t0_ns, t1_ns, height, width, bins, mode)
    if layout not in ('chw', 'hwc'):
        raise InputError(f"layout must be 'chw' or 'hwc', got {layout!r}")
    window = slice_window(events, t0_ns, t1_ns)
    validate_events(window, height, width)
    dev = torch.device(device)
    x = torch.from_numpy(window['x'].astype(np.int64)).to(dev)
    y = torch.from_numpy(window['y'].astype(np.int64)).to(dev)
    negative = torch.from_numpy((window['p'] < 0).astype(np.int64)).to(dev)
    offset = torch.from_numpy(window['t'] - np.int64(t0_ns)).to(dev)
    duration = int(t1_ns - t0_ns)
    plane, channels = height * width, 2 * bins
    pixel = y * width + x
    grid = torch.zeros(channels * plane, dtype=torch.float32, device=dev)

    def flat(index: torch.Tensor) -> torch.Tensor:
        channel = 2 * index + negative
        return pixel * channels + channel if layout == 'hwc' else channel * plane + pixel

    if mode == 'count':
        index = torch.div(offset * bins, duration, rounding_mode='floor').clamp(max=bins - 1)
        grid.index_add_(0, flat(index), torch.ones_like(pixel, dtype=grid.dtype))
    else:
        position = (offset.double() * (bins / float(duration)) - 0.5).clamp(0.0, bins - 1.0)
        lower = position.floor().long()
        upper = torch.clamp(lower + 1, max=bins - 1)
        weight_upper = (position - lower).float()
        grid.index_add_(0, flat(lower), 1.0 - weight_upper)
        grid.index_add_(0, flat(upper), weight_upper)
    if layout == 'hwc':
        return grid.view(height, width, channels)
    return grid.view(channels, height, width)
