"""The event messages read in place from their CDR bytes (decoders.cdr) equal rosbags' messages
of the same bytes, field by field and decoded, in both byte orders and at every alignment the
strings before the events can leave; and bad bytes raise MalformedPacketError naming them."""

from __future__ import annotations

import numpy as np
import pytest
from recordings import needs, real

from deblursr_core.events import make_events
from deblursr_ros import EventDecoder
from deblursr_ros.bagio import open_bag
from deblursr_ros.decoders import MalformedPacketError
from deblursr_ros.decoders.cdr import (
    DVS_EVENT_DTYPE,
    read_dvs_event_array,
    read_event_message,
    read_event_packet,
)
from deblursr_ros.decoders.encode import encode_evt3
from deblursr_ros.msgdefs import LEGACY_EVENT_ARRAY, typestore

STORE = typestore()
PACKET = 'event_camera_msgs/msg/EventPacket'
DVS = 'dvs_msgs/msg/EventArray'
Time = STORE.types['builtin_interfaces/msg/Time']
Header = STORE.types['std_msgs/msg/Header']


def packet(frame_id: str, encoding: str, data: bytes, *, typename: str = PACKET) -> object:
    return STORE.types[typename](
        Header(Time(1_700_000_000, 123_456_789), frame_id),
        260, 346, 2**63 + 11, 1_234_567_890_123_456, encoding, True,
        np.frombuffer(data, np.uint8),
    )  # fmt: skip


def dvs_array(frame_id: str, n: int, seed: int = 0) -> object:
    rng = np.random.default_rng(seed)
    Event = STORE.types['dvs_msgs/msg/Event']
    events = [
        Event(
            int(rng.integers(0, 2**16)),
            int(rng.integers(0, 2**16)),
            Time(int(rng.integers(-(2**31), 2**31)), int(rng.integers(0, 2**32))),
            bool(rng.integers(0, 2)),
        )
        for _ in range(n)
    ]
    return STORE.types[DVS](Header(Time(5, 7), frame_id), 260, 346, events)


@pytest.mark.parametrize('little_endian', [True, False])
@pytest.mark.parametrize('frame_id', ['', 'a', 'ab', 'abc', 'abcd', 'camera_0'])
@pytest.mark.parametrize('encoding', ['evt3', 'mono', 'libcaer_cmp'])
@pytest.mark.parametrize('size', [0, 1, 8, 333])
def test_an_event_packet_reads_as_rosbags_deserializes_it(
    little_endian, frame_id, encoding, size
) -> None:
    data = np.random.default_rng(size).integers(0, 256, size, dtype=np.uint8).tobytes()
    raw = STORE.serialize_cdr(
        packet(frame_id, encoding, data), PACKET, little_endian=little_endian
    )
    view, msg = read_event_packet(raw), STORE.deserialize_cdr(raw, PACKET)
    assert (view.header.stamp.sec, view.header.stamp.nanosec) == (1_700_000_000, 123_456_789)
    assert view.header.frame_id == msg.header.frame_id == frame_id
    assert (view.height, view.width, view.seq, view.time_base) == (
        msg.height, msg.width, msg.seq, msg.time_base
    )  # fmt: skip
    assert (view.encoding, view.is_bigendian) == (encoding, True)
    assert view.events.dtype == np.uint8 and view.events.tobytes() == data


def test_the_legacy_event_array_reads_as_an_event_packet() -> None:
    raw = STORE.serialize_cdr(packet('f', 'evt3', b'\x01\x02', typename=LEGACY_EVENT_ARRAY),
                              LEGACY_EVENT_ARRAY)  # fmt: skip
    view = read_event_message(raw, LEGACY_EVENT_ARRAY)
    assert (view.encoding, view.events.tobytes(), view.seq) == ('evt3', b'\x01\x02', 2**63 + 11)


@pytest.mark.parametrize('little_endian', [True, False])
@pytest.mark.parametrize('frame_id', ['', 'a', 'ab', 'abc', 'dvs'])
@pytest.mark.parametrize('n', [0, 1, 2, 3, 500])
def test_a_dvs_event_array_reads_as_rosbags_deserializes_it(little_endian, frame_id, n) -> None:
    msg = dvs_array(frame_id, n, seed=n)
    raw = STORE.serialize_cdr(msg, DVS, little_endian=little_endian)
    view = read_event_message(raw, DVS)
    assert view.header.frame_id == frame_id and (view.height, view.width) == (260, 346)
    assert view.events.dtype == DVS_EVENT_DTYPE and view.events.size == n
    expected = [(e.x, e.y, e.ts.sec, e.ts.nanosec, int(e.polarity)) for e in msg.events]
    assert view.events.tolist() == expected


def test_a_dvs_view_decodes_to_the_events_of_its_message_objects() -> None:
    msg = dvs_array('dvs', 2000, seed=3)
    for e in msg.events:  # inside the sensor, in one second: the decoder's range
        e.x, e.y, e.ts.sec = e.x % 346, e.y % 260, 5
    raw = STORE.serialize_cdr(msg, DVS)
    ours, theirs = EventDecoder(), EventDecoder()
    view_events = ours.decode(read_dvs_event_array(raw))
    np.testing.assert_array_equal(view_events, theirs.decode(STORE.deserialize_cdr(raw, DVS)))
    assert ours.counters == theirs.counters and view_events.size == 2000


def test_a_packet_view_decodes_like_the_message_it_was_read_from() -> None:
    t = np.arange(0, 5_000_000_000, 997_000, dtype=np.int64)
    data = np.frombuffer(
        encode_evt3(make_events(t, t % 640, (t // 7) % 480, np.ones_like(t))), np.uint8
    )
    msg = STORE.types[PACKET](Header(Time(0, 0), 'x'), 480, 640, 0, 0, 'evt3', False, data)
    raw = STORE.serialize_cdr(msg, PACKET)
    np.testing.assert_array_equal(
        EventDecoder().decode(read_event_packet(raw)), EventDecoder().decode(msg)
    )


def test_every_cut_short_message_raises_naming_the_truncation() -> None:
    for typename, msg in ((PACKET, packet('cam', 'evt3', bytes(12))), (DVS, dvs_array('cam', 3))):
        raw = bytes(STORE.serialize_cdr(msg, typename))
        read_event_message(raw, typename)  # whole: reads
        for cut in range(len(raw)):
            with pytest.raises(MalformedPacketError, match='the message is truncated'):
                read_event_message(raw[:cut], typename)


def test_bad_encapsulations_and_strings_raise_naming_them() -> None:
    raw = bytearray(STORE.serialize_cdr(packet('cam', 'evt3', b''), PACKET))
    with pytest.raises(MalformedPacketError, match='encapsulation 0007 is not plain CDR'):
        read_event_packet(b'\x00\x07' + bytes(raw[2:]))
    no_nul = bytearray(raw)
    no_nul[4 + 12 + 3] = ord('x')  # frame_id 'cam' + NUL starts after stamp and length
    with pytest.raises(MalformedPacketError, match='frame_id string does not end in NUL'):
        read_event_packet(bytes(no_nul))
    not_utf8 = bytearray(raw)
    not_utf8[4 + 12] = 0xFF
    with pytest.raises(MalformedPacketError, match='frame_id string is not UTF-8'):
        read_event_packet(bytes(not_utf8))
    with pytest.raises(MalformedPacketError, match='not an event message type'):
        read_event_message(bytes(raw), 'sensor_msgs/msg/Image')


def test_words_at_an_unaligned_offset_decode_from_an_aligned_copy() -> None:
    t = np.arange(0, 1_000_000_000, 1_000_000, dtype=np.int64)
    data = encode_evt3(make_events(t, t % 640, t % 480, np.ones_like(t)))
    shifted = np.frombuffer(b'\x00' + data, np.uint8)[1:]  # odd address: the u2 words unaligned
    assert shifted.ctypes.data % 2 == 1
    a = EventDecoder().decode_bytes('evt3', shifted, width=640, height=480)
    b = EventDecoder().decode_bytes('evt3', data, width=640, height=480)
    np.testing.assert_array_equal(a.events, b.events)


PY = real('ros_event_camera_py')


@needs(PY)
@pytest.mark.parametrize('name', ['test_events_1', 'test_events_2'])
def test_real_recordings_read_in_place_decode_to_the_rosbags_events(name) -> None:
    ours, theirs = EventDecoder(), EventDecoder()
    with open_bag(PY / name) as bag:
        for _, msgtype, _, raw in bag.messages():
            np.testing.assert_array_equal(
                ours.decode(read_event_message(raw, msgtype)),
                theirs.decode(bag.deserialize(raw, msgtype)),
            )
    assert ours.counters == theirs.counters and ours.counters.events > 300_000
