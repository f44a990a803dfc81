"""What rclpy (Jazzy) offers for counting the frames lost before a callback runs, pinned so the
suite notices when it changes (docs/PERFORMANCE.md, section 4).

sensor_msgs/Image has no sequence number, so the node cannot count frames lost in its
subscription queue by itself (event packets it counts from EventPacket.seq). A callback taking a
second argument gets rmw's MessageInfo, whose ``publication_sequence_number`` would show the gaps,
but the node's default executor, rclpy's EventsExecutor, fails on such callbacks. If that test
starts failing, the EventsExecutor has learnt it and the node can count lost frames this way.
"""

from __future__ import annotations

import time

import pytest

rclpy = pytest.importorskip('rclpy')
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.experimental import EventsExecutor  # noqa: E402
from sensor_msgs.msg import Image  # noqa: E402


def _publish_and_spin(context, executor) -> list:
    node = rclpy.create_node('message_info_test', context=context)
    infos: list = []
    publisher = node.create_publisher(Image, 'frames', 10)
    node.create_subscription(Image, 'frames', lambda msg, info: infos.append(info), 10)
    executor.add_node(node)
    try:
        for _ in range(3):
            publisher.publish(Image())
            executor.spin_once(timeout_sec=0.05)
        deadline = time.monotonic() + 2.0
        while len(infos) < 3 and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.05)
    finally:
        executor.remove_node(node)
        node.destroy_node()
    return infos


def test_the_single_threaded_executor_gives_publication_sequence_numbers(ros_context) -> None:
    executor = SingleThreadedExecutor(context=ros_context)
    infos = _publish_and_spin(ros_context, executor)
    executor.shutdown()
    assert [info['publication_sequence_number'] for info in infos] == [1, 2, 3]


def test_the_events_executor_fails_on_callbacks_that_take_message_info(ros_context) -> None:
    executor = EventsExecutor(context=ros_context)
    with pytest.raises(SystemError):
        _publish_and_spin(ros_context, executor)
    executor.shutdown()
