"""The decoders' fast paths give the plain reference's results: packets that span many
chunks, chunks with and without vector / trigger words, out-of-sensor and unsorted events."""

from __future__ import annotations

import itertools
from types import SimpleNamespace

import numpy as np
import pytest

from deblursr_core.events import EVENT_DTYPE
from deblursr_ros import EventDecoder
from deblursr_ros.decoders.packet import EventWriter, pack_events
from deblursr_ros.decoders.registers import CHUNK_WORDS
from deblursr_ros.decoders.vectors import expand_event_words

W, H = 346, 260


def packet(encoding: str, data: bytes, time_base: int = 0, width: int = W, height: int = H):
    return SimpleNamespace(
        encoding=encoding,
        events=data,
        time_base=time_base,
        width=width,
        height=height,
        is_bigendian=False,
    )


def mono_reference(data: bytes, time_base: int, width: int, height: int) -> tuple[np.ndarray, int]:
    """The mono layout read word by word with shifts: bit 63 on, 48-62 y, 32-47 x, 0-31 dt."""
    words = np.frombuffer(data, dtype='<u8')
    rows = []
    for w in words.tolist():
        rows.append(
            (time_base + (w & 0xFFFFFFFF), (w >> 32) & 0xFFFF, (w >> 48) & 0x7FFF, w >> 63)
        )
    kept = [r for r in rows if r[1] < width and r[2] < height]
    kept.sort(key=lambda r: r[0])  # stable: equal times keep their packet order
    events = np.array([(t, x, y, 1 if on else -1) for t, x, y, on in kept], dtype=EVENT_DTYPE)
    return events, len(rows) - len(kept)


def test_a_mono_packet_of_many_chunks_equals_the_word_by_word_reference() -> None:
    rng = np.random.default_rng(0)
    n = 70_001  # three chunks of the decoder, the last one short
    dt = np.sort(rng.integers(0, 1 << 32, n, dtype=np.uint64))
    dt[[5, 40_000, 69_000]] = dt[[69_000, 5, 40_000]]  # a few out of order, across chunks
    x = rng.integers(0, W + 3, n, dtype=np.uint64)  # some beyond the sensor
    y = rng.integers(0, H + 2, n, dtype=np.uint64)
    on = rng.integers(0, 2, n, dtype=np.uint64)
    data = (on << np.uint64(63) | y << np.uint64(48) | x << np.uint64(32) | dt).tobytes()
    dec = EventDecoder()
    got = dec.decode(packet('mono', data, time_base=7_000_000_000))
    want, dropped = mono_reference(data, 7_000_000_000, W, H)
    np.testing.assert_array_equal(got, want)
    assert dec.counters.out_of_bounds == dropped > 0


def test_the_event_writer_equals_packing_the_concatenated_columns() -> None:
    rng = np.random.default_rng(1)
    chunks = []
    for n in (0, 5, 3000, 1, 700):
        t = np.sort(rng.integers(0, 10_000, n))
        chunks.append((t, rng.integers(0, W + 1, n), rng.integers(0, H, n), rng.integers(0, 2, n)))
    writer = EventWriter(10, W, H)  # too small on purpose: the buffer must grow
    for t, x, y, on in chunks:
        writer.write(t, x, y, 2 * on - 1)
    got, got_dropped = writer.finish()
    want, want_dropped = pack_events(*(np.concatenate(c) for c in zip(*chunks, strict=True)), W, H)
    np.testing.assert_array_equal(got, want)
    assert got_dropped == want_dropped > 0


def test_expanding_a_few_vector_words_among_single_events_keeps_word_then_bit_order() -> None:
    coord = np.array([10, -1, 20, -1, 30])  # words 1 and 3 are vectors (their coord unused)
    owner, out = expand_event_words(
        np.array([1, 3]), np.array([0b101, 0b1000_0000_0001]), np.array([100, 200]), coord
    )
    assert owner.tolist() == [0, 1, 1, 2, 3, 3, 4]
    assert out.tolist() == [10, 100, 102, 20, 200, 211, 30]


@pytest.mark.parametrize('encoding', ['evt3', 'libcaer_cmp'])
def test_a_packet_decodes_like_its_pieces_when_only_some_chunks_hold_vectors(encoding) -> None:
    """One packet of several chunks, vectors in the middle chunk only, against the same words
    cut into packets of at most a few hundred words (every piece one chunk)."""
    rng = np.random.default_rng(2)
    n = 3 * CHUNK_WORDS
    if encoding == 'evt3':  # ADDR_Y, ADDR_X, TIME_LOW, TIME_HIGH; VECT_BASE_X + VECT_12 later
        types = rng.choice([0x0, 0x2, 0x2, 0x6, 0x8], n)
        mid = slice(CHUNK_WORDS + 100, CHUNK_WORDS + 400)
        types[mid] = rng.choice([0x3, 0x4, 0x2, 0xA], mid.stop - mid.start)
        payload = rng.integers(0, 1 << 12, n) & np.where(types == 0x2, 0x15F, 0x0FF)
    else:  # TIME_HIGH, TIME_LOW, ADDR_X, ADDR_Y; VECT_BASE_Y + VECT_8 later
        types = rng.choice([0, 1, 2, 3, 3], n)
        mid = slice(CHUNK_WORDS + 100, CHUNK_WORDS + 400)
        types[mid] = rng.choice([4, 5, 3], mid.stop - mid.start)
        payload = rng.integers(0, 1 << 12, n) & 0x0FF
    words = (types.astype(np.uint16) << 12) | payload.astype(np.uint16)
    whole = EventDecoder().decode(packet(encoding, words.tobytes(), 1_000_000))
    dec = EventDecoder()
    cuts = [*range(0, n, 250), n]
    if encoding == 'evt3':
        parts = [
            dec.decode(packet(encoding, words[a:b].tobytes())) for a, b in itertools.pairwise(cuts)
        ]
        want = np.concatenate(parts)
        want = want[np.argsort(want['t'], kind='stable')]
    else:  # libcaer_cmp restarts the time offset every packet: compare without the time
        parts = [
            dec.decode(packet(encoding, words[a:b].tobytes())) for a, b in itertools.pairwise(cuts)
        ]
        want = np.concatenate(parts)
        whole = whole[np.lexsort((whole['x'], whole['y']))]
        want = want[np.lexsort((want['x'], want['y']))]
        whole, want = whole[['x', 'y', 'p']], want[['x', 'y', 'p']]
    assert whole.size > 1000
    np.testing.assert_array_equal(whole, want)
