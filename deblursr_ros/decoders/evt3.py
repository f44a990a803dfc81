"""Prophesee EVT 3.0, vectorized: 16-bit words, type in bits 12-15 (see the EVT 3.0 format spec,
docs.prophesee.ai "EVT 3.0 Format").

The stream is stateful across packets (metavision_driver leaves time_base = 0): the current y,
the vector base x and polarity, and the 24-bit microsecond clock with its wrap count all carry
over. Words before the stream's first TIME_HIGH then TIME_LOW carry no valid time: only their
time words are used. Time = (wraps << 24 | TIME_HIGH << 12 | TIME_LOW) us, in ns. A wrap is
counted when a TIME_HIGH is below the one before by more than ``EVT3_WRAP_JITTER``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from deblursr_ros.decoders import jit
from deblursr_ros.decoders.packet import TRIGGER_DTYPE, DecodedPacket, EventWriter
from deblursr_ros.decoders.registers import (
    CHUNK_WORDS,
    checked_type_counts,
    count_field,
    increment_table,
    register_table,
    unknown_type_error,
)
from deblursr_ros.decoders.vectors import expand_event_words, vector_bases

__all__ = ['EVT3_WRAP_JITTER', 'Evt3State', 'Evt3Stream']

ADDR_Y, ADDR_X, VECT_BASE_X, VECT_12, VECT_8, TIME_LOW = 0x0, 0x2, 0x3, 0x4, 0x5, 0x6
TIME_HIGH, EXT_TRIGGER = 0x8, 0xA
# 0x7 / 0xF (CONTINUED_4 / _12), 0xE (OTHERS) and 0x9 (padding, Lucid cameras) carry no events
_KNOWN = np.zeros(16, dtype=bool)
_KNOWN[[0x0, 0x2, 0x3, 0x4, 0x5, 0x6, 0x7, 0x8, 0x9, 0xA, 0xE, 0xF]] = True
# packed register fields: 0 y, 1 time low, 2 time high, 3 vector base
_INCREMENT = increment_table({ADDR_Y: 0, TIME_LOW: 1, TIME_HIGH: 2, VECT_BASE_X: 3}, _KNOWN)
# event word kinds: 1 single event, 2 VECT_12, 3 VECT_8 (triggers are found apart)
_KIND = np.zeros(16, dtype=np.uint8)
_KIND[[ADDR_X, VECT_12, VECT_8]] = [1, 2, 3]
EVT3_WRAP_JITTER = 10
_US_TO_NS = 1000


@dataclass
class Evt3State:
    """The decoder registers that carry over from one packet to the next."""

    has_valid_time: bool = False
    has_time_high: bool = (
        False  # a TIME_HIGH was seen (kept when its TIME_LOW is in a later packet)
    )
    time_high_us: int = 0  # wraps << 24 | TIME_HIGH << 12
    time_low_us: int = 0
    y: int = 0
    base_x: int = 0
    vector_on: int = 0


class Evt3Stream:
    """Decodes the evt3 packets of one stream, in order. ``compiled``: use the numba decoder
    (``jit.py``, the default where numba is installed) or the vectorized numpy one (the
    reference); both give the same results."""

    def __init__(self, compiled: bool | None = None) -> None:
        self.compiled = jit.AVAILABLE if compiled is None else bool(compiled)
        self.reset()

    def reset(self) -> None:
        self.state = Evt3State()

    # The registers live in an int64 array (the compiled decoder's form, no conversion per
    # packet); ``state`` shows them as an Evt3State.
    @property
    def state(self) -> Evt3State:
        r = self._registers.tolist()
        return Evt3State(bool(r[0]), bool(r[1]), *r[2:])

    @state.setter
    def state(self, value: Evt3State) -> None:
        self._registers = np.array(
            [int(getattr(value, name)) for name in jit.EVT3_STATE], dtype=np.int64
        )

    def decode(self, words: NDArray[np.uint16], width: int, height: int) -> DecodedPacket:
        """Decode one packet's words; raises ``MalformedPacketError`` on a word of unknown type,
        and then the stream state is as before the packet."""
        if not self.compiled:
            return self._decode_numpy(words, width, height)
        bad, events, triggers, dropped, registers = jit.decode_evt3_words(
            words, self._registers, width, height, EVT3_WRAP_JITTER
        )
        if bad >= 0:
            raise unknown_type_error(words, bad, 'evt3', '0x{:x}')
        self._registers = registers
        return DecodedPacket(events, triggers, dropped)

    def _decode_numpy(self, words: NDArray[np.uint16], width: int, height: int) -> DecodedPacket:
        code = words >> 12
        # histograms of the word types: refuse unknown types, size the output exactly and tell
        # each chunk whether it needs the vector / trigger paths at all
        chunk_counts, counts = checked_type_counts(words, code, _KNOWN, 'evt3', '0x{:x}')
        capacity = int(counts[ADDR_X])
        for word_type, mask in ((VECT_12, 0xFFF), (VECT_8, 0xFF)):
            if counts[word_type]:
                capacity += int(np.bitwise_count(words[code == word_type] & mask).sum())
        st = self.state  # a copy: committed only when the whole packet decoded
        writer = EventWriter(capacity, width, height)
        triggers = []
        for a, n in zip(range(0, max(words.size, 1), CHUNK_WORDS), chunk_counts, strict=True):
            b = a + CHUNK_WORDS
            trig = _decode_chunk(words[a:b], code[a:b], st, writer, n)
            if trig is not None:
                triggers.append(trig)
        self.state = st
        events, n_dropped = writer.finish()
        trig = np.concatenate(triggers) if triggers else np.empty(0, dtype=TRIGGER_DTYPE)
        return DecodedPacket(events, trig, n_dropped)


def _decode_chunk(
    words: NDArray[np.uint16],
    code: NDArray[np.uint16],
    st: Evt3State,
    writer: EventWriter,
    counts: NDArray[np.int64],
) -> NDArray | None:
    """Decode up to CHUNK_WORDS words (of known types) into ``writer``, updating ``st``; returns
    the chunk's triggers. ``counts``: the chunk's word-type histogram (a chunk without vector
    words takes the short path)."""
    plain = not (counts[VECT_12] or counts[VECT_8])
    packed = np.cumsum(np.take(_INCREMENT, code))

    # -- the clock: every time word counts, also those before the first valid time
    high_pos = np.flatnonzero(code == TIME_HIGH)
    high12 = (words[high_pos] & 0xFFF).astype(np.int64)
    prev = np.empty_like(high12)
    if high12.size:
        prev[0] = (st.time_high_us >> 12) & 0xFFF
        prev[1:] = high12[:-1]
    wrapped = (high12 < prev) & (prev - high12 > EVT3_WRAP_JITTER)
    high_us = ((st.time_high_us >> 24) + np.cumsum(wrapped)) << 24 | high12 << 12
    high_table = register_table(st.time_high_us, high_us)
    low_table = register_table(st.time_low_us, np.compress(code == TIME_LOW, words) & 0xFFF)

    st.time_high_us = int(high_table[-1])
    st.time_low_us = int(low_table[-1])
    start = 0 if st.has_valid_time else _first_valid_word(code, high_pos, st.has_time_high)
    st.has_time_high = st.has_time_high or bool(high_pos.size)
    if start > words.size:  # no valid time yet: nothing else counts
        return None
    st.has_valid_time = True

    if plain:
        ev = np.flatnonzero(code == ADDR_X)
    else:
        kind = np.take(_KIND, code)
        ev = np.flatnonzero(kind)
    if start:
        ev = ev[np.searchsorted(ev, start) :]
    skipped = packed[start - 1] if start else 0  # setters before the valid time do not count
    w = words[ev]
    c = packed[ev]
    y_table = register_table(st.y, np.compress(code == ADDR_Y, words) & 0x7FF)
    y_table[1 : 1 + int(count_field(np.int64(skipped), 0))] = st.y
    # TIME_LOW fills the 12 bits below TIME_HIGH, so | is +: scale the small tables, not t
    high_ns, low_ns = high_table * _US_TO_NS, low_table * _US_TO_NS
    t = high_ns[count_field(c, 2)]
    t += low_ns[count_field(c, 1)]
    y = y_table[count_field(c, 0)]
    st.y = int(y_table[-1])

    trig = None
    if counts[EXT_TRIGGER]:
        at = np.flatnonzero(code == EXT_TRIGGER)
        at = at[np.searchsorted(at, start) :] if start else at
        trig = np.empty(at.size, dtype=TRIGGER_DTYPE)
        trig['t'] = high_ns[count_field(packed[at], 2)] + low_ns[count_field(packed[at], 1)]
        trig['edge'] = words[at] & 1
        trig['id'] = (words[at] >> 8) & 0xF

    if plain:
        # ON = bit 11: p = 2 * on - 1 (-1 wraps to 0xFFFF, whose low byte is int8 -1)
        writer.write(t, w & 0x7FF, y, ((w >> 10) & 2) - 1)
        if counts[VECT_BASE_X]:  # only VECT_BASE words can change the vector registers
            _keep_last_base(words[code == VECT_BASE_X], skipped, st)
        return trig

    k = kind[ev]
    x = (w & 0x7FF).astype(np.int64)
    on = (w >> 11) & 1
    vec = np.flatnonzero(k > 1)
    if vec.size:
        base_pos = np.flatnonzero(code == VECT_BASE_X)
        base_words = words[base_pos].astype(np.int64)
        n_skip = int(count_field(np.int64(skipped), 3))
        base_values = base_words & 0x7FF
        base_on = (base_words >> 11) & 1
        base_values[:n_skip] = st.base_x
        base_on[:n_skip] = st.vector_on
        base_count = count_field(c[vec], 3)
        kv, wv = k[vec], w[vec]
        advance = np.where(kv == 2, 12, 8)
        bases, st.base_x = vector_bases(
            ev[vec], advance, base_pos, base_values, base_count, st.base_x
        )
        on_table = register_table(st.vector_on, base_on)
        on[vec] = on_table[base_count]
        st.vector_on = int(on_table[-1])
        masks = np.where(kv == 2, wv & 0xFFF, wv & 0xFF)
        owner, x = expand_event_words(vec, masks, bases, x)
        t, y, on = t[owner], y[owner], on[owner]
        x &= 0xFFFF
    elif counts[VECT_BASE_X]:
        _keep_last_base(words[code == VECT_BASE_X], skipped, st)
    writer.write(t, x, y, 2 * on - 1)
    return trig


def _keep_last_base(base_words: NDArray[np.uint16], skipped: int, st: Evt3State) -> None:
    """A chunk without vector words: the last VECT_BASE word after the valid time sets the
    vector registers."""
    base_words = base_words[int(count_field(np.int64(skipped), 3)) :]
    if base_words.size:
        st.base_x = int(base_words[-1] & 0x7FF)
        st.vector_on = int(base_words[-1] >> 11) & 1


def _first_valid_word(code: NDArray[np.uint8], high_pos: NDArray, had_high: bool) -> int:
    """Index of the first word after the first TIME_LOW that follows a TIME_HIGH (the word
    count + 1 when there is none). ``had_high``: an earlier packet ended with a TIME_HIGH but no
    TIME_LOW (upstream forgets that high and waits for the next one; we keep it, so a packet
    boundary loses no events)."""
    n = code.size
    if had_high:
        first_high = 0
    elif high_pos.size:
        first_high = int(high_pos[0])
    else:
        return n + 1
    lows = np.flatnonzero(code[first_high:] == TIME_LOW)
    return first_high + int(lows[0]) + 1 if lows.size else n + 1
