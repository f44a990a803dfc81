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
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

try:
    import numba
except ImportError:  # numba is a requirement; without it the numpy voxelizer is used
    numba = None

__all__ = ['AVAILABLE', 'voxelize_into']

AVAILABLE = numba is not None


def _voxel_kernel(t, x, y, p, t0, duration, edges, width, plane, bilinear, hwc, grid):
    bins = edges.size + 1
    channels = 2 * bins
    scale = bins / duration
    b = 0  # count mode: the bin of the current event (the events are time-sorted)
    for i in range(t.size):
        offset = t[i] - t0
        pixel = np.int64(y[i]) * width + np.int64(x[i])
        negative = np.int64(p[i] < 0)
        if hwc:
            base = pixel * channels + negative
            step = 2
        else:
            base = negative * plane + pixel
            step = 2 * plane
        if not bilinear:
            while b < bins - 1 and offset >= edges[b]:  # no division per event
                b += 1
            grid[base + b * step] += np.float32(1.0)
            continue
        position = min(max(np.float64(offset) * scale - 0.5, 0.0), bins - 1.0)
        k = min(np.int64(np.floor(position)), bins - 1)
        upper = np.float32(position - k)
        grid[base + k * step] += np.float32(1.0) - upper
        grid[base + min(k + 1, bins - 1) * step] += upper


_kernel = numba.njit(cache=True, nogil=True)(_voxel_kernel) if AVAILABLE else None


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
) -> None:
    """Add the (validated, inside-the-exposure) events of ``window`` into the flat float32
    ``grid`` of 2 * bins * plane cells: (2*bins, H, W) order, or (H, W, 2*bins) with
    ``channels_last``. The events must be time-sorted (``validate_events`` checks it)."""
    duration = t1_ns - t0_ns
    _kernel(
        window['t'],
        window['x'],
        window['y'],
        window['p'],
        np.int64(t0_ns),
        np.int64(duration),
        -(-np.arange(1, bins, dtype=np.int64) * duration // bins),  # bin b starts at edges[b-1]
        np.int64(width),
        np.int64(plane),
        bool(bilinear),
        bool(channels_last),
        grid,
    )
