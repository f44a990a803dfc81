"""rclpy messages decode like rosbags ones: bag CDR bytes deserialized by rclpy (the wire format
of our built event_camera_msgs / dvs_msgs) give the same events."""

from __future__ import annotations

import numpy as np
import pytest
from recordings import needs, real

from deblursr_ros import EventDecoder
from deblursr_ros.bagio import open_bag
from deblursr_ros.msgdefs import typestore

pytestmark = pytest.mark.ros
serialization = pytest.importorskip('rclpy.serialization', reason='rclpy is not installed')
event_msgs = pytest.importorskip('event_camera_msgs.msg', reason='event_camera_msgs not built')
dvs_msgs = pytest.importorskip('dvs_msgs.msg', reason='dvs_msgs not built')
PY = real('ros_event_camera_py')


@needs(PY)
@pytest.mark.parametrize('name', ['test_events_1', 'test_events_2'])
def test_rclpy_event_packets_from_bag_bytes_decode_like_rosbags_ones(name) -> None:
    ours, theirs = EventDecoder(), EventDecoder()
    with open_bag(PY / name) as bag:
        for i, (_, msgtype, _, raw) in enumerate(bag.messages()):
            if i == 40:
                break
            msg = serialization.deserialize_message(bytes(raw), event_msgs.EventPacket)
            assert type(msg.events).__name__ == 'array'  # rclpy gives uint8[] as array.array
            np.testing.assert_array_equal(
                theirs.decode(msg), ours.decode(bag.deserialize(raw, msgtype))
            )
    assert theirs.counters == ours.counters and ours.counters.events > 0


def test_rclpy_dvs_event_arrays_decode_like_rosbags_ones() -> None:
    store = typestore()
    Event = store.types['dvs_msgs/msg/Event']
    Array = store.types['dvs_msgs/msg/EventArray']
    Header = store.types['std_msgs/msg/Header']
    Time = store.types['builtin_interfaces/msg/Time']
    rng = np.random.default_rng(0)
    events = [
        Event(int(rng.integers(0, 346)), int(rng.integers(0, 260)), Time(5, int(ns)), bool(on))
        for ns, on in zip(
            np.sort(rng.integers(0, 10**9, 300)), rng.integers(0, 2, 300), strict=True
        )
    ]
    msg = Array(Header(Time(5, 0), 'dvs'), 260, 346, events)
    raw = store.serialize_cdr(msg, 'dvs_msgs/msg/EventArray')
    rclpy_msg = serialization.deserialize_message(bytes(raw), dvs_msgs.EventArray)
    a, b = EventDecoder().decode(msg), EventDecoder().decode(rclpy_msg)
    np.testing.assert_array_equal(a, b)
    assert a.size == 300 and np.all(np.diff(a['t']) >= 0)
    assert a['t'][0] == 5 * 10**9 + min(e.ts.nanosec for e in events)
