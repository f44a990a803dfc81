"""EDI's latent frames in one compiled pass over the events (numba).

``edi.EventIntegrals`` (the reference, and the path without numba) sorts the events by pixel,
then takes an exp per piece and per (timestamp, pixel). Here the events are visited once, in
time order: each pixel keeps exp(c S) (multiplied by exp(+-c) at its events), the integral
of it so far (each event adds its time times the change, so no "last event time" is kept) and
S; at each timestamp the S image is copied out, and at the end each copy becomes
B exp(c S) / m_c. ``test/core/test_edi.py`` checks the two paths against each other.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from deblursr_core.compiled import numba
from deblursr_core.events import time_index

__all__ = ['AVAILABLE', 'edi_frames']

AVAILABLE = numba is not None


def _frames_kernel(t, x, y, p, t0, t1, frame, c, snap, order, out):  # pragma: no cover
    """out[order[j]] = clip(B exp(c S(t_j)) / m_c) with S(t_j) the sum of the first snap[j]
    events' polarities (``snap`` ascending) and m_c the exposure mean of exp(c S). The copies
    hold S (exact in float32), turned into exp(c S) by a table at the end: no overflow."""
    h, w = frame.shape
    size = h * w
    state = np.zeros((size, 3))  # exp(c S), its integral over the exposure so far, S
    for pixel in range(size):
        state[pixel, 0] = 1.0
    up, down = np.exp(c), np.exp(-c)
    scale = 1.0 / float(t1 - t0)
    flat_out = out.reshape(out.shape[0], size)
    low, high = 0, 0
    n = t.size
    j = 0
    for i in range(n + 1):
        while j < snap.size and snap[j] == i:
            target = flat_out[order[j]]
            for pixel in range(size):
                target[pixel] = state[pixel, 2]
            j += 1
        if i == n:
            break
        row = state[np.int64(y[i]) * w + np.int64(x[i])]
        now = float(t[i] - t0) * scale
        before = row[0]
        after = before * (up if p[i] > 0 else down)
        row[0] = after
        row[1] += now * (before - after)  # + now * before (its end), - now * after (a start)
        row[2] += p[i]
        low = min(low, int(row[2]))
        high = max(high, int(row[2]))
    table = np.empty(high - low + 1)
    for level in range(low, high + 1):
        table[level - low] = np.exp(c * level)
    flat_frame = frame.reshape(size)
    ratio = np.empty(size)
    for pixel in range(size):  # B / m_c; the last piece ends with the exposure (at 1)
        ratio[pixel] = flat_frame[pixel] / (state[pixel, 1] + state[pixel, 0])
    for k in range(out.shape[0]):
        target = flat_out[k]
        for pixel in range(size):
            value = table[int(target[pixel]) - low] * ratio[pixel]
            target[pixel] = min(max(value, 0.0), 1.0)


_kernel = numba.njit(cache=True, nogil=True)(_frames_kernel) if AVAILABLE else None


def edi_frames(
    frame: NDArray[np.float32],
    window: NDArray,
    t0: int,
    t1: int,
    timestamps: NDArray[np.int64],
    c: float,
) -> NDArray[np.float32]:
    """EDI's latent frames (N, H, W) float32 in [0, 1] at ``timestamps`` (inside [t0, t1]; events
    at a timestamp count) from the blurry ``frame`` (H, W) and the exposure's validated events."""
    order = np.argsort(timestamps, kind='stable')
    t = window['t']
    snap = np.array([time_index(t, int(v), 'right') for v in timestamps[order]], np.int64)
    out = np.empty((timestamps.size, *frame.shape), np.float32)
    _kernel(
        t, window['x'], window['y'], window['p'], int(t0), int(t1),
        np.ascontiguousarray(frame, np.float32), float(c), snap, order.astype(np.int64), out,
    )  # fmt: skip
    return out
