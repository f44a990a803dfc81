"""EDI's latent frames in one compiled pass over the events (numba).

``edi.EventIntegrals`` (the reference, and the path without numba) sorts the events by pixel,
then takes an exp per piece and per (timestamp, pixel). Here the events' fields are read once
into contiguous arrays, then visited in time order: each pixel keeps exp(c S) (multiplied by
exp(+-c) at its events), the integral of it so far (each event adds its time times the change,
so no "last event time" is kept) and S; at each timestamp the S image is copied out, and at the
end each copy becomes B exp(c S) / m_c. At several threads the pixels go in bands of rows, each
band reading every event (3.0 ms on one thread at 89 k events and 260 x 346, 2.6 on two; the
pass on the packed records took 3.8). ``test/core/test_edi.py`` checks the two paths against
each other and the bands against one.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from deblursr_core.compiled import numba, row_bands, run_parallel
from deblursr_core.events import time_index
from deblursr_core.events_scan import event_fields

__all__ = ['AVAILABLE', 'edi_frames']

AVAILABLE = numba is not None


def _advance_kernel(pixel, now, p, lo, hi, up, down, state, levels):  # pragma: no cover
    """The events of pixels lo <= pixel < hi (``state`` holds the band's pixels from lo);
    ``levels``: the lowest and highest S reached, widened."""
    low, high = levels[0], levels[1]
    for i in range(pixel.size):
        q = pixel[i] - lo
        if q < 0 or q >= hi - lo:
            continue
        row = state[q]
        before = row[0]
        after = before * (up if p[i] > 0 else down)
        row[0] = after
        row[1] += now[i] * (before - after)  # + now * before (its end), - now * after (a start)
        row[2] += p[i]
        low = min(low, int(row[2]))
        high = max(high, int(row[2]))
    levels[0], levels[1] = low, high


def _frames_kernel(pixel, now, p, frame, c, snap, order, first, last, out):  # pragma: no cover
    """out[order[j]] = clip(B exp(c S(t_j)) / m_c) on the pixels first to last (rows of the
    flattened frame), with S(t_j) the sum of the first snap[j] events' polarities (``snap``
    ascending) and m_c the exposure mean of exp(c S). The copies hold S (exact in float32),
    turned into exp(c S) by a table at the end: no overflow. Each band of pixels reads every
    event and keeps its own: the values are the same for any bands."""
    h, w = frame.shape
    size = last - first
    state = np.zeros((size, 3))  # exp(c S), its integral over the exposure so far, S
    for q in range(size):
        state[q, 0] = 1.0
    up, down = np.exp(c), np.exp(-c)
    flat_out = out.reshape(out.shape[0], h * w)
    levels = np.zeros(2, np.int64)  # the lowest and highest S of the band's pixels
    done = 0
    for j in range(snap.size + 1):
        upto = pixel.size if j == snap.size else snap[j]
        if upto > done:  # the events since the last timestamp, over views from index 0
            views = (pixel[done:upto], now[done:upto], p[done:upto])
            _advance(*views, first, last, up, down, state, levels)
            done = upto
        if j == snap.size:
            break
        target = flat_out[order[j], first:last]
        for q in range(size):
            target[q] = state[q, 2]
    low, high = levels[0], levels[1]
    table = np.empty(high - low + 1)
    for level in range(low, high + 1):
        table[level - low] = np.exp(c * level)
    flat_frame = frame.reshape(h * w)[first:last]
    ratio = np.empty(size)
    for q in range(size):  # B / m_c; the last piece ends with the exposure (at 1)
        ratio[q] = flat_frame[q] / (state[q, 1] + state[q, 0])
    for k in range(out.shape[0]):
        target = flat_out[k, first:last]
        for q in range(size):
            value = table[int(target[q]) - low] * ratio[q]
            target[q] = min(max(value, 0.0), 1.0)


if AVAILABLE:
    _jit = numba.njit(cache=True, nogil=True)
    _advance = _jit(_advance_kernel)
    _kernel = _jit(_frames_kernel)


def edi_frames(
    frame: NDArray[np.float32],
    window: NDArray,
    t0: int,
    t1: int,
    timestamps: NDArray[np.int64],
    c: float,
    threads: int = 1,
) -> NDArray[np.float32]:
    """EDI's latent frames (N, H, W) float32 in [0, 1] at ``timestamps`` (inside [t0, t1]; events
    at a timestamp count) from the blurry ``frame`` (H, W) and the exposure's validated events;
    in ``threads`` bands of rows on the shared pool (each band reads every event: the same
    frames on any number)."""
    order = np.argsort(timestamps, kind='stable')
    t = window['t']
    snap = np.array([time_index(t, int(v), 'right') for v in timestamps[order]], np.int64)
    h, w = frame.shape
    out = np.empty((timestamps.size, h, w), np.float32)
    pixel, now, p = event_fields(window, w, t0, t1, np.float64)  # float64: EDI's own times
    args = (pixel, now, p, np.ascontiguousarray(frame, np.float32), float(c), snap,
            order.astype(np.int64))  # fmt: skip
    bands = row_bands(h, threads)
    run_parallel([(_kernel, (*args, r0 * w, r1 * w, out)) for r0, r1 in bands], threads)
    return out
