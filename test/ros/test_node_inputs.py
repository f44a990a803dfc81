"""deblur_node's other inputs, in this process: dvs_msgs/EventArray, the ~/exposure topic and the stamp
position decide the window; frames without events are skipped and said so."""

from __future__ import annotations

import numpy as np
import pytest

from deblursr_core import EDI
from test_node import MS, T_BASE, H, W, as_float, diag_values, expected_frames, scene, stamp_ns

pytestmark = pytest.mark.ros


def publish_dvs(harness, events) -> None:
    from dvs_msgs.msg import Event, EventArray

    from deblursr_ros.ros_msgs import ns_to_time

    msg = EventArray(width=W, height=H)
    msg.header.stamp = ns_to_time(int(events['t'][0]))
    msg.events = [Event(x=int(e['x']), y=int(e['y']), ts=ns_to_time(int(e['t'])), polarity=bool(e['p'] > 0))
                  for e in events]
    harness.events_pub.publish(msg)


def test_dvs_event_arrays_give_the_same_answer_as_event_packets(node_harness) -> None:
    harness = node_harness({'model': 'edi', 'event_msg_type': 'dvs', 'frames_per_exposure': 3,
                            'output_encoding': '32FC1', 'window_timeout_s': 10.0}, model=EDI())
    pixels, events = scene(T_BASE, seed=11, n=600)
    harness.publish_frame(pixels, T_BASE)
    for chunk in np.array_split(events, 3):
        publish_dvs(harness, chunk)
    harness.wait_for(lambda: len(harness.received()) == 3, 20, 'three sharp frames')
    stamps, frames = expected_frames(pixels, events, T_BASE, 5000, 3)
    assert [stamp_ns(m) for m in harness.received()] == stamps.tolist()
    for msg, frame in zip(harness.received(), frames):
        np.testing.assert_array_equal(as_float(msg), frame)


def test_the_exposure_topic_sets_the_window_and_the_stamp_may_mark_its_start(node_harness) -> None:
    from std_msgs.msg import Int32

    harness = node_harness({'model': 'edi', 'stamp_position': 'start', 'frames_per_exposure': 2,
                            'output_encoding': '32FC1', 'window_timeout_s': 10.0}, model=EDI())
    harness.exposure_pub.publish(Int32(data=2000))  # us
    harness.wait_for(lambda: harness.node.exposure_topic_us == 2000, 10, 'the exposure')
    pixels, events = scene(T_BASE, seed=2)
    harness.publish_frame(pixels, T_BASE)
    for chunk in np.array_split(events, 3):
        harness.publish_events(chunk, width=W, height=H)
    harness.wait_for(lambda: len(harness.received()) == 2, 20, 'two sharp frames')
    stamps, frames = expected_frames(pixels, events, T_BASE, 2000, 2, position='start')
    assert stamps.tolist() == [T_BASE, T_BASE + 2 * MS]
    assert [stamp_ns(m) for m in harness.received()] == stamps.tolist()
    for msg, frame in zip(harness.received(), frames):
        np.testing.assert_array_equal(as_float(msg), frame)


def test_a_missing_exposure_topic_falls_back_to_exposure_us_with_a_warning(node_harness) -> None:
    harness = node_harness({'model': 'edi', 'exposure_source': 'topic', 'exposure_us': 3000,
                            'frames_per_exposure': 2, 'window_timeout_s': 10.0}, model=EDI())
    pixels, events = scene(T_BASE, seed=4)
    harness.publish_frame(pixels, T_BASE)
    harness.publish_events(events, width=W, height=H)
    harness.wait_for(lambda: len(harness.received()) == 2, 20, 'two sharp frames')
    assert [stamp_ns(m) for m in harness.received()] == [T_BASE - 1500_000, T_BASE + 1500_000]
    assert harness.node.counts()[0]['exposure_missing'] == 1


def test_frames_without_events_are_skipped_after_the_timeout_and_diagnosed(node_harness) -> None:
    harness = node_harness({'model': 'edi', 'window_timeout_s': 0.1, 'diagnostics_period_s': 0.1}, model=EDI())
    pixels, _ = scene(T_BASE)
    for k in range(3):
        harness.publish_frame(pixels, T_BASE + k * 40 * MS)
    harness.wait_for(lambda: harness.node.counts()[1].get('no_events') == 3, 10, 'three skipped frames')
    harness.wait_for(lambda: any(s.message == 'frames without events' for s in harness.diagnostics[-1].status),
                     10, 'the diagnosis')
    assert harness.received() == []
    assert diag_values(harness)['windows_processed'] == '0'
