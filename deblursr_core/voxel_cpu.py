"""The event tensor on the CPU as one compiled pass over the events (numba).

``voxel.py``'s numpy voxelizer does one ``np.add.at`` per time bin after computing a flat index
array for every event: five passes over the events and numpy's slow scatter. Here each event's
bin, weights and index are computed and added where they go in one pass, with no temporary
arrays. The bins and weights are those of the numpy version; the additions to every tensor cell
happen in the same order, so the tensors are bitwise equal (``test_voxel.py`` checks it).

Count mode: bin b holds the offsets with b * duration <= offset * bins (integer arithmetic: an event
on a bin edge goes to the later bin, t1 to the last), the numpy version's edges; the events are
time-sorted, so the bin is found by walking the edges (an int64 division per event cost more than
the scatter). Bilinear mode: position =
offset * bins / duration - 0.5 in bin-centre units, clipped to [0, bins - 1]; the event's weight
splits between floor(position) and the next bin.

Reuse (``Voxelizer`` in ``voxel.py``): the kernel can record the flat index of the (lower) cell
each event writes (``touched``, one uint32 slot per event), and ``clear_cells`` zeroes those and,
in bilinear mode, the cell one bin above each, so a reused tensor is cleared in time proportional
to the events instead of the tensor's size.

Banded pass (``voxelize_banded_into``), for dense windows: the events arrive time-sorted, so
consecutive events land anywhere in the tensor and nearly every addition misses the caches and the
TLB (1280 x 720 x 26 float32 is 96 MB: 1 M events cost about 23 ms of additions, against 6 ms when
the same events hit one 3.7 MB plane). The banded pass first sorts the events by band of rows (a
counting sort: one pass counts each band's events, a second computes every event's cell and weight
and writes them to its band's slots), then, band by band, zeroes the band's cells and adds its
events: a band (at most ``BAND_BYTES``, 1.5 MiB) stays in the L2 cache while it is filled, and the
zeroing of the whole tensor, which a reused tensor needs anyway, comes with it. The sort is stable
and a cell belongs to one band, so every cell receives its additions in the one-pass kernel's
order: the tensor is bitwise the same.

On several threads (``threads``; ``Deblurrer`` passes torch's): the events are counted and sorted
in contiguous chunks, one a thread, chunk k's slots after chunk k - 1's within every band (the sort
stays stable), and the threads fill interleaved bands. The kernels release the GIL and run on a
shared thread pool (``compiled.run_parallel``).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

from deblursr_core.compiled import numba, run_parallel

__all__ = [
    'AVAILABLE',
    'BAND_BYTES',
    'MIN_EVENTS_PER_THREAD',
    'BandScratch',
    'BandSlots',
    'band_shift',
    'band_sort',
    'clear_cells',
    'clear_step',
    'fill_bands',
    'scale_channels',
    'voxelize_banded_into',
    'voxelize_into',
    'zero',
]

AVAILABLE = numba is not None
BAND_BYTES = 3 << 19  # at most 1.5 MiB of cells a band in the banded pass: in a 2 MiB L2 cache
MIN_EVENTS_PER_THREAD = 1 << 18  # the banded pass's events a thread, at least: Voxelizer,
#   bilinear, 2 threads against 1 (medians of 7 alternating rounds, docs/PERFORMANCE.md section 2):
#   260 x 346 with 200 k events 2.26 against 1.76 ms, with 1 M 8.2 against 9.2; 1280 x 720 with
#   1 M 16.9 against 22.4


def _voxel_kernel(t, x, y, p, t0, duration, edges, width, plane, bilinear, hwc, grid, touched):
    """Add every event's weights to ``grid``; record event i's cell (its lower cell in bilinear
    mode) in ``touched[i]`` unless it is None (a None argument: numba compiles the store out)."""
    bins = edges.size + 1
    channels = 2 * bins
    scale = bins / duration
    b = 0  # count mode: the bin of the current event (the events are time-sorted)
    for i in range(t.size):
        j = np.uint64(i)  # unsigned indices: no negative-index (wraparound) test per access
        offset = t[j] - t0
        pixel = np.int64(y[j]) * width + np.int64(x[j])
        negative = np.int64(p[j] < 0)
        if hwc:
            base = pixel * channels + negative
            step = 2
        else:
            base = negative * plane + pixel
            step = 2 * plane
        if not bilinear:
            while b < bins - 1 and offset >= edges[b]:  # no division per event
                b += 1
            cell = np.uint64(base + b * step)
            grid[cell] += np.float32(1.0)
            if touched is not None:
                touched[j] = np.uint32(cell)
            continue
        position = min(max(np.float64(offset) * scale - 0.5, 0.0), bins - 1.0)
        k = min(np.int64(np.floor(position)), bins - 1)
        upper = np.float32(position - k)
        lower_cell = np.uint64(base + k * step)
        upper_cell = np.uint64(base + min(k + 1, bins - 1) * step)
        grid[lower_cell] += np.float32(1.0) - upper
        grid[upper_cell] += upper
        if touched is not None:
            touched[j] = np.uint32(lower_cell)


def _band_counts(y, lo, hi, shift, counts):
    """``counts[band]``: events ``lo`` to ``hi`` of each band of ``2**shift`` rows."""
    counts[:] = 0
    for i in range(lo, hi):
        counts[np.uint64(y[np.uint64(i)] >> shift)] += 1


def _band_slots(
    t, x, y, p, lo, hi, t0, duration, edges, width, plane, bilinear, hwc, shift, cursor, cells,
    uppers,
):  # fmt: skip
    """Write events ``lo`` to ``hi``'s lower cells (and upper weights, bilinear) to their bands'
    slots: ``cursor[band]`` is the next slot of the band, advanced per event (module docstring)."""
    bins = edges.size + 1
    channels = 2 * bins
    scale = bins / duration
    step = 2 if hwc else 2 * plane
    b = 0  # count mode: the bin of the current event, as in _voxel_kernel (a chunk walks up
    #        from bin 0 to its first event's bin: at most bins - 1 steps more)
    for i in range(lo, hi):
        j = np.uint64(i)
        offset = t[j] - t0
        pixel = np.int64(y[j]) * width + np.int64(x[j])
        negative = np.int64(p[j] < 0)
        base = pixel * channels + negative if hwc else negative * plane + pixel
        band = np.uint64(y[j] >> shift)
        slot = np.uint64(cursor[band])
        cursor[band] += 1
        if not bilinear:
            while b < bins - 1 and offset >= edges[b]:
                b += 1
            cells[slot] = np.uint32(base + b * step)
            continue
        position = min(max(np.float64(offset) * scale - 0.5, 0.0), bins - 1.0)
        k = min(np.int64(np.floor(position)), bins - 1)
        cells[slot] = np.uint32(base + k * step)
        # 0 where the upper bin is the lower one (k = bins - 1): then nothing goes above
        uppers[slot] = np.float32(position - k)


def _band_fill(
    grid, first, stride, starts, cells, uppers, width, plane, channels, bilinear, hwc, shift,
    clear,
):  # fmt: skip
    """Bands ``first``, ``first + stride``, ...: with ``clear`` zero each band's cells, then add
    its slots ``starts[band]`` to ``starts[band + 1]``."""
    height = plane // width
    step = 2 if hwc else 2 * plane
    rows = np.int64(1) << shift
    for band in range(first, starts.size - 1, stride):
        if clear:
            r0 = band * rows
            r1 = min(r0 + rows, height)
            if hwc:
                for c in range(r0 * width * channels, r1 * width * channels):
                    grid[np.uint64(c)] = np.float32(0.0)
            else:
                for channel in range(channels):
                    offset = channel * plane
                    for c in range(offset + r0 * width, offset + r1 * width):
                        grid[np.uint64(c)] = np.float32(0.0)
        for s in range(starts[band], starts[band + 1]):
            q = np.uint64(s)
            cell = np.uint64(cells[q])
            if not bilinear:
                grid[cell] += np.float32(1.0)
                continue
            upper = uppers[q]
            grid[cell] += np.float32(1.0) - upper
            if upper != 0:  # adding +0.0 would not change the cell (cells are never -0.0)
                grid[cell + np.uint64(step)] += upper


def _clear(grid, touched, step):
    last = np.uint64(grid.size - 1)
    for i in range(touched.size):
        cell = np.uint64(touched[i])
        grid[cell] = np.float32(0.0)
        if step:  # the bin above; past the end only from the last bin, where it is not needed
            grid[min(cell + np.uint64(step), last)] = np.float32(0.0)


def _zero(grid):
    for i in range(grid.size):  # measured faster than numpy's fill: 8 against 13 ms for 96 MB
        grid[np.uint64(i)] = np.float32(0.0)


def _scale_kernel(flat, pattern):
    # flat times ``pattern`` repeated: a loop over each block's views that LLVM vectorizes
    size = pattern.size
    for start in range(0, flat.size, size):
        block = flat[start : min(start + size, flat.size)]
        for j in range(block.size):
            block[j] *= pattern[j]


if AVAILABLE:
    _scale = numba.njit(cache=True, nogil=True)(_scale_kernel)
    _voxel_kernel = numba.njit(cache=True, nogil=True)(_voxel_kernel)
    _band_counts = numba.njit(cache=True, nogil=True)(_band_counts)
    _band_slots = numba.njit(cache=True, nogil=True)(_band_slots)
    _band_fill = numba.njit(cache=True, nogil=True)(_band_fill)
    _clear = numba.njit(cache=True, nogil=True)(_clear)
    _zero = numba.njit(cache=True, nogil=True)(_zero)


def _edges(bins: int, duration: int) -> NDArray[np.int64]:
    return -(-np.arange(1, bins, dtype=np.int64) * duration // bins)  # bin b starts at edges[b-1]


def voxelize_into(
    window: NDArray,
    t0_ns: int,
    t1_ns: int,
    width: int,
    plane: int,
    bins: int,
    bilinear: bool,
    channels_last: bool,
    grid: NDArray[np.float32],
    touched: NDArray[np.uint32] | None = None,
) -> None:
    """Add the (validated, inside-the-exposure) events of ``window`` into the flat float32
    ``grid`` of 2 * bins * plane cells: (2*bins, H, W) order, or (H, W, 2*bins) with
    ``channels_last``. The events must be time-sorted (``validate_events`` checks it).
    ``touched``: uint32, ``len(window)`` slots, filled with each event's (lower) cell, for
    ``clear_cells``."""
    duration = t1_ns - t0_ns
    edges = _edges(bins, duration)
    if touched is not None and touched.size != len(window):
        raise ValueError(f'touched has {touched.size} slots for {len(window)} events')
    _voxel_kernel(
        window['t'],
        window['x'],
        window['y'],
        window['p'],
        np.int64(t0_ns),
        np.int64(duration),
        edges,
        np.int64(width),
        np.int64(plane),
        bool(bilinear),
        bool(channels_last),
        grid,
        touched,
    )


def band_shift(width: int, channels: int) -> int:
    """log2 of the rows per band: the most rows (a power of two) whose cells (float32, every
    channel) fit in ``BAND_BYTES``, at least one."""
    rows = max(1, BAND_BYTES // (4 * width * channels))
    return rows.bit_length() - 1


class BandScratch:
    """The banded pass's per-event slots, kept between windows (an 8 MB allocation per
    million events would be paid again at every call)."""

    def __init__(self) -> None:
        self.cells = np.empty(0, dtype=np.uint32)
        self.uppers = np.empty(0, dtype=np.float32)

    def slots(self, n: int, bilinear: bool) -> tuple[NDArray[np.uint32], NDArray[np.float32]]:
        if self.cells.size < n:
            self.cells = np.empty(max(n, 2 * self.cells.size), dtype=np.uint32)
        if bilinear and self.uppers.size < n:
            self.uppers = np.empty(max(n, 2 * self.uppers.size), dtype=np.float32)
        return self.cells[:n], self.uppers[: n if bilinear else 0]


def voxelize_banded_into(
    window: NDArray,
    t0_ns: int,
    t1_ns: int,
    width: int,
    plane: int,
    bins: int,
    bilinear: bool,
    channels_last: bool,
    grid: NDArray[np.float32],
    clear: bool,
    shift: int | None = None,
    scratch: BandScratch | None = None,
    threads: int = 1,
) -> None:
    """``voxelize_into``'s tensor by the banded pass (module docstring): bitwise the same. With
    ``clear`` the whole ``grid`` is zeroed on the way (band by band), else it must be zero.
    ``shift``: log2 of the rows per band (default ``band_shift``). ``threads``: the events are
    counted and sorted in that many contiguous chunks, each chunk's slots after the chunk before
    it within every band (so the sort stays stable), and the bands are filled in that many
    interleaved sets, each on its own thread (the kernels release the GIL); windows under
    ``MIN_EVENTS_PER_THREAD`` events a thread use fewer threads."""
    if grid.size >= 1 << 32:
        raise ValueError(f'the banded pass indexes cells with uint32; {grid.size} cells')
    shift = band_shift(width, 2 * bins) if shift is None else shift
    slots = band_sort(
        window, t0_ns, t1_ns, shift, width, plane, bins, bilinear, channels_last, scratch,
        threads,
    )  # fmt: skip
    fill_bands(grid, slots, width, plane, bins, bilinear, channels_last, shift, clear)


def fill_bands(
    grid: NDArray[np.float32],
    slots: BandSlots,
    width: int,
    plane: int,
    bins: int,
    bilinear: bool,
    channels_last: bool,
    shift: int,
    clear: bool,
) -> None:
    """The banded pass's second step: the sorted events (``band_sort``) added into ``grid`` band
    by band, each band zeroed first with ``clear`` (else ``grid`` must be zero), on the threads
    that sorted them, interleaved bands a thread."""
    threads = slots.threads
    fill = (slots.starts, slots.cells, slots.uppers, np.int64(width), np.int64(plane))
    fill += (np.int64(2 * bins), bool(bilinear), bool(channels_last), np.uint16(shift))
    run_parallel([(_band_fill, (grid, k, threads, *fill, bool(clear))) for k in range(threads)])


class BandSlots(NamedTuple):
    """A window's events sorted by band of ``2**shift`` rows (``band_sort``): band b's events
    are slots ``starts[b]`` to ``starts[b + 1]``, in time order, each with its (lower) cell's
    flat index and, in bilinear mode, the weight of the bin above (0 where there is none);
    ``threads``: the threads that sorted them."""

    starts: NDArray[np.int64]
    cells: NDArray[np.uint32]
    uppers: NDArray[np.float32]
    threads: int


def band_sort(
    window: NDArray,
    t0_ns: int,
    t1_ns: int,
    shift: int,
    width: int,
    plane: int,
    bins: int,
    bilinear: bool,
    channels_last: bool,
    scratch: BandScratch | None = None,
    threads: int = 1,
) -> BandSlots:
    """The banded pass's counting sort of the (validated, time-sorted) events by band of
    ``2**shift`` rows: stable, in ``threads`` contiguous chunks (fewer under
    ``MIN_EVENTS_PER_THREAD`` events a thread). The slots live in ``scratch`` (a fresh one
    without it): valid until its next use."""
    if threads < 1:
        raise ValueError(f'threads must be >= 1, got {threads}')
    height = plane // width
    bands = -(-height // (1 << shift))
    n = len(window)
    cells, uppers = (scratch or BandScratch()).slots(n, bilinear)
    threads = max(1, min(threads, n // MIN_EVENTS_PER_THREAD, bands))
    cuts = [n * k // threads for k in range(threads + 1)]
    events = (window['t'], window['x'], window['y'], window['p'])
    shifted = np.uint16(shift)
    # one row of counters a thread, each row on cache lines of its own (64 bytes apart at least:
    # threads incrementing counters on one line would take it from each other at every event)
    row = -(-bands // 8) * 8 + 8
    counts = np.empty((threads, row), dtype=np.int64)[:, :bands]
    run_parallel(
        [(_band_counts, (events[2], *cuts[k : k + 2], shifted, counts[k])) for k in range(threads)]
    )
    starts = np.zeros(bands + 1, dtype=np.int64)
    np.cumsum(counts.sum(axis=0), out=starts[1:])
    cursors = np.empty((threads, row), dtype=np.int64)[:, :bands]
    np.subtract(starts[:-1] + np.cumsum(counts, axis=0), counts, out=cursors)  # first slot a band
    sizes = (np.int64(width), np.int64(plane))
    modes = (bool(bilinear), bool(channels_last))
    timing = (np.int64(t0_ns), np.int64(t1_ns - t0_ns), _edges(bins, t1_ns - t0_ns))
    slots = (cells, uppers)
    run_parallel(
        [
            (
                _band_slots,
                (*events, *cuts[k : k + 2], *timing, *sizes, *modes, shifted, cursors[k], *slots),
            )
            for k in range(threads)
        ]
    )
    return BandSlots(starts, cells, uppers, threads)


def clear_step(plane: int, bilinear: bool, channels_last: bool) -> int:
    """How far above a recorded cell its event's upper bin lies: 0 in count mode."""
    return 0 if not bilinear else 2 if channels_last else 2 * plane


def clear_cells(grid: NDArray[np.float32], touched: NDArray[np.uint32], step: int = 0) -> None:
    """Set ``grid[touched] = 0`` and ``grid[touched + step] = 0`` (``clear_step``; duplicate
    indices are fine). Clearing more than was written is harmless: a reused tensor holds the last
    window's cells and zeros."""
    _clear(grid, touched, np.uint64(step))


def scale_channels(grid: NDArray[np.float32], factors: NDArray[np.float32]) -> None:
    """``grid`` (pixels, channels) float32, C-contiguous, times ``factors`` (channels,) in place,
    in one compiled pass over memory: at 260 x 346 x 26, 0.28 ms against 0.47 for torch's
    multiply on one thread (and up to 1.07 at two threads in a deblur, where its parallel loop
    waited for the second thread); split over two threads it took 0.37 (memory-bound)."""
    pattern = np.tile(np.ascontiguousarray(factors, np.float32), 16)  # 16 pixels' factors
    _scale(grid.reshape(-1), pattern)


def zero(grid: NDArray[np.float32]) -> None:
    """Set every cell of the flat ``grid`` to 0."""
    _zero(grid)
