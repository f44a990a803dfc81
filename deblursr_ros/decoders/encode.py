"""Encoders for tests and synthetic bags: events -> the ``events`` bytes of an EventPacket.

Each one round-trips with its decoder (``EventDecoder().decode_bytes(encoding, data, ...)``
gives the events back) under the conditions in its docstring. Vectorized like the decoders.
Events are ``EVENT_DTYPE`` arrays sorted by t.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from deblursr_core.events import validate_events
from deblursr_ros.decoders.errors import EncodeError
from deblursr_ros.decoders.evt3 import EVT3_WRAP_JITTER
from deblursr_ros.decoders.libcaer import LIBCAER_ROLLOVER_US

__all__ = ['encode_evt3', 'encode_libcaer', 'encode_libcaer_cmp', 'encode_mono']

# the largest time step evt3 can carry unambiguously: a step of a whole 2^24 us clock period
# minus the jitter margin would read as jitter, not a wrap
EVT3_MAX_STEP_US = (1 << 24) - (EVT3_WRAP_JITTER + 1) * (1 << 12)


def _offsets_us(events: NDArray, time_base_ns: int, encoding: str) -> NDArray[np.int64]:
    validate_events(events)
    dt = events['t'] - np.int64(time_base_ns)
    if dt.size and dt[0] < 0:
        raise EncodeError(
            f'{encoding}: first event t={int(events["t"][0])} ns is before time_base '
            f'{time_base_ns} ns: pass a time_base at or before the first event'
        )
    if np.any(dt % 1000):
        i = int(np.argmax(dt % 1000 != 0))
        raise EncodeError(
            f'{encoding} carries whole microseconds, but event {i} has t - time_base = '
            f'{int(dt[i])} ns: round the times to multiples of 1000 ns'
        )
    return dt // 1000


def _check_coords(events: NDArray, encoding: str, x_limit: int, y_limit: int) -> None:
    for name, limit in (('x', x_limit), ('y', y_limit)):
        if events.size and int(events[name].max()) >= limit:
            raise EncodeError(
                f'{encoding} holds {name} < {limit}, found {name}={int(events[name].max())}: '
                'the sensor is too large for this encoding'
            )


def _changed(values: NDArray) -> NDArray[np.bool_]:
    """True at the first element and wherever the value differs from the one before."""
    out = np.ones(values.size, dtype=bool)
    out[1:] = values[1:] != values[:-1]
    return out


def _interleave(groups: list[tuple[NDArray[np.bool_], NDArray]]) -> bytes:
    """Per event, the words of every group whose flag is set, in group order."""
    counts = sum(flag.astype(np.int64) for flag, _ in groups)
    end = np.cumsum(counts)
    start = end - counts
    out = np.empty(int(end[-1]) if end.size else 0, dtype='<u2')
    slot = start.copy()
    for flag, word in groups:
        out[slot[flag]] = word[flag]
        slot += flag
    return out.tobytes()


def encode_evt3(events: NDArray, triggers: NDArray | None = None) -> bytes:
    """evt3 words: per event [TIME_HIGH] [TIME_LOW] [ADDR_Y] ADDR_X, each only when it changed;
    per trigger edge (TRIGGER_DTYPE: t, id, edge) [TIME_HIGH] [TIME_LOW] EXT_TRIGGER, after the
    events of its microsecond.

    t must be whole microseconds, and steps between events below ``EVT3_MAX_STEP_US``. A fresh
    decoder gives the times back exactly when the first event is before 2^24 us (16.7 s);
    later clocks come back shifted by a multiple of 2^24 us (evt3 sends no absolute time).
    """
    if triggers is not None and triggers.size:
        return _encode_evt3_with_triggers(events, triggers)
    t_us = _offsets_us(events, 0, 'evt3')
    _check_coords(events, 'evt3', 2048, 2048)
    if t_us.size > 1 and int(np.diff(t_us).max()) >= EVT3_MAX_STEP_US:
        raise EncodeError(
            f'evt3 cannot carry a time step of {int(np.diff(t_us).max())} us '
            f'(at most {EVT3_MAX_STEP_US - 1}): split the events into streams or fill the gap'
        )
    x = events['x'].astype(np.uint16)
    y = events['y'].astype(np.uint16)
    on = (events['p'] > 0).astype(np.uint16)
    high = t_us >> 12
    return _interleave(
        [
            (_changed(high), (0x8000 | (high & 0xFFF)).astype(np.uint16)),
            (_changed(t_us), (0x6000 | (t_us & 0xFFF)).astype(np.uint16)),
            (_changed(y), y),  # ADDR_Y = type 0
            (np.ones(x.size, dtype=bool), 0x2000 | (on << 11) | x),
        ]
    )


def _encode_evt3_with_triggers(events: NDArray, triggers: NDArray) -> bytes:
    t_events = _offsets_us(events, 0, 'evt3')
    _check_coords(events, 'evt3', 2048, 2048)
    t_triggers = triggers['t'].astype(np.int64)
    if np.any(t_triggers % 1000) or np.any(t_triggers < 0) or np.any(np.diff(t_triggers) < 0):
        raise EncodeError(
            'evt3 trigger edges need sorted, non-negative times in whole microseconds'
        )
    if np.any(triggers['id'] > 15):
        raise EncodeError(f'evt3 trigger ids are 0-15, found {int(triggers["id"].max())}')
    t_all = np.concatenate([t_events, t_triggers // 1000])
    is_trigger = np.concatenate([np.zeros(events.size, bool), np.ones(triggers.size, bool)])
    order = np.argsort(t_all, kind='stable')  # events first within a microsecond
    t_us, is_trigger = t_all[order], is_trigger[order]
    if t_us.size > 1 and int(np.diff(t_us).max()) >= EVT3_MAX_STEP_US:
        raise EncodeError(
            f'evt3 cannot carry a time step of {int(np.diff(t_us).max())} us '
            f'(at most {EVT3_MAX_STEP_US - 1}): split the events into streams or fill the gap'
        )
    n = t_us.size
    x, y, on = (np.zeros(n, np.uint16) for _ in range(3))
    event_at = np.flatnonzero(~is_trigger)  # positions of the events, in event order
    x[event_at] = events['x']
    y[event_at] = events['y']
    on[event_at] = events['p'] > 0
    new_y = np.zeros(n, bool)
    new_y[event_at] = _changed(events['y'].astype(np.uint16))
    trigger_word = np.zeros(n, np.uint16)
    trigger_word[is_trigger] = (
        0xA000 | (triggers['id'].astype(np.uint16) << 8) | (triggers['edge'] & 1)
    )
    high = t_us >> 12
    return _interleave(
        [
            (_changed(high), (0x8000 | (high & 0xFFF)).astype(np.uint16)),
            (_changed(t_us), (0x6000 | (t_us & 0xFFF)).astype(np.uint16)),
            (new_y, y),  # ADDR_Y = type 0
            (~is_trigger, 0x2000 | (on << 11) | x),
            (is_trigger, trigger_word),
        ]
    )


def encode_libcaer_cmp(events: NDArray, time_base: int) -> bytes:
    """libcaer_cmp words: per event [TIME_HIGH] [TIME_LOW] [ADDR_X] ADDR_Y, each only when it
    changed (ADDR_X always first: the decoder's x may be left from an earlier packet).

    ``time_base`` in ns; t - time_base must be whole microseconds below 2^24 us.
    """
    dt_us = _offsets_us(events, time_base, 'libcaer_cmp')
    _check_coords(events, 'libcaer_cmp', 2048, 2048)
    if dt_us.size and int(dt_us[-1]) >= 1 << 24:
        raise EncodeError(
            f'libcaer_cmp carries offsets below 2^24 us, the last event is {int(dt_us[-1])} us '
            'after time_base: split the events into packets of at most 16.7 s'
        )
    x = events['x'].astype(np.uint16)
    y = events['y'].astype(np.uint16)
    on = (events['p'] > 0).astype(np.uint16)
    high = dt_us >> 12
    low = dt_us & 0xFFF
    # the decoder starts every packet at high = low = 0: only send what differs from that
    first_high = _changed(high)
    first_low = _changed(dt_us)
    if high.size:
        first_high[0] = high[0] != 0
        first_low[0] = low[0] != 0
    return _interleave(
        [
            (first_high, high.astype(np.uint16)),  # TIME_HIGH = type 0
            (first_low, (0x1000 | low).astype(np.uint16)),
            (_changed(x), 0x2000 | x),
            (np.ones(x.size, dtype=bool), 0x3000 | (on << 11) | y),
        ]
    )


def encode_mono(events: NDArray, time_base: int) -> bytes:
    """mono words: ``p << 63 | y << 48 | x << 32 | (t - time_base)``; t - time_base in
    [0, 2^32) ns, y < 2^15."""
    validate_events(events)
    dt = events['t'] - np.int64(time_base)
    if dt.size and (dt.min() < 0 or dt.max() >= 1 << 32):
        raise EncodeError(
            f'mono carries t - time_base in [0, 2^32) ns, found [{int(dt.min())}, {int(dt.max())}]'
            ': split the events into packets of at most 4.29 s with their own time_base'
        )
    _check_coords(events, 'mono', 1 << 16, 1 << 15)
    word = (
        ((events['p'] > 0).astype(np.uint64) << np.uint64(63))
        | (events['y'].astype(np.uint64) << np.uint64(48))
        | (events['x'].astype(np.uint64) << np.uint64(32))
        | dt.astype(np.uint64)
    )
    return word.astype('<u8').tobytes()


def encode_libcaer(events: NDArray, time_base: int) -> bytes:
    """libcaer polarity events ``uint32 data; int32 ts_us`` (valid bit set); ts wraps at 2^31 us
    inside the packet, so steps between events must be below 2^31 us."""
    dt_us = _offsets_us(events, time_base, 'libcaer')
    _check_coords(events, 'libcaer', 1 << 15, 1 << 15)
    if dt_us.size > 1 and int(np.diff(dt_us).max()) >= LIBCAER_ROLLOVER_US:
        raise EncodeError(
            f'libcaer cannot carry a time step of {int(np.diff(dt_us).max())} us (below 2^31): '
            'split the events into packets'
        )
    out = np.empty(dt_us.size, dtype=[('data', '<u4'), ('ts', '<i4')])
    out['data'] = (
        (events['x'].astype(np.uint32) << 17)
        | (events['y'].astype(np.uint32) << 2)
        | ((events['p'] > 0).astype(np.uint32) << 1)
        | 1
    )
    out['ts'] = dt_us % LIBCAER_ROLLOVER_US
    return out.tobytes()
