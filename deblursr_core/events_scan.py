"""Compiled passes (numba) over an event array: what ``validate_events`` checks (is it
time-sorted, are the polarities +1 / -1, how far do x and y reach), and the fields as the
per-event passes read them (``event_fields``).

The numpy checks take five passes over the packed records (a sortedness compare, two polarity
compares, two maxima), each with its temporary array; at 10 M events they cost more than
voxelizing them. Without numba ``validate_events`` keeps the numpy checks.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

try:
    import numba
except ImportError:  # numba is a requirement; without it validate_events uses numpy
    numba = None

__all__ = ['AVAILABLE', 'event_fields', 'scan_events']

AVAILABLE = numba is not None


def _scan_kernel(t, x, y, p):
    """(1 if time-sorted, 1 if every polarity is +1 / -1, max x, max y), without branches."""
    is_sorted = 1
    good_p = 1
    top_x = np.int64(x[0])
    top_y = np.int64(y[0])
    for i in range(1, t.size):
        is_sorted &= np.int64(t[i] >= t[i - 1])
        top_x = max(top_x, np.int64(x[i]))
        top_y = max(top_y, np.int64(y[i]))
    for i in range(p.size):
        good_p &= np.int64((p[i] == 1) | (p[i] == -1))
    return is_sorted, good_p, top_x, top_y


def _fields_kernel(t, x, y, p, width, t0, scale, pixel, time, polarity):  # pragma: no cover
    for i in range(x.size):
        pixel[i] = np.int32(y[i]) * np.int32(width) + np.int32(x[i])
        time[i] = (t[i] - t0) * scale  # in float64, stored in ``time``'s type
        polarity[i] = p[i]


_kernel = numba.njit(cache=True, nogil=True)(_scan_kernel) if AVAILABLE else None
_fields = numba.njit(cache=True, nogil=True)(_fields_kernel) if AVAILABLE else None


def scan_events(events: NDArray) -> tuple[bool, bool, int, int]:
    """``(time-sorted, polarities all +1 / -1, max x, max y)`` of a non-empty EVENT_DTYPE
    array."""
    is_sorted, good_p, top_x, top_y = _kernel(events['t'], events['x'], events['y'], events['p'])
    return bool(is_sorted), bool(good_p), int(top_x), int(top_y)


def event_fields(
    events: NDArray, width: int, t0: int, t1: int, time_dtype: type = np.float32
) -> tuple[NDArray[np.int32], NDArray, NDArray[np.int8]]:
    """(flat pixel y * width + x, time in exposures (t - t0) / (t1 - t0) as ``time_dtype``,
    polarity), each contiguous, for the compiled passes that visit every event: the packed
    records' fields are unaligned and strided, and the threshold estimate's two passes and
    EDI's latent pass ran 1.5-2x slower on them. Needs numba."""
    n = len(events)
    pixel = np.empty(n, np.int32)
    time = np.empty(n, time_dtype)
    polarity = np.empty(n, np.int8)
    _fields(
        events['t'], events['x'], events['y'], events['p'], np.int64(width), np.int64(t0),
        1.0 / float(t1 - t0), pixel, time, polarity,
    )  # fmt: skip
    return pixel, time, polarity
