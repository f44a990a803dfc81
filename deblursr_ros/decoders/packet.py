"""What decoding one packet gives: events, trigger edges and how many events were dropped."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from deblursr_core.events import EVENT_DTYPE

__all__ = ['TRIGGER_DTYPE', 'DecodedPacket', 'empty_triggers', 'pack_events']

# External trigger edges (evt3 EXT_TRIGGER words, the deprecated 'trigger' encoding):
# t in sensor-time ns like events, id = trigger channel, edge = 1 rising / 0 falling.
TRIGGER_DTYPE = np.dtype([('t', '<i8'), ('id', 'u1'), ('edge', 'u1')])


def empty_triggers() -> NDArray:
    """A trigger array with no triggers."""
    return np.empty(0, dtype=TRIGGER_DTYPE)


@dataclass(frozen=True)
class DecodedPacket:
    """The result of decoding one message.

    ``events``: time-sorted ``EVENT_DTYPE`` array inside the sensor; ``triggers``:
    ``TRIGGER_DTYPE`` array in stream order; ``n_out_of_bounds``: events dropped because they
    fell outside the header's width x height.
    """

    events: NDArray
    triggers: NDArray = field(default_factory=empty_triggers)
    n_out_of_bounds: int = 0


def pack_events(
    t: NDArray, x: NDArray, y: NDArray, on: NDArray, width: int, height: int
) -> tuple[NDArray, int]:
    """Columns (t ns, x, y, on in {0, 1}) -> (time-sorted EVENT_DTYPE array, number dropped).

    Events with ``x >= width`` or ``y >= height`` are dropped and counted (as the upstream
    ros-event-camera decoders do); a width or height of 0 means 'unknown' and checks nothing.
    Sorting is stable and only done when the times are not already non-decreasing (evt3 time
    may step back a little when the sensor's TIME_HIGH jitters).
    """
    n_dropped = 0
    if width > 0 and height > 0 and t.size and (x.max() >= width or y.max() >= height):
        inside = (x < width) & (y < height)
        n_dropped = int(t.size - np.count_nonzero(inside))
        t, x, y, on = t[inside], x[inside], y[inside], on[inside]
    if t.size > 1 and np.any(t[1:] < t[:-1]):
        # sort the plain columns (faster than moving 15-byte records); timsort: nearly sorted
        order = np.argsort(t, kind='stable')
        t, x, y, on = t[order], x[order], y[order], on[order]
    events = np.empty(t.size, dtype=EVENT_DTYPE)
    events['t'] = t
    events['x'] = x
    events['y'] = y
    # on in {0, 1} -> p in {-1, +1}
    events['p'] = on.astype(np.int8, copy=False) * np.int8(2) - np.int8(1)
    return events, n_dropped
