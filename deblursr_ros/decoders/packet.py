"""What decoding one packet gives: events, trigger edges and how many events were dropped."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from deblursr_core.events import EVENT_DTYPE

__all__ = [
    'TRIGGER_DTYPE',
    'DecodedPacket',
    'EventWriter',
    'empty_triggers',
    'pack_events',
    'trimmed',
]

# External trigger edges (evt3 EXT_TRIGGER words, the deprecated 'trigger' encoding):
# t in sensor-time ns like events, id = trigger channel, edge = 1 rising / 0 falling.
TRIGGER_DTYPE = np.dtype([('t', '<i8'), ('id', 'u1'), ('edge', 'u1')])


def empty_triggers() -> NDArray:
    """A trigger array with no triggers."""
    return np.empty(0, dtype=TRIGGER_DTYPE)


def trimmed(records: NDArray, n: int) -> NDArray:
    """The first ``n`` records of a buffer; copied when they fill less than half of it, so the
    buffer is not kept alive. Copied as bytes: numpy copies a packed structured dtype field by
    field, several times slower than a memcpy."""
    if 2 * n >= records.size:
        return records[:n]
    return records.view(np.uint8)[: n * records.itemsize].copy().view(records.dtype)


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


class EventWriter:
    """Builds a packet's ``EVENT_DTYPE`` array chunk by chunk, writing each chunk's columns
    straight into the output while they are still in cache (no per-column concatenation, no
    second pass over the whole packet), then drops and sorts like ``pack_events``.

    ``capacity``: an upper bound on the number of events (the buffer grows if it is exceeded).
    """

    def __init__(self, capacity: int, width: int, height: int) -> None:
        self._out = np.empty(max(capacity, 0), dtype=EVENT_DTYPE)
        self._size = 0
        self._width, self._height = width, height
        self._check = width > 0 and height > 0
        self._outside = False  # some event is outside width x height
        self._unsorted = False  # some t is below the one before it
        self._last_t: int | None = None

    def write(self, t: NDArray, x: NDArray, y: NDArray, p: NDArray) -> None:
        """Append events: ``t`` ns, ``x``, ``y`` (< 2^16) and ``p`` in {-1, +1} (any ints whose
        low byte is the int8 value, e.g. uint16 65535 for -1)."""
        n = t.size
        if n == 0:
            return
        end = self._size + n
        if end > self._out.size:
            grown = np.empty(max(end, 2 * self._out.size), dtype=EVENT_DTYPE)
            grown[: self._size] = self._out[: self._size]
            self._out = grown
        out = self._out[self._size : end]
        out['t'] = t
        out['x'] = x
        out['y'] = y
        np.copyto(out['p'], p, casting='unsafe')
        if self._check and not self._outside:
            self._outside = bool(x.max() >= self._width or y.max() >= self._height)
        if not self._unsorted:
            self._unsorted = bool(
                (self._last_t is not None and t[0] < self._last_t)
                or (n > 1 and np.any(t[1:] < t[:-1]))
            )
        self._last_t = int(t[-1])
        self._size = end

    def finish(self) -> tuple[NDArray, int]:
        """(time-sorted events inside the sensor, number dropped), as ``pack_events`` gives."""
        events = self._out[: self._size]
        n_dropped = 0
        if self._outside:
            inside = (events['x'] < self._width) & (events['y'] < self._height)
            n_dropped = int(events.size - np.count_nonzero(inside))
            events = events[inside]
        if self._unsorted:
            events = events[np.argsort(events['t'], kind='stable')]
        elif not self._outside:  # still a view of the buffer
            events = trimmed(self._out, self._size)
        return events, n_dropped
