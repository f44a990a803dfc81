"""One compiled pass (numba) over an event array for what ``validate_events`` checks: is it
time-sorted, are the polarities +1 / -1, how far do x and y reach.

The numpy checks take five passes over the packed 15-byte records (a sortedness compare, two
polarity compares, two maxima), each with its temporary array; at 10 M events they cost more than
voxelizing them. Without numba ``validate_events`` keeps the numpy checks.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

try:
    import numba
except ImportError:  # numba is a requirement; without it validate_events uses numpy
    numba = None

__all__ = ['AVAILABLE', 'scan_events']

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


_kernel = numba.njit(cache=True, nogil=True)(_scan_kernel) if AVAILABLE else None


def scan_events(events: NDArray) -> tuple[bool, bool, int, int]:
    """``(time-sorted, polarities all +1 / -1, max x, max y)`` of a non-empty EVENT_DTYPE
    array."""
    is_sorted, good_p, top_x, top_y = _kernel(events['t'], events['x'], events['y'], events['p'])
    return bool(is_sorted), bool(good_p), int(top_x), int(top_y)
