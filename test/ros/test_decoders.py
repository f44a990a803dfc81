"""EventDecoder: round-trips with the encoders, the stream state across packets, the evt3 clock
wrap rule, the bounds rule, triggers, and errors that leave the decoder usable."""

from __future__ import annotations

import array
import itertools
from types import SimpleNamespace

import numpy as np
import pytest

from deblursr_core.events import EVENT_DTYPE, make_events
from deblursr_ros import EventDecoder
from deblursr_ros.decoders import (
    TRIGGER_DTYPE,
    DecodeError,
    MalformedPacketError,
    UnknownEncodingError,
)
from deblursr_ros.decoders.encode import (
    EVT3_MAX_STEP_US,
    encode_evt3,
    encode_libcaer,
    encode_libcaer_cmp,
    encode_mono,
)
from deblursr_ros.decoders.errors import EncodeError

W, H = 640, 480


def packet(encoding: str, data: bytes, time_base: int = 0, width: int = W, height: int = H):
    return SimpleNamespace(
        encoding=encoding,
        events=data,
        time_base=time_base,
        width=width,
        height=height,
        is_bigendian=False,
    )


def random_events(n: int, seed: int = 0, t0_ns: int = 0, span_us: int = 50_000) -> np.ndarray:
    rng = np.random.default_rng(seed)
    t = t0_ns + np.sort(rng.integers(0, span_us, n)) * 1000
    return make_events(t, rng.integers(0, W, n), rng.integers(0, H, n), rng.choice([-1, 1], n))


def evt3_words(*words: int) -> bytes:
    return np.array(words, dtype='<u2').tobytes()


@pytest.mark.parametrize(
    ('encoding', 'encode'),
    [
        ('evt3', lambda ev, tb: encode_evt3(ev)),
        ('libcaer_cmp', encode_libcaer_cmp),
        ('libcaer', encode_libcaer),
        ('mono', encode_mono),
    ],
)
def test_every_encoding_round_trips_random_events(encoding, encode) -> None:
    events = random_events(5000, seed=1, t0_ns=0 if encoding == 'evt3' else 7_000_000)
    time_base = 0 if encoding == 'evt3' else 7_000_000
    decoded = EventDecoder().decode(packet(encoding, encode(events, time_base), time_base))
    assert decoded.dtype == EVENT_DTYPE
    np.testing.assert_array_equal(decoded, events)


@pytest.mark.parametrize('container', [bytes, bytearray, list, 'array', 'numpy'])
def test_the_events_field_may_be_any_byte_container(container) -> None:
    events = random_events(100, seed=2)
    raw = encode_evt3(events)
    data = {
        'array': lambda b: array.array('B', b),
        'numpy': lambda b: np.frombuffer(b, np.uint8),
        list: list,
        bytes: bytes,
        bytearray: bytearray,
    }[container](raw)
    np.testing.assert_array_equal(EventDecoder().decode(packet('evt3', data)), events)


def test_evt3_state_carries_over_packets_split_anywhere() -> None:
    events = random_events(3000, seed=3)
    raw = encode_evt3(events)
    words = len(raw) // 2
    dec = EventDecoder()
    cuts = [0, 1, 2, 777, 778, words // 2, words - 1, words]
    parts = [dec.decode(packet('evt3', raw[2 * a : 2 * b])) for a, b in itertools.pairwise(cuts)]
    np.testing.assert_array_equal(np.concatenate(parts), events)


def test_evt3_words_before_the_first_time_high_and_low_give_no_events() -> None:
    dec = EventDecoder()
    # y=5, x=3 (no valid time yet) | TIME_HIGH 1 | x=4 (still none) | TIME_LOW 2 | x=6
    got = dec.decode(packet('evt3', evt3_words(0x0005, 0x2003, 0x8001, 0x2004, 0x6002, 0x2806)))
    # the ADDR_Y before the valid time is skipped too (as upstream): y is still 0
    assert got.tolist() == [((1 << 12 | 2) * 1000, 6, 0, 1)]
    assert dec.counters.events == 1


def test_evt3_clock_wraps_only_when_time_high_falls_by_more_than_10() -> None:
    dec = EventDecoder()
    start = evt3_words(0x8000 | 4000, 0x6000, 0x0001, 0x2000)
    jitter = evt3_words(0x8000 | 3990, 0x2000)  # 10 below: jitter, no wrap
    wrap = evt3_words(0x8000 | 3979, 0x2000)  # 11 below: the 24-bit clock wrapped
    again = evt3_words(0x8000 | 5, 0x2000)  # far below: wrapped once more
    t = [dec.decode(packet('evt3', p))['t'][0] for p in (start, jitter, wrap, again)]
    assert t == [
        (4000 << 12) * 1000,
        (3990 << 12) * 1000,
        ((1 << 24) + (3979 << 12)) * 1000,
        ((2 << 24) + (5 << 12)) * 1000,
    ]


def test_evt3_keeps_a_stepped_back_time_sorted_within_a_packet() -> None:
    # the sensor jitters TIME_HIGH back by 1: the event decoded later comes first
    got = EventDecoder().decode(
        packet('evt3', evt3_words(0x8002, 0x6000, 0x0001, 0x2001, 0x8001, 0x2002))
    )
    assert got['x'].tolist() == [2, 1]
    assert np.all(np.diff(got['t']) >= 0)


def test_evt3_vector_words_expand_to_events_at_successive_x() -> None:
    words = evt3_words(
        0x8000,
        0x6001,
        0x0007,  # time 1 us, y = 7
        0x3000 | 1 << 11 | 100,  # VECT_BASE_X x=100, ON
        0x4000 | 0b1000_0000_0101,  # VECT_12: x = 100, 102, 111
        0x5000 | 0xF00 | 0b1000_0001,  # VECT_8 (bits 8-11 unused): x = 112, 119
        0x2000 | 5,  # a single OFF event at x=5
    )
    got = EventDecoder().decode(packet('evt3', words))
    assert got['x'].tolist() == [100, 102, 111, 112, 119, 5]
    assert got['p'].tolist() == [1, 1, 1, 1, 1, -1]
    assert set(got['y'].tolist()) == {7} and set(got['t'].tolist()) == {1000}


def test_evt3_trigger_words_are_triggers_not_events() -> None:
    dec = EventDecoder()
    got = dec.decode(packet('evt3', evt3_words(0x8000, 0x6003, 0xA000 | 6 << 8 | 1, 0xA600)))
    assert got.size == 0
    assert dec.last_triggers.dtype == TRIGGER_DTYPE
    assert dec.last_triggers.tolist() == [(3000, 6, 1), (3000, 6, 0)]
    assert dec.counters.triggers == 2


def test_libcaer_cmp_time_restarts_each_packet_but_x_carries_over() -> None:
    dec = EventDecoder()
    first = np.array([0x2000 | 42, 0x1005, 0x3000 | 1 << 11 | 9], dtype='<u2').tobytes()
    second = np.array([0x0001, 0x3000 | 3], dtype='<u2').tobytes()  # no ADDR_X, no TIME_LOW
    a = dec.decode(packet('libcaer_cmp', first, time_base=10**9))
    b = dec.decode(packet('libcaer_cmp', second, time_base=2 * 10**9))
    assert a.tolist() == [(10**9 + 5000, 42, 9, 1)]
    assert b.tolist() == [(2 * 10**9 + (1 << 12) * 1000, 42, 3, -1)]


def test_libcaer_cmp_vector_words_expand_to_events_at_successive_y() -> None:
    words = np.array(
        [0x2000 | 7, 0x4000 | 1 << 11 | 20, 0x5000 | 0b0001_0001, 0x5000 | 1], dtype='<u2'
    ).tobytes()
    got = EventDecoder().decode(packet('libcaer_cmp', words))
    assert got['y'].tolist() == [20, 24, 28] and set(got['x'].tolist()) == {7}


def test_libcaer_counts_a_rollover_when_the_timestamp_falls() -> None:
    raw = np.array(
        [(1 << 17 | 1, 2**31 - 5), (2 << 17 | 1, 3)], dtype=[('d', '<u4'), ('t', '<i4')]
    )
    got = EventDecoder().decode(packet('libcaer', raw.tobytes(), time_base=100))
    assert got['t'].tolist() == [100 + (2**31 - 5) * 1000, 100 + (2**31 + 3) * 1000]
    assert got['x'].tolist() == [1, 2]


def test_mono_decodes_the_bit_layout() -> None:
    word = 1 << 63 | 300 << 48 | 500 << 32 | 123456
    got = EventDecoder().decode(packet('mono', np.array([word], '<u8').tobytes(), 10**9))
    assert got.tolist() == [(10**9 + 123456, 500, 300, 1)]


def test_big_endian_packets_decode_like_little_endian_ones() -> None:
    events = random_events(200, seed=4)
    le = encode_mono(events, 0)
    be = np.frombuffer(le, '<u8').astype('>u8').tobytes()
    msg = packet('mono', be)
    msg.is_bigendian = True
    np.testing.assert_array_equal(EventDecoder().decode(msg), events)


def test_events_outside_the_header_size_are_dropped_and_counted() -> None:
    events = random_events(1000, seed=5)
    dec = EventDecoder()
    got = dec.decode(packet('evt3', encode_evt3(events), width=320, height=240))
    inside = (events['x'] < 320) & (events['y'] < 240)
    np.testing.assert_array_equal(got, events[inside])
    assert dec.counters.out_of_bounds == np.count_nonzero(~inside) > 0


def test_a_zero_width_or_height_checks_no_bounds() -> None:
    events = random_events(100, seed=6)
    got = EventDecoder().decode(packet('mono', encode_mono(events, 0), width=0, height=0))
    np.testing.assert_array_equal(got, events)


def test_dvs_event_arrays_are_detected_by_their_fields() -> None:
    def ev(x, y, t_ns, on):
        return SimpleNamespace(
            x=x, y=y, polarity=on, ts=SimpleNamespace(sec=t_ns // 10**9, nanosec=t_ns % 10**9)
        )

    msg = SimpleNamespace(
        header=None,
        width=W,
        height=H,
        events=[ev(3, 4, 2 * 10**9 + 5, True), ev(1, 2, 10**9, False)],
    )
    dec = EventDecoder()
    got = dec.decode(msg)
    assert got.tolist() == [(10**9, 1, 2, -1), (2 * 10**9 + 5, 3, 4, 1)]
    np.testing.assert_array_equal(dec.decode_dvs(msg), got)


def test_an_unknown_encoding_names_the_known_ones() -> None:
    with pytest.raises(
        UnknownEncodingError,
        match=r"unknown event encoding 'evt2': expected one of evt3, libcaer_cmp",
    ):
        EventDecoder().decode(packet('evt2', b''))


def test_a_truncated_packet_raises_and_names_the_trailing_bytes() -> None:
    with pytest.raises(
        MalformedPacketError,
        match=r'mono packet has 9 bytes, not a multiple of its 8-byte word \(1 trailing bytes\)',
    ):
        EventDecoder().decode(packet('mono', bytes(9)))


def test_an_unknown_evt3_word_raises_and_leaves_the_state_as_it_was() -> None:
    events = random_events(400, seed=7)
    raw = encode_evt3(events)
    half = len(raw) // 4 * 2
    dec = EventDecoder()
    first = dec.decode(packet('evt3', raw[:half]))
    with pytest.raises(
        MalformedPacketError, match=r'evt3 word 1 of 3 \(0xb123\) has unknown type 0xb'
    ):
        dec.decode(packet('evt3', evt3_words(0x8FFF, 0xB123, 0x0009)))
    rest = dec.decode(packet('evt3', raw[half:]))
    np.testing.assert_array_equal(np.concatenate([first, rest]), events)
    assert dec.counters.bad_packets == 1 and dec.counters.packets == 2


def test_a_libcaer_cmp_word_of_type_above_5_raises() -> None:
    with pytest.raises(
        MalformedPacketError, match=r'libcaer_cmp word 0 of 1 \(0x6000\) has unknown type 6'
    ):
        EventDecoder().decode(packet('libcaer_cmp', evt3_words(0x6000)))


def test_a_negative_libcaer_timestamp_raises() -> None:
    raw = np.array([(1, -1)], dtype=[('d', '<u4'), ('t', '<i4')]).tobytes()
    with pytest.raises(
        MalformedPacketError, match=r'libcaer event 0 has a negative timestamp -1 us'
    ):
        EventDecoder().decode(packet('libcaer', raw))


def test_a_message_without_packet_fields_raises() -> None:
    with pytest.raises(
        MalformedPacketError, match=r'SimpleNamespace has no field\(s\) encoding, time_base'
    ):
        EventDecoder().decode(SimpleNamespace(events=b'', width=1, height=1))


def test_byte_values_outside_0_255_raise() -> None:
    with pytest.raises(
        MalformedPacketError,
        match=r'events field must hold bytes 0-255, found values in \[0, 256\]',
    ):
        EventDecoder().decode(packet('mono', [0] * 7 + [256]))


def test_decode_errors_are_value_errors() -> None:
    assert issubclass(DecodeError, ValueError)


def test_encoders_refuse_what_the_encoding_cannot_carry() -> None:
    off_grid = make_events([1500], [0], [0], [1])
    with pytest.raises(
        EncodeError,
        match=r'evt3 carries whole microseconds, but event 0 has t - time_base = 1500 ns',
    ):
        encode_evt3(off_grid)
    gap = make_events([0, EVT3_MAX_STEP_US * 1000], [0, 0], [0, 0], [1, 1])
    with pytest.raises(EncodeError, match=r'evt3 cannot carry a time step of'):
        encode_evt3(gap)
    with pytest.raises(EncodeError, match=r'mono carries t - time_base in \[0, 2\^32\) ns'):
        encode_mono(make_events([2**32], [0], [0], [1]), 0)


def split_packets(raw: bytes, word_bytes: int, cuts: list[int]) -> list[bytes]:
    n = len(raw) // word_bytes
    bounds = [0, *sorted(c % (n + 1) for c in cuts), n]
    return [raw[a * word_bytes : b * word_bytes] for a, b in itertools.pairwise(bounds)]


def test_decode_many_equals_decoding_evt3_packets_one_by_one() -> None:
    raw = encode_evt3(random_events(4000, seed=8))
    msgs = [packet('evt3', p) for p in split_packets(raw, 2, [1, 5, 999, 3000, 3001, 7000])]
    one, many = EventDecoder(), EventDecoder()
    expected = np.concatenate([one.decode(m) for m in msgs])
    np.testing.assert_array_equal(many.decode_many(msgs), expected)
    assert many.counters == one.counters and one._evt3.state == many._evt3.state


def test_decode_many_equals_decoding_libcaer_cmp_packets_one_by_one() -> None:
    # consecutive packets, each with its own time base; x carries over between them
    parts = [random_events(500, seed=s, t0_ns=s * 60_000_000) for s in range(5)]
    msgs = [
        packet('libcaer_cmp', encode_libcaer_cmp(ev, s * 60_000_000), time_base=s * 60_000_000)
        for s, ev in enumerate(parts)
    ]
    msgs[3].events = msgs[3].events[2:]  # drop its ADDR_X: it must reuse packet 2's last x
    one, many = EventDecoder(), EventDecoder()
    expected = np.concatenate([one.decode(m) for m in msgs])
    np.testing.assert_array_equal(many.decode_many(msgs), expected)
    assert many.counters == one.counters


def test_decode_many_names_the_bad_message_and_keeps_the_state() -> None:
    raw = encode_evt3(random_events(300, seed=9))
    msgs = [
        packet('evt3', raw[:200]),
        packet('evt3', evt3_words(0xC000)),
        packet('evt3', raw[200:]),
    ]
    dec = EventDecoder()
    with pytest.raises(MalformedPacketError, match=r'message 1 of 3: evt3 word 0 of 1 \(0xc000\)'):
        dec.decode_many(msgs)
    assert dec.counters.packets == 0 and dec.counters.bad_packets == 1
    got = dec.decode_many([msgs[0], msgs[2]])
    np.testing.assert_array_equal(got, random_events(300, seed=9))


def test_decode_many_decodes_mixed_or_stateless_messages_one_by_one() -> None:
    events = random_events(100, seed=10)
    msgs = [
        packet('mono', encode_mono(events[:50], 0)),
        packet('mono', encode_mono(events[50:], 0)),
    ]
    np.testing.assert_array_equal(EventDecoder().decode_many(msgs), events)
    assert EventDecoder().decode_many([]).size == 0


def test_the_package_imports_without_rclpy() -> None:
    import subprocess
    import sys

    code = (
        'import sys\n'
        'class Block:\n'
        '    def find_spec(self, name, path=None, target=None):\n'
        "        if name.split('.')[0] in ('rclpy', 'event_camera_msgs', 'dvs_msgs'):\n"
        "            raise ImportError('no ROS here: ' + name)\n"
        'sys.meta_path.insert(0, Block())\n'
        'import deblursr_ros.bagio, deblursr_ros.msgdefs, deblursr_ros.decoders.encode\n'
        'from deblursr_ros import EventDecoder\n'
        'EventDecoder()\n'
    )
    result = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True)
    assert result.returncode == 0, result.stderr
