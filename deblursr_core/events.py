"""The one event array type used everywhere, its validation and time-window slicing.

Events are a 1-D numpy structured array of ``EVENT_DTYPE``: ``t`` in integer nanoseconds (sensor
time), ``x``/``y`` pixel coordinates, ``p`` = +1 / -1, sorted by ``t`` (ties in any order).
"""

from __future__ import annotations

import bisect

import numpy as np
from numpy.typing import ArrayLike, NDArray

from deblursr_core import events_scan
from deblursr_core.errors import EventError

__all__ = [
    'EVENT_DTYPE',
    'empty_events',
    'make_events',
    'normalized_time',
    'slice_window',
    'time_index',
    'validate_events',
]

EVENT_DTYPE = np.dtype([('t', '<i8'), ('x', '<u2'), ('y', '<u2'), ('p', 'i1')])


def empty_events() -> NDArray:
    """An event array with no events."""
    return np.empty(0, dtype=EVENT_DTYPE)


def _as_1d(name: str, values: ArrayLike) -> NDArray:
    array = np.asarray(values)
    if array.ndim != 1:
        raise EventError(f'{name} must be 1-D, got shape {array.shape}: pass one value per event')
    if array.size == 0:
        return array.astype(np.int64)
    if array.dtype.kind not in 'iub':
        raise EventError(
            f'{name} must hold integers, got dtype {array.dtype}: convert times to integer ns and '
            'coordinates to pixel indices first'
        )
    return array


def make_events(
    t: ArrayLike, x: ArrayLike, y: ArrayLike, p: ArrayLike, *, sort: bool = True
) -> NDArray:
    """Build a validated ``EVENT_DTYPE`` array from per-event columns.

    ``p`` may be +1/-1 or 1/0 (0 is read as -1, the convention of most sensors). With ``sort``
    the events are stably sorted by time when they are not already; without it unsorted input is
    an error.
    """
    columns = [_as_1d(name, v) for name, v in (('t', t), ('x', x), ('y', y), ('p', p))]
    sizes = {c.shape[0] for c in columns}
    if len(sizes) != 1:
        lengths = ', '.join(f'{n}={c.shape[0]}' for n, c in zip('txyp', columns, strict=True))
        raise EventError(f'event columns must have one length, got {lengths}')
    t_col, x_col, y_col, p_col = (c.astype(np.int64) for c in columns)
    for name, col in (('x', x_col), ('y', y_col)):
        if col.size and (col.min() < 0 or col.max() > np.iinfo(np.uint16).max):
            raise EventError(
                f'{name} must be in [0, 65535], found [{col.min()}, {col.max()}]: '
                'coordinates are pixel indices'
            )
    p_col = np.where(p_col == 0, -1, p_col)
    events = np.empty(t_col.shape[0], dtype=EVENT_DTYPE)
    events['t'], events['x'], events['y'] = t_col, x_col, y_col
    bad_p = (p_col != 1) & (p_col != -1)
    if bad_p.any():
        raise EventError(
            f'polarity must be +1/-1 (or 1/0), found {np.unique(p_col[bad_p])[:5].tolist()}'
        )
    events['p'] = p_col
    if sort and events.size > 1 and np.any(np.diff(t_col) < 0):
        events = events[np.argsort(t_col, kind='stable')]
    validate_events(events)
    return events


def validate_events(events: NDArray, height: int | None = None, width: int | None = None) -> None:
    """Raise ``EventError`` naming the problem unless ``events`` is a valid, time-sorted
    ``EVENT_DTYPE`` array whose coordinates lie inside a ``height`` x ``width`` image."""
    if not isinstance(events, np.ndarray):
        raise EventError(
            f'events must be a numpy array of EVENT_DTYPE, got {type(events).__name__}: '
            'build one with make_events(t, x, y, p)'
        )
    if events.dtype != EVENT_DTYPE:
        raise EventError(
            f'events must have dtype EVENT_DTYPE {EVENT_DTYPE.descr}, got {events.dtype}: '
            'build one with make_events(t, x, y, p)'
        )
    if events.ndim != 1:
        raise EventError(f'events must be 1-D, got shape {events.shape}')
    if events.size == 0:
        return
    t, p = events['t'], events['p']
    if events_scan.AVAILABLE:  # one compiled pass instead of five numpy ones
        is_sorted, good_p, top_x, top_y = events_scan.scan_events(events)
    else:
        is_sorted = not np.any(t[1:] < t[:-1])
        good_p = not ((p != 1) & (p != -1)).any()
        top_x = top_y = None
    if not is_sorted:
        first = int(np.argmax(t[1:] < t[:-1]))
        raise EventError(
            f'events must be sorted by t, but event {first + 1} (t={t[first + 1]}) precedes '
            f'event {first} (t={t[first]}): sort them or use make_events(..., sort=True)'
        )
    if not good_p:
        found = np.unique(p[(p != 1) & (p != -1)])[:5].tolist()
        raise EventError(f'polarity must be +1/-1, found {found}')
    for name, limit, top in (('x', width, top_x), ('y', height, top_y)):
        if limit is None:
            continue
        top = int(events[name].max()) if top is None else int(top)
        if top >= limit:
            size = 'width' if name == 'x' else 'height'
            raise EventError(
                f'event {name}={top} is outside the image ({size} {limit}): '
                'the events do not belong to this frame or the sensor size is wrong'
            )


def slice_window(events: NDArray, t0_ns: int, t1_ns: int) -> NDArray:
    """The events with ``t0_ns <= t <= t1_ns`` (closed interval) of a time-sorted array.

    Binary search on ``t``; returns a view, never a copy.
    """
    if t1_ns < t0_ns:
        raise EventError(f'window end t1={t1_ns} ns is before its start t0={t0_ns} ns')
    t = events['t']
    lo = time_index(t, t0_ns, 'left')
    return events[lo : time_index(t, t1_ns, 'right', lo)]


def time_index(t: NDArray, t_ns: int, side: str = 'left', lo: int = 0) -> int:
    """``np.searchsorted(t, t_ns, side)`` for the sorted ``t`` field of an event array, without
    the copy: on a strided field (a column of the structured array) numpy first copies it to
    contiguous memory, 8 bytes per event (45 ms at 10 M events); bisecting reads log2(n)
    elements. ``lo``: search from there on."""
    if side == 'left':
        return bisect.bisect_left(t, t_ns, lo)
    if side == 'right':
        return bisect.bisect_right(t, t_ns, lo)
    raise ValueError(f"side must be 'left' or 'right', got {side!r}")


def normalized_time(t_ns: ArrayLike, t0_ns: int, t1_ns: int) -> NDArray[np.float64]:
    """Map times in ns to the model's tau = 2 (t - t0) / (t1 - t0) - 1; the exposure ends map to
    exactly -1 and +1 (the arithmetic is done on integer offsets, then in float64)."""
    offset = np.asarray(t_ns, dtype=np.int64) - np.int64(t0_ns)
    return 2.0 * offset.astype(np.float64) / float(t1_ns - t0_ns) - 1.0
