"""The event clock: auto picks sensor time where the drivers share one clock (libcaer_driver) and
the header clock where the decoded times are sensor time (metavision_driver); the header offset
is the smallest delay seen, follows drift both ways, and ignores latency spikes."""

from __future__ import annotations

import numpy as np
import pytest

from deblursr_ros.clock import DRIFT_RATE, EventClock

S = 1_000_000_000
MS = 1_000_000
ROS = 1_665_782_665 * S  # a ROS time (header stamps)


def test_auto_chooses_sensor_where_stamps_and_event_times_agree_within_a_second() -> None:
    clock = EventClock('auto')
    assert not clock.ready
    clock.observe(ROS + 12 * MS, ROS)  # libcaer_driver: time_base is ROS time
    assert (clock.chosen, clock.ready, clock.offset_ns) == ('sensor', True, 0)
    assert 'chose sensor' in clock.describe()


def test_auto_chooses_header_for_sensor_time_events_and_measures_the_offset() -> None:
    clock = EventClock('auto')
    clock.observe(ROS + 3 * MS, 14 * S)  # metavision_driver: sensor time 14 s
    assert clock.chosen == 'header' and clock.offset_ns == ROS + 3 * MS - 14 * S
    assert 'chose header' in clock.describe() and '1.666e+09 s' in clock.describe()


def test_sensor_mode_never_shifts_and_is_ready_before_any_packet() -> None:
    clock = EventClock('sensor')
    assert clock.ready and clock.offset_ns == 0
    clock.observe(ROS, 14 * S)
    assert clock.offset_ns == 0 and clock.delay_ns == ROS - 14 * S


def test_the_offset_is_the_smallest_delay_and_ignores_latency_spikes() -> None:
    rng = np.random.default_rng(0)
    true_offset = ROS - 14 * S
    clock = EventClock('header')
    for k in range(500):
        t = 14 * S + k * MS
        latency = 200_000 + int(rng.exponential(800_000)) + (50 * MS if k % 50 == 7 else 0)
        clock.observe(t + true_offset + latency, t)
    # within the smallest latencies seen, far below the mean latency and the spikes
    assert 200_000 <= clock.offset_ns - true_offset < 300_000


@pytest.mark.parametrize('drift_ppm', [-50.0, 50.0])
def test_the_offset_follows_a_drifting_clock_either_way(drift_ppm: float) -> None:
    clock = EventClock('header')
    true_offset = ROS - 14 * S
    for k in range(2000):  # 20 s of 10 ms packets
        t = 14 * S + k * 10 * MS
        offset = true_offset + round(k * 10 * MS * drift_ppm * 1e-6)
        clock.observe(t + offset + 300_000, t)
    final = true_offset + round(20 * S * drift_ppm * 1e-6)
    # a clock gaining on the host is followed at once, one falling behind at DRIFT_RATE (100 ppm)
    assert abs(clock.offset_ns - (final + 300_000)) < 10 * MS * DRIFT_RATE + 2


def test_reset_forgets_the_stream_and_empty_stamps_are_ignored() -> None:
    clock = EventClock('auto')
    clock.observe(0, 14 * S)  # a tool that leaves header stamps empty: nothing to learn
    assert clock.chosen is None
    clock.observe(ROS, 14 * S)
    clock.reset()
    assert clock.chosen is None and not clock.ready
    clock.observe(ROS, ROS)
    assert clock.chosen == 'sensor'


def test_an_unknown_mode_is_refused() -> None:
    with pytest.raises(
        ValueError, match="event_clock must be one of auto, sensor, header, got 'ros'"
    ):
        EventClock('ros')
