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
) -> NDArray[np.float32]:
    """Voxelize the events of the closed exposure [t0, t1] into a (2*bins, H, W) float32 tensor.

    Events outside the exposure are ignored; the rest must lie inside the image.
    """
    _check_args(t0_ns, t1_ns, height, width, bins, mode)
    window = slice_window(events, t0_ns, t1_ns)
    validate_events(window, height, width)
    pixel = window['y'].astype(np.int64) * width + window['x'].astype(np.int64)
    negative = (window['p'] < 0).astype(np.int64)
    offset = window['t'] - np.int64(t0_ns)
    duration = np.int64(t1_ns - t0_ns)
    plane = height * width
    size = 2 * bins * plane
    if mode == 'count':
        # Integer arithmetic: an event exactly on a bin edge goes to the later bin, t1 to the last.
        index = np.minimum(offset * bins // duration, bins - 1)
        flat = (2 * index + negative) * plane + pixel
        counts = np.bincount(flat, minlength=size)
        return counts.astype(np.float32).reshape(2 * bins, height, width)
    position = offset.astype(np.float64) * (bins / float(duration)) - 0.5  # in bin-centre units
    position = np.clip(position, 0.0, bins - 1.0)
    lower = np.floor(position).astype(np.int64)
    upper = np.minimum(lower + 1, bins - 1)
    weight_upper = position - lower
    flat_lower = (2 * lower + negative) * plane + pixel
    flat_upper = (2 * upper + negative) * plane + pixel
    grid = np.bincount(flat_lower, weights=1.0 - weight_upper, minlength=size)
    grid += np.bincount(flat_upper, weights=weight_upper, minlength=size)
    return grid.astype(np.float32).reshape(2 * bins, height, width)


def voxelize_events_torch(
    events: NDArray,
    t0_ns: int,
    t1_ns: int,
    height: int,
    width: int,
    bins: int = 13,
    mode: str = 'count',
    device: str | torch.device = 'cpu',
) -> torch.Tensor:
    """``voxelize_events`` computed on ``device`` (for a GPU); returns a (2*bins, H, W) tensor.

    Same bins and weights as the numpy version; the scatter runs on the device.
    """
    _check_args(t0_ns, t1_ns, height, width, bins, mode)
    window = slice_window(events, t0_ns, t1_ns)
    validate_events(window, height, width)
    dev = torch.device(device)
    x = torch.from_numpy(window['x'].astype(np.int64)).to(dev)
    y = torch.from_numpy(window['y'].astype(np.int64)).to(dev)
    negative = torch.from_numpy((window['p'] < 0).astype(np.int64)).to(dev)
    offset = torch.from_numpy(window['t'] - np.int64(t0_ns)).to(dev)
    duration = int(t1_ns - t0_ns)
    plane = height * width
    pixel = y * width + x
    grid = torch.zeros(2 * bins * plane, dtype=torch.float32, device=dev)
    if mode == 'count':
        index = torch.clamp(
            torch.div(offset * bins, duration, rounding_mode='floor'), max=bins - 1
        )
        grid.index_add_(
            0, (2 * index + negative) * plane + pixel, torch.ones_like(pixel, dtype=grid.dtype)
        )
        return grid.view(2 * bins, height, width)
    position = (offset.double() * (bins / float(duration)) - 0.5).clamp(0.0, bins - 1.0)
    lower = position.floor().long()
    upper = torch.clamp(lower + 1, max=bins - 1)
    weight_upper = (position - lower).float()
    grid.index_add_(0, (2 * lower + negative) * plane + pixel, 1.0 - weight_upper)
    grid.index_add_(0, (2 * upper + negative) * plane + pixel, weight_upper)
    return grid.view(2 * bins, height, width)
