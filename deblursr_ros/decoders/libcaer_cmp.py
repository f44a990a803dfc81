"""libcaer_cmp, libcaer_driver's compressed encoding (iniVation DAVIS / DVXplorer), vectorized.

16-bit words, type in the top 4 bits: 0 TIME_HIGH, 1 TIME_LOW (12 bits each of a microsecond
offset from ``time_base``), 2 ADDR_X (x, kept), 3 ADDR_Y (y, polarity: one event at the kept x),
4 VECT_BASE_Y (base y, polarity), 5 VECT_8 (mask: events at (x, base_y + i), then base_y += 8).
The time offset restarts at 0 in every message; x, base y and vector polarity carry over.
Time unit (settled on the real DAVIS346 recording, see test_decoders_real.py): ``time_base`` is
in ns and the offset in us, ``t_ns = time_base + (high << 12 | low) * 1000``.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import NDArray

from deblursr_ros.decoders import jit
from deblursr_ros.decoders.packet import DecodedPacket, EventWriter
from deblursr_ros.decoders.registers import (
    CHUNK_WORDS,
    checked_type_counts,
    count_field,
    increment_table,
    register_table,
    unknown_type_error,
)
from deblursr_ros.decoders.vectors import expand_event_words, vector_bases

__all__ = ['LibcaerCmpState', 'LibcaerCmpStream']

TIME_HIGH, TIME_LOW, ADDR_X, ADDR_Y, VECT_BASE_Y, VECT_8 = range(6)
# types 6-15 are written by no encoder (upstream's decoder skips them, its summary throws)
_KNOWN = np.arange(16) <= VECT_8
# packed register fields: 0 x, 1 time low, 2 time high, 3 vector base
_INCREMENT = increment_table({ADDR_X: 0, TIME_LOW: 1, TIME_HIGH: 2, VECT_BASE_Y: 3}, _KNOWN)
_RESTART = np.array([TIME_HIGH << 12, TIME_LOW << 12], dtype=np.uint16)
_US_TO_NS = 1000


@dataclass
class LibcaerCmpState:
    """The decoder registers that carry over from one packet to the next (and, with the time
    offset, from one chunk of a packet to the next)."""

    x: int = 0
    base_y: int = 0
    vector_on: int = 0
    time_high_ns: int = 0  # time_base + (TIME_HIGH << 12) us, in ns; reset at every packet
    time_low_us: int = 0  # reset at every packet


class LibcaerCmpStream:
    """Decodes the libcaer_cmp packets of one stream, in order. ``compiled``: use the numba
    decoder (``jit.py``, the default where numba is installed) or the vectorized numpy one (the
    reference); both give the same results."""

    def __init__(self, compiled: bool | None = None) -> None:
        self.compiled = jit.AVAILABLE if compiled is None else bool(compiled)
        self.reset()

    def reset(self) -> None:
        self.state = LibcaerCmpState()

    # The carried registers live in an int64 array (the compiled decoder's form, no conversion
    # per packet); ``state`` shows them as a LibcaerCmpState (time offset 0: it restarts at
    # every packet).
    @property
    def state(self) -> LibcaerCmpState:
        return LibcaerCmpState(*self._registers.tolist())

    @state.setter
    def state(self, value: LibcaerCmpState) -> None:
        self._registers = np.array(
            [int(getattr(value, name)) for name in jit.LIBCAER_CMP_STATE], dtype=np.int64
        )

    def decode(
        self, words: NDArray[np.uint16], time_base_ns: int, width: int, height: int
    ) -> DecodedPacket:
        """Decode one packet's words; raises ``MalformedPacketError`` on a word of unknown
        type (6-15), and then the stream state is as before the packet."""
        return self.decode_batch([words], [time_base_ns], width, height)

    def decode_batch(
        self, packets: list[NDArray[np.uint16]], time_bases_ns: list[int], width: int, height: int
    ) -> DecodedPacket:
        """Decode consecutive packets of the stream at once (one pass over all their words):
        the events of all, sorted by t. Each packet's time offset restarts at 0, as if decoded
        one by one. On a bad word, raises with the state as before the batch."""
        if self.compiled:
            return self._decode_compiled(packets, time_bases_ns, width, height)
        return self._decode_numpy(packets, time_bases_ns, width, height)

    def _decode_compiled(
        self, packets: list[NDArray[np.uint16]], time_bases_ns: list[int], width: int, height: int
    ) -> DecodedPacket:
        words = packets[0] if len(packets) == 1 else np.concatenate(packets)
        starts = np.zeros(len(packets), dtype=np.int64)
        if len(packets) > 1:
            starts[1:] = np.cumsum([p.size for p in packets[:-1]])
        bad, events, dropped, registers = jit.decode_libcaer_cmp_words(
            words,
            starts,
            np.asarray(time_bases_ns, dtype=np.int64),
            self._registers,
            width,
            height,
        )
        if bad >= 0:
            raise unknown_type_error(words, bad, 'libcaer_cmp', '{} (expected 0-5)')
        self._registers = registers
        return DecodedPacket(events, n_out_of_bounds=dropped)

    def _decode_numpy(
        self, packets: list[NDArray[np.uint16]], time_bases_ns: list[int], width: int, height: int
    ) -> DecodedPacket:
        st = replace(self.state, time_high_ns=int(time_bases_ns[0]), time_low_us=0)
        starts = np.zeros(len(packets), dtype=np.int64)
        if len(packets) == 1:
            words = packets[0]
        else:
            # a TIME_HIGH 0 and TIME_LOW 0 before every later packet restart its offset
            parts = [packets[0]]
            for p in packets[1:]:
                parts.extend((_RESTART, p))
            words = np.concatenate(parts)
            # packet j >= 1 starts at its restart words
            starts[1:] = np.cumsum([p.size + _RESTART.size for p in packets[:-1]]) - _RESTART.size
        bases = np.asarray(time_bases_ns, dtype=np.int64)
        code = words >> 12
        # histograms of the word types: refuse unknown types, size the output exactly and tell
        # each chunk whether it needs the vector path at all
        chunk_counts, counts = checked_type_counts(
            words, code, _KNOWN, 'libcaer_cmp', '{} (expected 0-5)'
        )
        capacity = int(counts[ADDR_Y])
        if counts[VECT_8]:
            capacity += int(np.bitwise_count(words[code == VECT_8] & 0xFF).sum())
        writer = EventWriter(capacity, width, height)
        for a, n in zip(range(0, max(words.size, 1), CHUNK_WORDS), chunk_counts, strict=True):
            b = a + CHUNK_WORDS
            _decode_chunk(words[a:b], code[a:b], a, st, starts, bases, writer, n)
        self.state = st
        events, n_dropped = writer.finish()
        return DecodedPacket(events, n_out_of_bounds=n_dropped)


def _decode_chunk(
    words: NDArray[np.uint16],
    code: NDArray[np.uint16],
    offset: int,
    st: LibcaerCmpState,
    starts: NDArray[np.int64],
    bases: NDArray[np.int64],
    writer: EventWriter,
    counts: NDArray[np.int64],
) -> None:
    """Decode up to CHUNK_WORDS words (of known types) at word ``offset`` of the batch into
    ``writer``, updating ``st``. ``counts``: the chunk's word-type histogram.

    The packets of the batch start at word ``starts`` and have time bases ``bases``; every
    TIME_HIGH carries its packet's time base (each packet after the first starts with one).
    """
    packed = np.cumsum(np.take(_INCREMENT, code))
    high_pos = np.flatnonzero(code == TIME_HIGH)
    high_us = (words[high_pos] & 0xFFF).astype(np.int64) << 12
    if bases.size > 1:
        packet = np.searchsorted(starts, high_pos + offset, side='right') - 1
        high_ns = high_us * _US_TO_NS + bases[packet]
    else:
        high_ns = high_us * _US_TO_NS + bases[0]
    high_table = register_table(st.time_high_ns, high_ns)
    low_table = register_table(st.time_low_us, np.compress(code == TIME_LOW, words) & 0xFFF)
    x_table = register_table(st.x, np.compress(code == ADDR_X, words) & 0x7FF)
    st.time_high_ns, st.time_low_us = int(high_table[-1]), int(low_table[-1])
    st.x = int(x_table[-1])

    plain = not counts[VECT_8]
    ev = np.flatnonzero(code == ADDR_Y if plain else (code == ADDR_Y) | (code == VECT_8))
    w = words[ev]
    c = packed[ev]
    t = high_table[count_field(c, 2)]
    t += (low_table * _US_TO_NS)[count_field(c, 1)]
    x = x_table[count_field(c, 0)]
    if plain:
        # polarity = bit 11: p = 2 * on - 1 (-1 wraps to 0xFFFF, whose low byte is int8 -1)
        writer.write(t, x, w & 0x7FF, ((w >> 10) & 2) - 1)
        if counts[VECT_BASE_Y]:  # no vector words: only VECT_BASE words change the registers
            base_words = words[code == VECT_BASE_Y]
            if base_words.size:
                st.base_y = int(base_words[-1] & 0x7FF)
                st.vector_on = int(base_words[-1] >> 11) & 1
        return
    y = (w & 0x7FF).astype(np.int64)
    on = (w >> 11) & 1
    vec = np.flatnonzero(w >= VECT_8 << 12)  # the only event type above ADDR_Y
    base_pos = np.flatnonzero(code == VECT_BASE_Y)
    base_words = words[base_pos].astype(np.int64)
    if vec.size:
        base_count = count_field(c[vec], 3)
        vbases, st.base_y = vector_bases(
            ev[vec], np.full(vec.size, 8), base_pos, base_words & 0x7FF, base_count, st.base_y
        )
        on_table = register_table(st.vector_on, (base_words >> 11) & 1)
        on[vec] = on_table[base_count]
        st.vector_on = int(on_table[-1])
        owner, y = expand_event_words(vec, w[vec] & 0xFF, vbases, y)
        t, x, on = t[owner], x[owner], on[owner]
        y &= 0xFFFF
    elif base_words.size:
        st.base_y = int(base_words[-1] & 0x7FF)
        st.vector_on = int(base_words[-1] >> 11) & 1
    writer.write(t, x, y, 2 * on - 1)
