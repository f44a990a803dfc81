"""Compiled (numba) decoders for the stateful word encodings, evt3 and libcaer_cmp.

Both encodings are sequential state machines: every word either sets a register (time, y or x,
vector base) or emits events with the registers' current values. The vectorized numpy decoders
(``evt3.py``, ``libcaer_cmp.py``) evaluate the registers at every word with cumulative sums and
lookups, a dozen passes over the packet plus a fixed cost of tens of numpy calls per packet. Here
the machine runs as written, one pass per word, straight into the ``EVENT_DTYPE`` output: about
10x faster on the small packets drivers send (see ``bench/bench_decoders.py``). The numpy
decoders stay as the reference (and the fallback without numba); ``test_decoders_jit.py`` checks
that both give identical events, triggers, drop counts, errors and stream state.

Each kernel makes one pass into output the caller allocates (numpy allocates faster than numba
returns a new record array): room for one event per word, which only a packet dense in vector
words exceeds. Then a counting pass sizes the output exactly and the packet is decoded again.
A kernel stops at the first word of an unknown type. The stream state goes in and out as a small
int64 array; the caller commits it only when the packet decoded, so a bad packet leaves the
stream as it was.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from deblursr_core.events import EVENT_DTYPE
from deblursr_ros.decoders.packet import TRIGGER_DTYPE, trimmed

try:
    import numba
except ImportError:  # numba is a requirement; without it the numpy decoders are used
    numba = None

__all__ = ['AVAILABLE', 'decode_evt3_words', 'decode_libcaer_cmp_words']

AVAILABLE = numba is not None

# evt3 word types (EVT 3.0 spec; deblursr_ros/decoders/evt3.py)
_E_ADDR_Y, _E_ADDR_X, _E_VECT_BASE_X, _E_VECT_12, _E_VECT_8, _E_TIME_LOW = 0, 2, 3, 4, 5, 6
_E_TIME_HIGH, _E_EXT_TRIGGER = 8, 10
_E_KNOWN_MASK = sum(1 << c for c in (0x0, 0x2, 0x3, 0x4, 0x5, 0x6, 0x7, 0x8, 0x9, 0xA, 0xE, 0xF))
# libcaer_cmp word types (deblursr_ros/decoders/libcaer_cmp.py)
_C_TIME_HIGH, _C_TIME_LOW, _C_ADDR_X, _C_ADDR_Y, _C_VECT_BASE_Y, _C_VECT_8 = range(6)
_US_TO_NS = 1000
_E_COMMON = 1 << _E_ADDR_Y | 1 << _E_ADDR_X | 1 << _E_TIME_LOW
_C_COMMON = 1 << _C_TIME_LOW | 1 << _C_ADDR_X | 1 << _C_ADDR_Y

# evt3 state slots (Evt3State's fields)
EVT3_STATE = ('has_valid_time', 'has_time_high', 'time_high_us', 'time_low_us', 'y', 'base_x',
              'vector_on')  # fmt: skip
# libcaer_cmp state slots (LibcaerCmpState's carried fields)
LIBCAER_CMP_STATE = ('x', 'base_y', 'vector_on')


def _popcount(v: int) -> int:
    n = 0
    while v:
        v &= v - 1
        n += 1
    return n


def _write_single(out, n, t, x, y, w, is_event, unchecked, width, height, unsorted, last_t):
    """Write the event of word ``w`` (polarity bit 11) at ``out[n]`` whether or not it is one,
    and keep it (advance n) if it is an event inside the sensor. Returns (n, 1 if it is an event
    outside the sensor (dropped), unsorted, last kept t)."""
    out[n].t = t
    out[n].x = x
    out[n].y = y
    out[n].p = ((w >> 10) & 2) - 1
    inside = unchecked | (np.int64(x < width) & np.int64(y < height))
    keep = is_event & inside
    unsorted |= keep & np.int64(t < last_t)
    return n + keep, is_event & (1 - inside), unsorted, t if keep else last_t


def _write_vector(out, n, t, mask, first, fixed, along_x, on, check, width, height):
    """The events of a vector word: bit i of ``mask`` set = one event at coordinate ``first + i``
    (x when ``along_x``, else y; modulo 2^16) and ``fixed`` on the other axis. Returns (n after,
    events dropped outside the sensor), or n = -1 when ``out`` has no room."""
    dropped = 0
    bit = 0
    while mask:
        if mask & 1:
            moving = (first + bit) & 0xFFFF
            x = moving if along_x else fixed
            y = fixed if along_x else moving
            if check and (x >= width or y >= height):
                dropped += 1
            elif n == out.size:
                return -1, 0
            else:
                out[n].t = t
                out[n].x = x
                out[n].y = y
                out[n].p = 2 * on - 1
                n += 1
        mask >>= 1
        bit += 1
    return n, dropped


_OK, _NO_ROOM = -1, -2  # kernel status; >= 0: index of the first word of unknown type


def _evt3_count(words, known_mask):
    """(status, events, triggers): the room a packet needs."""
    n_events = 0
    n_triggers = 0
    for i in range(words.size):
        w = np.int64(words[i])
        c = w >> 12
        if not (known_mask >> c) & 1:
            return i, 0, 0
        if c == _E_ADDR_X:
            n_events += 1
        elif c == _E_VECT_12:
            n_events += _popcount(w & 0xFFF)
        elif c == _E_VECT_8:
            n_events += _popcount(w & 0xFF)
        elif c == _E_EXT_TRIGGER:
            n_triggers += 1
    return _OK, n_events, n_triggers


def _evt3_decode(words, state, width, height, jitter, known_mask, out, triggers):
    """Decode one packet into ``out`` / ``triggers``; updates ``state`` in place. Returns
    (status, events written, triggers written, events dropped outside width x height, 1 if some
    t steps back)."""
    valid = state[0] != 0
    common = _E_COMMON if valid else 0  # the fast path is for words after the first valid time
    has_high = state[1] != 0
    high_us = state[2]
    low_us = state[3]
    y = state[4]
    base_x = state[5]
    von = state[6]
    check = width > 0 and height > 0
    unchecked = np.int64(not check)
    room = out.size
    n = nt = dropped = unsorted = 0
    last_t = np.int64(-(1 << 62))
    for i in range(words.size):
        w = np.int64(words[i])
        c = w >> 12
        if (common >> c) & 1 & np.int64(n < room):
            # ADDR_Y, ADDR_X and TIME_LOW, 9 in 10 words of a real stream, without branches
            # (their order is random, so branches mispredict): the selects compile to cmov and
            # the event is written always, kept by advancing n
            y = w & 0x7FF if c == _E_ADDR_Y else y
            low_us = w & 0xFFF if c == _E_TIME_LOW else low_us
            t = (high_us + low_us) * _US_TO_NS
            is_event = np.int64(c == _E_ADDR_X)
            n, outside, unsorted, last_t = _write_single(
                out, n, t, w & 0x7FF, y, w, is_event, unchecked, width, height, unsorted, last_t
            )
            dropped += outside
            continue
        if not (known_mask >> c) & 1:
            return i, 0, 0, 0, 0
        if c == _E_TIME_HIGH:
            h = w & 0xFFF
            prev = (high_us >> 12) & 0xFFF
            wraps = high_us >> 24
            if h < prev and prev - h > jitter:
                wraps += 1
            high_us = (wraps << 24) | (h << 12)
            has_high = True
            continue
        if c == _E_TIME_LOW:
            low_us = w & 0xFFF
            if has_high:
                valid = True
                common = _E_COMMON
            continue
        if not valid:  # before the stream's first TIME_HIGH then TIME_LOW only time counts
            continue
        if c == _E_ADDR_Y:
            y = w & 0x7FF
        elif c == _E_VECT_BASE_X:
            base_x = w & 0x7FF
            von = (w >> 11) & 1
        elif c == _E_ADDR_X or c == _E_VECT_12 or c == _E_VECT_8:
            t = (high_us + low_us) * _US_TO_NS
            if c == _E_ADDR_X:  # a single event comes here only when out is full
                mask, first, on = 1, w & 0x7FF, (w >> 11) & 1
            else:
                bits = 12 if c == _E_VECT_12 else 8
                mask, first, on = w & ((1 << bits) - 1), base_x, von
                base_x = (base_x + bits) & 0xFFFF
            before = n
            n, outside = _write_vector(out, n, t, mask, first, y, True, on, check, width, height)
            if n < 0:
                return _NO_ROOM, 0, 0, 0, 0
            dropped += outside
            if n > before:
                unsorted |= np.int64(t < last_t)
                last_t = t
        elif c == _E_EXT_TRIGGER:
            if nt == triggers.size:
                return _NO_ROOM, 0, 0, 0, 0
            triggers[nt].t = (high_us + low_us) * _US_TO_NS
            triggers[nt].id = (w >> 8) & 0xF
            triggers[nt].edge = w & 1
            nt += 1
    state[0] = 1 if valid else 0
    state[1] = 1 if has_high else 0
    state[2] = high_us
    state[3] = low_us
    state[4] = y
    state[5] = base_x
    state[6] = von
    return _OK, n, nt, dropped, unsorted


def _cmp_count(words):
    """(status, events): the room a batch of packets needs."""
    n_events = 0
    for i in range(words.size):
        w = np.int64(words[i])
        c = w >> 12
        if c > _C_VECT_8:
            return i, 0
        if c == _C_ADDR_Y:
            n_events += 1
        elif c == _C_VECT_8:
            n_events += _popcount(w & 0xFF)
    return _OK, n_events


def _cmp_decode(words, starts, bases, state, width, height, out):
    """Decode packets ``words[starts[j]:starts[j + 1]]`` with time bases ``bases[j]`` (ns) into
    ``out``; updates ``state`` in place. Returns (status, events written, dropped, 1 if some t
    steps back)."""
    x, base_y, von = state[0], state[1], state[2]
    check = width > 0 and height > 0
    unchecked = np.int64(not check)
    room = out.size
    n = dropped = unsorted = 0
    last_t = np.int64(-(1 << 62))
    for j in range(bases.size):
        base = bases[j]
        high_ns = base  # the time offset restarts at 0 in every packet
        low_us = np.int64(0)
        end = starts[j + 1] if j + 1 < bases.size else words.size
        for i in range(starts[j], end):
            w = np.int64(words[i])
            c = w >> 12
            if (_C_COMMON >> c) & 1 & np.int64(n < room):
                # TIME_LOW, ADDR_X and ADDR_Y without branches (see _evt3_decode)
                low_us = w & 0xFFF if c == _C_TIME_LOW else low_us
                x = w & 0x7FF if c == _C_ADDR_X else x
                t = high_ns + low_us * _US_TO_NS
                is_event = np.int64(c == _C_ADDR_Y)
                n, outside, unsorted, last_t = _write_single(
                    out,
                    n,
                    t,
                    x,
                    w & 0x7FF,
                    w,
                    is_event,
                    unchecked,
                    width,
                    height,
                    unsorted,
                    last_t,
                )
                dropped += outside
                continue
            if c == _C_TIME_HIGH:
                high_ns = base + ((w & 0xFFF) << 12) * _US_TO_NS
            elif c == _C_TIME_LOW:
                low_us = w & 0xFFF
            elif c == _C_ADDR_X:
                x = w & 0x7FF
            elif c == _C_VECT_BASE_Y:
                base_y = w & 0x7FF
                von = (w >> 11) & 1
            elif c == _C_ADDR_Y or c == _C_VECT_8:
                t = high_ns + low_us * _US_TO_NS
                if c == _C_ADDR_Y:  # a single event comes here only when out is full
                    mask, first, on = 1, w & 0x7FF, (w >> 11) & 1
                else:
                    mask, first, on = w & 0xFF, base_y, von
                    base_y = (base_y + 8) & 0xFFFF
                before = n
                n, outside = _write_vector(
                    out, n, t, mask, first, x, False, on, check, width, height
                )
                if n < 0:
                    return _NO_ROOM, 0, 0, 0
                dropped += outside
                if n > before:
                    unsorted |= np.int64(t < last_t)
                    last_t = t
            else:
                return i, 0, 0, 0
    state[0] = x
    state[1] = base_y
    state[2] = von
    return _OK, n, dropped, unsorted


if AVAILABLE:
    _jit = numba.njit(cache=True, nogil=True)
    _popcount = _jit(_popcount)
    _write_single = _jit(_write_single)
    _write_vector = _jit(_write_vector)
    _evt3_count = _jit(_evt3_count)
    _evt3_decode = _jit(_evt3_decode)
    _cmp_count = _jit(_cmp_count)
    _cmp_decode = _jit(_cmp_decode)

_FIRST_TRIGGERS = 64  # room for triggers on the first try (a camera gives a few per packet)


def _finish(out: NDArray, n: int, unsorted: int) -> NDArray:
    if unsorted:
        # stable: events of one time keep their stream order (evt3 TIME_HIGH may jitter back)
        events = out[:n]
        return events[np.argsort(events['t'], kind='stable')]
    return trimmed(out, n)


def decode_evt3_words(
    words: NDArray[np.uint16], state: NDArray[np.int64], width: int, height: int, jitter: int
) -> tuple[int, NDArray | None, NDArray | None, int, NDArray[np.int64]]:
    """(first bad word or -1, events, triggers, dropped, new state). ``state``: EVT3_STATE
    values, not modified."""
    n_events, n_triggers = words.size, _FIRST_TRIGGERS
    for _ in range(2):
        new = state.copy()
        out = np.empty(n_events, dtype=EVENT_DTYPE)
        trig = np.empty(n_triggers, dtype=TRIGGER_DTYPE)
        status, n, nt, dropped, unsorted = _evt3_decode(
            words, new, width, height, jitter, _E_KNOWN_MASK, out, trig
        )
        if status != _NO_ROOM:
            break
        status, n_events, n_triggers = _evt3_count(words, _E_KNOWN_MASK)
        if status != _OK:
            break
    if status != _OK:
        return status, None, None, 0, state
    return _OK, _finish(out, n, unsorted), trimmed(trig, nt), dropped, new


def decode_libcaer_cmp_words(
    words: NDArray[np.uint16],
    starts: NDArray[np.int64],
    bases: NDArray[np.int64],
    state: NDArray[np.int64],
    width: int,
    height: int,
) -> tuple[int, NDArray | None, int, NDArray[np.int64]]:
    """(first bad word or -1, events, dropped, new state) of packets concatenated in ``words``
    (packet j starts at ``starts[j]``, time base ``bases[j]`` ns). ``state``: LIBCAER_CMP_STATE
    values, not modified."""
    n_events = words.size
    for _ in range(2):
        new = state.copy()
        out = np.empty(n_events, dtype=EVENT_DTYPE)
        status, n, dropped, unsorted = _cmp_decode(words, starts, bases, new, width, height, out)
        if status != _NO_ROOM:
            break
        status, n_events = _cmp_count(words)
        if status != _OK:
            break
    if status != _OK:
        return status, None, 0, state
    return _OK, _finish(out, n, unsorted), dropped, new


def warm_up() -> None:
    """Compile (or load from numba's cache) every kernel, so the first packets of a live stream
    are not held up by it (about 2 s to compile, 0.3 s from the cache). Each packet here runs
    out of room, so the counting kernels are compiled too. Every kernel twice: on words of
    their own and on read-only ones, which numba compiles apart and which a live stream gives
    (a message's bytes read in place, ``cdr.py``): left to the first packet, compiling one took
    0.7-1.0 s on the node's main thread (4-6 ms from the cache), the stream's first windows
    waiting."""
    if not AVAILABLE:
        return
    evt3 = np.array([0x8000, 0x6000, 0x4FFF], dtype=np.uint16)  # a time, then a 12-event vector
    cmp = np.array([0x5FFF], dtype=np.uint16)  # an 8-event vector
    zero = np.zeros(1, dtype=np.int64)
    for writable in (True, False):
        for words in (evt3, cmp):
            words.setflags(write=writable)
        decode_evt3_words(evt3, np.zeros(len(EVT3_STATE), dtype=np.int64), 346, 260, 10)
        decode_libcaer_cmp_words(cmp, zero, zero, np.zeros(3, dtype=np.int64), 346, 260)
