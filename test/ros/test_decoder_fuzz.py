"""Property-based fuzzing of the decoders (hypothesis).

Arbitrary bytes in every encoding: every decoded event is inside the sensor, sorted, bounded in
number, or the packet raises a DecodeError; nothing hangs; and the next valid packet decodes.
Structured word streams (valid types, random payloads, random packet cuts): the vectorized evt3
and libcaer_cmp decoders equal slow word-by-word reference decoders written from the format
description. More cases: DEBLURSR_FUZZ_EXAMPLES=100000.
"""

from __future__ import annotations

import itertools
import os
import struct
from types import SimpleNamespace

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from deblursr_core.events import EVENT_DTYPE, make_events
from deblursr_ros import EventDecoder
from deblursr_ros.decoders import ENCODINGS, DecodeError
from deblursr_ros.decoders.cdr import read_event_message
from deblursr_ros.decoders.encode import encode_evt3, encode_libcaer_cmp, encode_mono
from deblursr_ros.msgdefs import EVENT_MESSAGE_TYPES

EXAMPLES = int(os.environ.get('DEBLURSR_FUZZ_EXAMPLES', '600'))
FUZZ = settings(max_examples=EXAMPLES, deadline=None, suppress_health_check=[HealthCheck.too_slow])
W, H = 346, 260


def packet(encoding, data, time_base=0, width=W, height=H):
    return SimpleNamespace(
        encoding=encoding,
        events=data,
        time_base=time_base,
        width=width,
        height=height,
        is_bigendian=False,
    )


def valid_events(seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    n = 50
    t = 5_000_000 + np.sort(rng.integers(0, 20_000, n)) * 1000
    return make_events(t, rng.integers(0, W, n), rng.integers(0, H, n), rng.choice([-1, 1], n))


def check_packet_result(dec: EventDecoder, msg, n_bytes: int) -> None:
    try:
        events = dec.decode(msg)
    except DecodeError:
        return
    assert events.dtype == EVENT_DTYPE
    assert events.size <= max(n_bytes, 1) * 6  # at most 12 events per 16-bit word
    if events.size:
        assert events['x'].max() < W and events['y'].max() < H
        assert np.all(np.diff(events['t']) >= 0)
        assert set(np.unique(events['p']).tolist()) <= {-1, 1}


@FUZZ
@given(encoding=st.sampled_from(ENCODINGS), garbage=st.lists(st.binary(max_size=200), max_size=4))
def test_garbage_decodes_inside_the_sensor_or_raises_then_valid_packets_decode(
    encoding, garbage
) -> None:
    dec = EventDecoder()
    for data in garbage:
        check_packet_result(dec, packet(encoding, data), len(data))
    good = valid_events(len(garbage))
    if encoding == 'evt3':
        got = dec.decode(packet('evt3', encode_evt3(good)))
        # the only register garbage can leave is the clock's wrap count: whole 2^24 us periods
        assert got.size == good.size
        assert np.all((got['t'] - good['t']) % ((1 << 24) * 1000) == 0)
        np.testing.assert_array_equal(got[['x', 'y', 'p']], good[['x', 'y', 'p']])
    elif encoding == 'libcaer_cmp':
        got = dec.decode(packet('libcaer_cmp', encode_libcaer_cmp(good, 5_000_000), 5_000_000))
        np.testing.assert_array_equal(got, good)
    elif encoding == 'mono':
        got = dec.decode(packet('mono', encode_mono(good, 0)))
        np.testing.assert_array_equal(got, good)


@FUZZ
@given(data=st.binary(max_size=64), cut=st.integers(0, 64))
def test_truncated_valid_packets_raise_or_decode_a_prefix(data, cut) -> None:
    raw = encode_evt3(valid_events(cut)) + data
    check_packet_result(EventDecoder(), packet('evt3', raw[: len(raw) - cut]), len(raw))


# --- slow references, one word at a time, written from the format description ---------------


def reference_evt3(packets: list[list[int]], width: int, height: int) -> list[tuple]:
    s = dict(valid=False, had_high=False, high=0, low=0, y=0, bx=0, pol=0)
    out = []
    for words in packets:
        seen_high = s['had_high']
        for w in words:
            code, v = w >> 12, w & 0xFFF
            if code == 0x8:
                last = (s['high'] >> 12) & 0xFFF
                wraps = s['high'] >> 24
                if v < last and last - v > 10:
                    wraps += 1
                s['high'] = wraps << 24 | v << 12
                seen_high = s['had_high'] = True
                continue
            if code == 0x6:
                s['low'] = v
                if not s['valid'] and seen_high:
                    s['valid'] = True
                    continue
            if not s['valid']:
                continue
            t = (s['high'] | s['low']) * 1000
            if code == 0x0:
                s['y'] = v & 0x7FF
            elif code == 0x2:
                out.append((t, v & 0x7FF, s['y'], v >> 11))
            elif code == 0x3:
                s['bx'], s['pol'] = v & 0x7FF, v >> 11
            elif code in (0x4, 0x5):
                nbits = 12 if code == 0x4 else 8
                for i in range(nbits):
                    if v >> i & 1:
                        out.append((t, (s['bx'] + i) & 0xFFFF, s['y'], s['pol']))
                s['bx'] = (s['bx'] + nbits) & 0xFFFF
    return [e for e in out if e[1] < width and e[2] < height]


def reference_libcaer_cmp(packets: list[list[int]], bases: list[int], width: int, height: int):
    s = dict(x=0, by=0, pol=0)
    out = []
    for words, time_base in zip(packets, bases, strict=True):
        high = low = 0
        for w in words:
            code, v = w >> 12, w & 0xFFF
            t = time_base + (high << 12 | low) * 1000
            if code == 0:
                high = v
            elif code == 1:
                low = v
            elif code == 2:
                s['x'] = v & 0x7FF
            elif code == 3:
                out.append((t, s['x'], v & 0x7FF, v >> 11))
            elif code == 4:
                s['by'], s['pol'] = v & 0x7FF, v >> 11
            elif code == 5:
                for i in range(8):
                    if v >> i & 1:
                        out.append((t, s['x'], (s['by'] + i) & 0xFFFF, s['pol']))
                s['by'] = (s['by'] + 8) & 0xFFFF
    return [e for e in out if e[1] < width and e[2] < height]


def as_tuples(events: np.ndarray) -> list[tuple]:
    return [(int(t), int(x), int(y), int(p > 0)) for t, x, y, p in events.tolist()]


def word(codes: list[int]):
    # payloads biased to small coordinates so that many events land inside the sensor
    return st.tuples(st.sampled_from(codes), st.integers(0, 0xFFF), st.booleans()).map(
        lambda c: c[0] << 12 | (c[1] if c[2] else c[1] & 0x9FF)
    )


def cut_packets(words: list[int], cuts: list[int]) -> list[list[int]]:
    bounds = sorted({0, len(words), *[c % (len(words) + 1) for c in cuts]})
    return [words[a:b] for a, b in itertools.pairwise(bounds)] or [[]]


@FUZZ
@given(
    words=st.lists(
        word([0x0, 0x2, 0x3, 0x4, 0x5, 0x6, 0x7, 0x8, 0x9, 0xA, 0xE, 0xF]), max_size=120
    ),
    cuts=st.lists(st.integers(0, 200), max_size=4),
)
def test_evt3_equals_the_word_by_word_reference(words, cuts) -> None:
    packets = cut_packets(words, cuts)
    dec = EventDecoder()
    got = []
    for p in packets:
        # sorting is per packet, so compare the multiset per packet in reference order
        got.extend(
            as_tuples(dec.decode(packet('evt3', np.array(p, '<u2').tobytes(), 0, 640, 480)))
        )
    want = reference_evt3(packets, 640, 480)
    assert sorted(got) == sorted(want)
    assert len(got) == len(want)
    # decoding the packets as one batch gives the same events and the same state
    batch = EventDecoder()
    msgs = [packet('evt3', np.array(p, '<u2').tobytes(), 0, 640, 480) for p in packets]
    assert sorted(as_tuples(batch.decode_many(msgs))) == sorted(want)
    assert batch._evt3.state == dec._evt3.state


@FUZZ
@given(
    words=st.lists(word([0, 1, 2, 3, 4, 5]), max_size=120),
    cuts=st.lists(st.integers(0, 200), max_size=4),
)
def test_libcaer_cmp_equals_the_word_by_word_reference(words, cuts) -> None:
    packets = cut_packets(words, cuts)
    bases = [10**9 + j * 10**8 for j in range(len(packets))]
    msgs = [
        packet('libcaer_cmp', np.array(p, '<u2').tobytes(), base, 640, 480)
        for p, base in zip(packets, bases, strict=True)
    ]
    dec = EventDecoder()
    got = [e for m in msgs for e in as_tuples(dec.decode(m))]
    want = sorted(reference_libcaer_cmp(packets, bases, 640, 480))
    assert sorted(got) == want
    batch = EventDecoder()
    assert sorted(as_tuples(batch.decode_many(msgs))) == want
    assert batch._libcaer_cmp.state == dec._libcaer_cmp.state


@pytest.mark.parametrize('encoding', ['evt3', 'libcaer_cmp'])
def test_a_packet_of_only_vector_words_stays_bounded(encoding) -> None:
    # 12 events per word at most, whatever the words: memory is bounded by the packet size
    words = np.full(10_000, 0x4FFF if encoding == 'evt3' else 0x50FF, dtype='<u2')
    head = np.array([0x8000, 0x6000] if encoding == 'evt3' else [], dtype='<u2')
    raw = np.concatenate([head, words]).tobytes()
    dec = EventDecoder()
    events = dec.decode(packet(encoding, raw, 0, 0, 0))  # no bounds: every event is kept
    assert events.size == 10_000 * (12 if encoding == 'evt3' else 8)


@FUZZ
@given(
    data=st.binary(max_size=200),
    msgtype=st.sampled_from(EVENT_MESSAGE_TYPES),
    prefix=st.sampled_from([b'', b'\x00\x01\x00\x00', b'\x00\x00\x00\x00']),
)
def test_arbitrary_message_bytes_read_or_raise_a_decode_error_and_never_allocate_more(
    data, msgtype, prefix
) -> None:
    raw = prefix + data  # mostly a valid encapsulation, then anything
    try:
        msg = read_event_message(raw, msgtype)
    except DecodeError:
        return
    assert msg.events.nbytes <= 2 * len(raw)  # no count believed beyond the bytes
    try:
        EventDecoder().decode(msg)
    except DecodeError:
        pass


@FUZZ
@given(count=st.integers(2, 2**32 - 1), little=st.booleans())
def test_a_dvs_event_count_beyond_the_bytes_is_a_truncation(count, little) -> None:
    order = '<' if little else '>'
    raw = (b'\x00\x01' if little else b'\x00\x00') + b'\x00\x00'
    raw += struct.pack(order + 'iII', 0, 0, 1) + b'\x00' + bytes(3)  # stamp, frame_id ''
    raw += struct.pack(order + 'III', 260, 346, count) + bytes(14 + 16 * min(count - 2, 3))
    with pytest.raises(DecodeError, match='truncated'):
        read_event_message(raw, 'dvs_msgs/msg/EventArray')
