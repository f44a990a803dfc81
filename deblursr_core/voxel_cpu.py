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

Reuse (``Voxelizer`` in ``voxel.py``): the kernel can record the flat index of every cell it
writes (``touched``, one slot per event and weight), and ``clear_cells`` zeroes exactly those, so
a reused tensor is cleared in time proportional to the events instead of the tensor's size.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from deblursr_core.compiled import numba

__all__ = ['AVAILABLE', 'clear_cells', 'voxelize_into']

AVAILABLE = numba is not None


def _voxel_kernel(t, x, y, p, t0, duration, edges, width, plane, bilinear, hwc, grid, touched):
    """Add every event's weights to ``grid``; record the cells in ``touched`` (slot i for event i
    in count mode, 2i and 2i + 1 for its lower and upper weight in bilinear mode) unless it is
    None (a None argument: numba compiles those stores out)."""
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
                touched[j] = cell
            continue
        position = min(max(np.float64(offset) * scale - 0.5, 0.0), bins - 1.0)
        k = min(np.int64(np.floor(position)), bins - 1)
        upper = np.float32(position - k)
        lower_cell = np.uint64(base + k * step)
        upper_cell = np.uint64(base + min(k + 1, bins - 1) * step)
        grid[lower_cell] += np.float32(1.0) - upper
        grid[upper_cell] += upper
        if touched is not None:
            touched[2 * j] = lower_cell
            touched[2 * j + 1] = upper_cell


def _clear(grid, touched):
    for i in range(touched.size):
        grid[np.uint64(touched[i])] = np.float32(0.0)


if AVAILABLE:
    _voxel_kernel = numba.njit(cache=True, nogil=True)(_voxel_kernel)
    _clear = numba.njit(cache=True, nogil=True)(_clear)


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
    touched: NDArray[np.int64] | None = None,
) -> None:
    """Add the (validated, inside-the-exposure) events of ``window`` into the flat float32
    ``grid`` of 2 * bins * plane cells: (2*bins, H, W) order, or (H, W, 2*bins) with
    ``channels_last``. The events must be time-sorted (``validate_events`` checks it).
    ``touched``: int64, ``len(window)`` slots (count) or twice that (bilinear), filled with the
    flat index of every cell written."""
    duration = t1_ns - t0_ns
    edges = -(-np.arange(1, bins, dtype=np.int64) * duration // bins)  # bin b starts at edges[b-1]
    if touched is not None and touched.size != len(window) * (2 if bilinear else 1):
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


def clear_cells(grid: NDArray[np.float32], touched: NDArray[np.int64]) -> None:
    """Set ``grid[touched] = 0`` (duplicate indices are fine)."""
    _clear(grid, touched)
