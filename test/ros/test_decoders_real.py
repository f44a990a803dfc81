"""The decoders on real recordings (DEBLURSR_REAL_DATA, test/recordings.py): the upstream decoders' exact event
counts, and the libcaer_cmp time unit settled on the DAVIS346 recording. Read through bagio, so
these also check every bag kind: rosbag2 sqlite3, ROS 1 .bag, and the broken MCAP."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from recordings import needs, real

from deblursr_ros import EventDecoder
from deblursr_ros.bagio import open_bag

PY = real('ros_event_camera_py')
pytestmark = needs(PY)


def decode_bag(path: Path) -> tuple[np.ndarray, EventDecoder, list]:
    dec = EventDecoder()
    parts, packets = [], []
    with open_bag(path) as bag:
        for _, msgtype, _, raw in bag.messages():
            msg = bag.deserialize(raw, msgtype)
            parts.append(dec.decode(msg))
            packets.append((msg, parts[-1]))
    return np.concatenate(parts), dec, packets


@pytest.mark.parametrize('name', ['test_events_1', 'test_events_1.bag'])
def test_evt3_recording_gives_the_upstream_counts(name) -> None:
    events, dec, _ = decode_bag(PY / name)
    assert events.size == 343_474
    assert np.count_nonzero(events['p'] == 1) == 125_183
    assert np.count_nonzero(events['p'] == -1) == 218_291
    assert dec.counters.out_of_bounds == 0 and dec.counters.bad_packets == 0
    assert np.all(np.diff(events['t']) >= 0)
    assert events['x'].max() < 640 and events['y'].max() < 480
    # its trigger words (channel 6, a 1 Hz square wave) come out as triggers, not events
    assert dec.counters.triggers == 4157


def test_evt3_recording_spans_its_bag_duration() -> None:
    events, _, _ = decode_bag(PY / 'test_events_1')
    span_s = (int(events['t'][-1]) - int(events['t'][0])) * 1e-9
    assert span_s == pytest.approx(2.076, abs=0.01)  # metadata.yaml: 2.076 s


def test_libcaer_cmp_recording_gives_the_upstream_counts() -> None:
    events, dec, _ = decode_bag(PY / 'test_events_2')
    assert events.size == 571_266
    assert np.count_nonzero(events['p'] == 1) == 211_043
    assert np.count_nonzero(events['p'] == -1) == 360_223
    assert dec.counters.out_of_bounds == 0
    assert events['x'].max() < 346 and events['y'].max() < 260


def test_libcaer_cmp_time_base_is_ns_and_the_offsets_are_us() -> None:
    # t = time_base + offset_us * 1000: every packet's events then fill the interval to the
    # next packet's time_base (10 ms at this driver's rate), the stream is sorted across
    # packets, and event time advances like the header stamps
    events, _, packets = decode_bag(PY / 'test_events_2')
    bases = np.array([m.time_base for m, _ in packets], dtype=np.int64)
    stamps = np.array([m.header.stamp.sec * 10**9 + m.header.stamp.nanosec for m, _ in packets])
    step = np.diff(bases)
    assert np.median(step) == pytest.approx(10e6, rel=0.01)
    for (msg, ev), next_base in zip(packets[:-1], bases[1:], strict=True):
        assert msg.time_base <= ev['t'][0] and ev['t'][-1] < next_base
        assert ev['t'][-1] - msg.time_base > 0.9 * (next_base - msg.time_base)
    assert np.all(np.diff(events['t']) >= 0)
    event_span = int(events['t'][-1] - events['t'][0])
    assert event_span == pytest.approx(int(stamps[-1] - stamps[0]), rel=0.02)
    assert abs(int(stamps[0]) - int(bases[0])) < 50e6  # sensor time is close to host time


def test_the_ros1_bag_converts_to_the_same_cdr_bytes_as_the_rosbag2_one() -> None:
    with open_bag(PY / 'test_events_1') as ros2, open_bag(PY / 'test_events_1.bag') as ros1:
        assert ros1.storage == 'ros1' and ros2.storage == 'sqlite3'
        assert (
            ros1.topics()
            == ros2.topics()
            == {'/event_camera/events': 'event_camera_msgs/msg/EventPacket'}
        )
        a = [(t, bytes(raw)) for _, _, t, raw in ros2.messages()]
        b = [(t, bytes(raw)) for _, _, t, raw in ros1.messages()]
    assert len(a) == len(b) == 517
    assert a == b
