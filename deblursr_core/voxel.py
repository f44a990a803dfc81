"""The paper's event tensor: m time bins x (positive, negative) counts over the exposure.

Channels are ordered ``[bin0+, bin0-, bin1+, bin1-, ...]`` (2m channels, m = 13 by default), as
the authors voxelize them. ``mode='count'`` puts every event in the bin that holds its time (the
exposure end belongs to the last bin); ``mode='bilinear'`` splits each event between the two bins
whose centres surround it, linearly in time (an event before the first or after the last centre
goes to the edge bin whole). Both are vectorized (one scatter-add per bin over the time-sorted
events) and keep the total count.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import torch
from numpy.typing import NDArray

from deblursr_core import voxel_cpu
from deblursr_core.errors import InputError
from deblursr_core.events import slice_window, validate_events

__all__ = [
    'VOXEL_MODES',
    'BinnedEvents',
    'Voxelizer',
    'bin_events',
    'voxelize_events',
    'voxelize_events_torch',
]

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
    compiled: bool | None = None,
    threads: int = 1,
) -> NDArray[np.float32]:
    """Voxelize the events of the closed exposure [t0, t1] into a (2*bins, H, W) float32 tensor.

    Events outside the exposure are ignored; the rest must lie inside the image. With
    ``channels_last`` the (2*bins, H, W) result is a transposed view of (H, W, 2*bins) memory,
    which ``torch.from_numpy`` turns into a channels_last tensor without a copy. ``compiled``:
    numba kernels (``voxel_cpu.py``; the default where numba is installed): one pass over the
    events, or the banded pass for dense windows (``_banded``); or the numpy scatter below (the
    reference). All give bitwise the same tensor. ``threads``: the banded pass runs on that many
    threads (``voxel_cpu.voxelize_banded_into``); the other paths run on one. ``Voxelizer`` writes
    into one reused tensor instead.
    """
    _check_threads(threads)
    window = _exposure_events(events, t0_ns, t1_ns, height, width, bins, mode)
    grid = np.zeros(2 * bins * height * width, dtype=np.float32)
    _add_events(
        window, t0_ns, t1_ns, height, width, bins, mode, channels_last, compiled, grid,
        threads=threads,
    )  # fmt: skip
    return _shaped(grid, height, width, 2 * bins, channels_last)


def _check_threads(threads: int) -> None:
    if isinstance(threads, bool) or not isinstance(threads, int) or threads < 1:
        raise InputError(f'threads must be a positive integer, got {threads!r}')


def _banded(events: int, mode: str, cells: int) -> bool:
    """Whether the compiled banded pass (``voxel_cpu.voxelize_banded_into``) takes this window:
    when it writes more than 1/32 of the cells (below that, clearing the cells the last window
    wrote is cheaper than zeroing the tensor) and no more weights than cells. Above that the one
    pass is as fast or faster in (2m, H, W) order, where the time-sorted events fill one time
    bin's planes at a time (260 x 346, 10 M events: 63 ms against 113 banded), and the banded
    pass's 4-8 bytes of slots per event would outgrow the tensor itself (docs/PERFORMANCE.md,
    section 2)."""
    weights = events * (2 if mode == 'bilinear' else 1)
    return cells < weights * 32 and weights <= cells


def _exposure_events(
    events: NDArray, t0_ns: int, t1_ns: int, height: int, width: int, bins: int, mode: str
) -> NDArray:
    """The arguments checked and the events of the closed exposure, validated for the image."""
    _check_args(t0_ns, t1_ns, height, width, bins, mode)
    window = slice_window(events, t0_ns, t1_ns)
    validate_events(window, height, width)
    return window


def _add_events(
    window: NDArray,
    t0_ns: int,
    t1_ns: int,
    height: int,
    width: int,
    bins: int,
    mode: str,
    channels_last: bool,
    compiled: bool | None,
    grid: NDArray[np.float32],
    touched: NDArray[np.uint32] | None = None,
    clear: bool = False,
    scratch: voxel_cpu.BandScratch | None = None,
    threads: int = 1,
) -> None:
    """Add the validated events of the exposure into the zero flat ``grid`` (see
    ``voxelize_events``): compiled, by the banded pass where ``_banded`` says so, else by one
    pass. ``touched`` (the one pass only) receives each event's (lower) cell, for
    ``clear_cells``. ``clear``: the grid holds an earlier window, which the banded pass zeroes as
    it fills the bands (the caller sets it only where ``_banded`` holds). ``scratch``: the banded
    pass's slots, kept by a caller that calls again. ``threads``: the banded pass's threads."""
    plane, channels = height * width, 2 * bins
    compiled = voxel_cpu.AVAILABLE if compiled is None else compiled
    if compiled and _banded(len(window), mode, grid.size):
        voxel_cpu.voxelize_banded_into(
            window, t0_ns, t1_ns, width, plane, bins, mode == 'bilinear', channels_last, grid,
            clear, scratch=scratch, threads=threads,
        )  # fmt: skip
        return
    if compiled:
        voxel_cpu.voxelize_into(
            window,
            t0_ns,
            t1_ns,
            width,
            plane,
            bins,
            mode == 'bilinear',
            channels_last,
            grid,
            touched,
        )
        return
    # Flat index inside one bin's (2, H, W) block, or inside its slice of (H, W, 2m) memory.
    index = window['y'].astype(np.intp)
    index *= width
    index += window['x']
    negative = window['p'] < 0
    if channels_last:
        index *= channels
        index += negative
    else:
        index += negative * np.intp(plane)
    bin_step = 2 if channels_last else 2 * plane  # where bin b starts in the flat tensor
    offset = window['t'] - np.int64(t0_ns)
    duration = t1_ns - t0_ns
    # The events are time-sorted, so each bin is one contiguous slice, found by binary search
    # instead of per-event division.
    if mode == 'count':
        # Bin b holds the offsets o with b * duration <= o * bins (integer arithmetic: an event
        # on a bin edge goes to the later bin, t1 to the last).
        edges = -(-np.arange(1, bins, dtype=np.int64) * duration // bins)
        cuts = np.concatenate([[0], np.searchsorted(offset, edges, side='left'), [offset.size]])
        for b in range(bins):
            part = index[cuts[b] : cuts[b + 1]]
            if part.size:
                np.add.at(grid[b * bin_step :], part, np.float32(1.0))
    else:
        position = offset.astype(np.float64) * (bins / float(duration)) - 0.5  # bin-centre units
        np.clip(position, 0.0, bins - 1.0, out=position)
        cuts = np.concatenate(
            [[0], np.searchsorted(position, np.arange(1, bins), side='left'), [offset.size]]
        )
        for k in range(bins):  # floor(position) == k on one slice
            a, b = cuts[k], cuts[k + 1]
            if a == b:
                continue
            upper_weight = (position[a:b] - k).astype(np.float32)
            np.add.at(grid[k * bin_step :], index[a:b], np.float32(1.0) - upper_weight)
            np.add.at(grid[min(k + 1, bins - 1) * bin_step :], index[a:b], upper_weight)


@dataclasses.dataclass(frozen=True)
class BinnedEvents:
    """A window's channels-last event tensor not written out: its events sorted by band of
    ``2**shift`` rows, each with its cell and weight (``voxel_cpu.band_sort``), and the factor
    each channel is scaled by (None: unscaled). For a pass that reads the tensor band by band
    (``layout_cpu.pooled_input_and_cells``): the tensor is 9 MB at 260 x 346 x 26, written,
    scaled and read again, for a window of 89 k events. ``shape`` is the (1, 2m, H, W) tensor's;
    ``dense()`` writes it out for any other reader. Made by ``bin_events``; valid while its
    scratch is not used again."""

    height: int
    width: int
    bins: int
    bilinear: bool
    shift: int
    slots: voxel_cpu.BandSlots
    factors: NDArray[np.float32] | None = None

    @property
    def shape(self) -> tuple[int, int, int, int]:
        return (1, 2 * self.bins, self.height, self.width)

    def scaled(self, factors: NDArray[np.float32]) -> BinnedEvents:
        """These events with channel k scaled by ``factors[k]`` (float32, 2m), as
        ``voxel_cpu.scale_channels`` scales a tensor (replacing earlier factors)."""
        factors = np.ascontiguousarray(factors, dtype=np.float32)
        if factors.shape != (2 * self.bins,):
            raise InputError(f'need {2 * self.bins} channel factors, got shape {factors.shape}')
        return dataclasses.replace(self, factors=factors)

    def dense(self) -> torch.Tensor:
        """The (1, 2m, H, W) float32 tensor (channels-last memory, a fresh buffer), scaled."""
        channels, plane = 2 * self.bins, self.height * self.width
        grid = np.zeros(plane * channels, dtype=np.float32)
        voxel_cpu.fill_bands(
            grid, self.slots, self.width, plane, self.bins, self.bilinear, True, self.shift,
            clear=False,
        )  # fmt: skip
        if self.factors is not None:
            voxel_cpu.scale_channels(grid.reshape(plane, channels), self.factors)
        last = torch.from_numpy(grid.reshape(self.height, self.width, channels))
        return last.unsqueeze(0).permute(0, 3, 1, 2)


def bin_events(
    events: NDArray,
    t0_ns: int,
    t1_ns: int,
    shift: int,
    height: int,
    width: int,
    bins: int,
    mode: str,
    scratch: voxel_cpu.BandScratch | None = None,
    threads: int = 1,
) -> BinnedEvents:
    """The exposure's validated, time-sorted events (as a ``Voxelizer`` takes them with
    ``checked``) sorted by band of ``2**shift`` rows instead of written into a tensor: a
    ``BinnedEvents`` of the channels-last tensor, unscaled. ``scratch``: where the slots live
    (kept by a caller that calls again; valid until its next use). Needs the compiled kernels."""
    if not voxel_cpu.AVAILABLE:
        raise ValueError('binned events need the compiled kernels (numba)')
    _check_args(t0_ns, t1_ns, height, width, bins, mode)
    _check_threads(threads)
    if height * width * 2 * bins >= 1 << 32:
        raise ValueError(f'binned events index cells with uint32; {height} x {width} x {2 * bins}')
    bilinear = mode == 'bilinear'
    slots = voxel_cpu.band_sort(
        events, t0_ns, t1_ns, shift, width, height * width, bins, bilinear, True, scratch,
        threads,
    )  # fmt: skip
    return BinnedEvents(height, width, bins, bilinear, shift, slots)


class Voxelizer:
    """The event tensor of one sensor size and layout, written into one reused buffer.

    ``voxelize_events`` allocates a fresh 2m x H x W tensor per window, and the OS zeroes its
    pages as they are first written: at 1280 x 720 (96 MB) that alone costs 14-18 ms, against
    about 3 ms for the scatter and clear of a 100 k-event window (docs/PERFORMANCE.md, section
    2). A ``Voxelizer`` keeps one tensor and clears only the cells the previous window wrote (the
    compiled pass records them), or the whole buffer with one memset when that window had more
    weights than 1/32 of the cells (there the memset measured faster), so a sparse window costs
    in proportion to its events. A dense window (more than 1/32 of the cells) goes through the
    compiled banded pass, which zeroes the buffer band by band as it fills it. The tensor is
    bitwise ``voxelize_events``'s. ``threads``: the banded pass's threads (the other paths use
    one).

    The returned array is a view of the buffer: valid until the next call. Not thread-safe (one
    caller at a time; ``Deblurrer`` keeps one per size behind a lock).
    """

    def __init__(
        self,
        height: int,
        width: int,
        bins: int = 13,
        mode: str = 'count',
        channels_last: bool = False,
        threads: int = 1,
    ) -> None:
        _check_args(0, 1, height, width, bins, mode)
        _check_threads(threads)
        self.threads = threads
        self.height, self.width, self.bins, self.mode = height, width, bins, mode
        self.channels_last = channels_last
        self.compiled = voxel_cpu.AVAILABLE
        self._grid = np.zeros(2 * bins * height * width, dtype=np.float32)
        self._touched = np.empty(0, dtype=np.uint32)
        self._dirty = 0  # slots of _touched written by the last window, or -1: clear it all
        self._step = voxel_cpu.clear_step(height * width, mode == 'bilinear', channels_last)
        self._scratch = voxel_cpu.BandScratch()

    def __call__(
        self, events: NDArray, t0_ns: int, t1_ns: int, checked: bool = False
    ) -> NDArray[np.float32]:
        """``voxelize_events(events, t0_ns, t1_ns, ...)`` in the reused buffer. ``checked``: the
        events are the exposure's, validated for this size by the caller (``Deblurrer``'s
        ``prepare_inputs``): not sliced nor scanned again."""
        # validated before the buffer is touched: a rejected window leaves it as it was
        if checked:
            _check_args(t0_ns, t1_ns, self.height, self.width, self.bins, self.mode)
            window = events
        else:
            window = _exposure_events(
                events, t0_ns, t1_ns, self.height, self.width, self.bins, self.mode
            )
        dense = self.compiled and _banded(len(window), self.mode, self._grid.size)
        if not dense:  # the banded pass zeroes the buffer band by band as it fills it
            self._clear()
        slots = len(window)
        weights = slots * (2 if self.mode == 'bilinear' else 1)
        record = self.compiled and weights * 32 <= self._grid.size  # else one memset is faster
        if record and self._touched.size < slots:
            self._touched = np.empty(max(slots, 2 * self._touched.size), dtype=np.uint32)
        self._dirty = -1  # until the pass has finished: an error inside it leaves the buffer dirty
        _add_events(
            window, t0_ns, t1_ns, self.height, self.width, self.bins, self.mode,
            self.channels_last, self.compiled, self._grid,
            self._touched[:slots] if record else None, clear=dense, scratch=self._scratch,
            threads=self.threads,
        )  # fmt: skip
        self._dirty = slots if record else -1
        return _shaped(self._grid, self.height, self.width, 2 * self.bins, self.channels_last)

    def _clear(self) -> None:
        if self._dirty < 0 and self.compiled:
            voxel_cpu.zero(self._grid)
        elif self._dirty < 0:
            self._grid.fill(0.0)
        elif self._dirty:
            voxel_cpu.clear_cells(self._grid, self._touched[: self._dirty], self._step)
        self._dirty = 0


def _shaped(
    grid: NDArray[np.float32], height: int, width: int, channels: int, channels_last: bool
) -> NDArray[np.float32]:
    """The flat tensor as (channels, H, W): a view of (H, W, channels) memory if channels_last."""
    if channels_last:
        return grid.reshape(height, width, channels).transpose(2, 0, 1)
    return grid.reshape(channels, height, width)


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
    dev = torch.device(device)
    if dev.type == 'cpu':  # the numpy path is faster on a CPU; wrap its memory without a copy
        grid = voxelize_events(
            events, t0_ns, t1_ns, height, width, bins, mode, channels_last=layout == 'hwc'
        )
        if layout == 'hwc':
            return torch.from_numpy(grid.transpose(1, 2, 0))
        return torch.from_numpy(grid)
    window = _exposure_events(events, t0_ns, t1_ns, height, width, bins, mode)
    return _torch_scatter(window, t0_ns, t1_ns, height, width, bins, mode, dev, layout)


def _torch_scatter(
    window: NDArray,
    t0_ns: int,
    t1_ns: int,
    height: int,
    width: int,
    bins: int,
    mode: str,
    dev: torch.device,
    layout: str,
) -> torch.Tensor:
    """``voxelize_events_torch`` off the CPU: the validated window's events scattered with
    ``index_add_`` on ``dev`` (runs on a CPU device too, which is how the tests check it)."""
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
