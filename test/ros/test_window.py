"""Exposure windows: each frame gets exactly the events of its closed exposure, once they are all
in, and every bound holds (buffer, waiting frames, queue) with what is lost counted by reason.
"""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from deblursr_core.events import EVENT_DTYPE
from deblursr_ros.window import _SMALL_CHUNK as SMALL_CHUNK
from deblursr_ros.window import (
    REORDER_NS,
    DropOldestQueue,
    EventBuffer,
    FixedRateClock,
    PendingFrame,
    RateMeter,
    RollingStats,
    WindowConfig,
    Windower,
    exposure_window,
    render_timestamps,
)

MS = 1_000_000


def make_events(t_ns, seed: int = 0) -> np.ndarray:
    t = np.asarray(t_ns, np.int64)
    rng = np.random.default_rng(seed)
    ev = np.empty(len(t), EVENT_DTYPE)
    ev['t'], ev['x'], ev['y'] = t, rng.integers(0, 8, len(t)), rng.integers(0, 6, len(t))
    ev['p'] = rng.choice(np.array([-1, 1], np.int8), len(t))
    return ev


def make_frame(t0: int, t1: int, arrival_s: float = 0.0) -> PendingFrame:
    return PendingFrame(np.zeros((6, 8), np.float32), t0, t1, (t0 + t1) // 2, 'cam', arrival_s)


# -- exposure and render times --------------------------------------------------------------------
def test_mid_stamp_centres_the_exposure_like_the_davis_drivers() -> None:
    assert exposure_window(10_000, 4_000, 'mid') == (8_000, 12_000)
    assert exposure_window(10_000, 4_000, 'start') == (10_000, 14_000)
    assert exposure_window(10_000, 4_000, 'end') == (6_000, 10_000)


def test_exposure_window_refuses_bad_arguments() -> None:
    with pytest.raises(ValueError, match=r'exposure must be positive, got 0 ns'):
        exposure_window(0, 0, 'mid')
    with pytest.raises(
        ValueError, match=r"stamp_position must be one of mid, start, end, got 'centre'"
    ):
        exposure_window(0, 10, 'centre')


def test_render_timestamps_cover_the_closed_exposure_uniformly() -> None:
    stamps = render_timestamps(1_000, 27_000, 14)
    assert stamps[0] == 1_000 and stamps[-1] == 27_000 and len(stamps) == 14
    assert np.all(np.diff(stamps) == 2_000)
    assert render_timestamps(0, 10, 1).tolist() == [5]


def test_render_timestamps_refuse_an_empty_exposure() -> None:
    with pytest.raises(ValueError, match=r'expected t1 > t0, got t0=5 t1=5'):
        render_timestamps(5, 5, 3)
    with pytest.raises(ValueError, match=r'count must be at least 1, got 0'):
        render_timestamps(0, 5, 0)


def test_fixed_rate_clock_emits_each_grid_instant_once_across_overlapping_windows() -> None:
    clock = FixedRateClock(1000.0)  # 1 ms grid
    first = clock.timestamps(0, 5 * MS)
    second = clock.timestamps(3 * MS, 8 * MS + 1)
    assert first.tolist() == [k * MS for k in range(6)]
    assert second.tolist() == [k * MS for k in range(6, 9)]
    assert clock.timestamps(8 * MS + 10, 8 * MS + 20).size == 0
    clock.reset()
    assert clock.timestamps(0, MS).tolist() == [0, MS]


# -- the buffer -----------------------------------------------------------------------------------
@settings(max_examples=60, deadline=None)
@given(
    st.lists(st.lists(st.integers(0, 1000), min_size=1, max_size=30), min_size=1, max_size=12),
    st.integers(0, 1000),
    st.integers(0, 400),
)
def test_slice_equals_a_brute_force_filter_even_for_reordered_packets(
    chunks, t0: int, width: int
) -> None:
    buffer = EventBuffer(max_events=10_000, max_duration_ns=10_000)
    packets = [make_events(sorted(c), seed=i) for i, c in enumerate(chunks)]
    for packet in packets:
        buffer.add(packet)
    everything = np.concatenate(packets)
    expected = everything[(everything['t'] >= t0) & (everything['t'] <= t0 + width)]
    got = buffer.slice(t0, t0 + width)
    assert np.all(np.diff(got['t']) >= 0)
    # Same multiset of events (order among equal times may differ between packets).
    key = ['t', 'x', 'y', 'p']
    np.testing.assert_array_equal(np.sort(got, order=key), np.sort(expected, order=key))


def test_an_unsorted_packet_is_sorted_on_arrival() -> None:
    buffer = EventBuffer(100, 10_000)
    buffer.add(make_events([5, 1, 3]))
    assert buffer.slice(0, 10)['t'].tolist() == [1, 3, 5]


def test_buffer_keeps_at_most_max_events_and_says_from_when_it_is_complete() -> None:
    buffer = EventBuffer(max_events=10, max_duration_ns=10**12)
    buffer.add(make_events(range(0, 8)))
    assert buffer.complete_from_ns is None
    discarded = buffer.add(make_events(range(8, 14)))
    assert discarded == 4 and len(buffer) == 10
    assert buffer.complete_from_ns == 4
    assert buffer.slice(0, 100)['t'].tolist() == list(range(4, 14))


def test_buffer_keeps_at_most_max_duration_of_sensor_time() -> None:
    buffer = EventBuffer(max_events=10**6, max_duration_ns=100)
    for start in range(0, 1000, 50):
        buffer.add(make_events(range(start, start + 50)))
    held = buffer.slice(0, 10**6)['t']
    assert held.min() == 999 - 100 and held.max() == 999
    assert buffer.complete_from_ns == 899


def test_many_small_packets_are_compacted_without_losing_events() -> None:
    buffer = EventBuffer(10**6, 10**9)
    for k in range(600):
        buffer.add(make_events([k * 10, k * 10 + 5]))
    assert buffer.chunk_count < 300 and len(buffer) == 1200
    assert buffer.slice(100, 200)['t'].tolist() == list(range(100, 201, 5))


def test_small_packets_are_merged_by_doubling_into_chunks_no_larger_than_the_small_size() -> None:
    # a DAVIS346's packets (39 events): each event copied a few times, not once per merge
    buffer = EventBuffer(10**7, 10**12)
    for k in range(3000):
        buffer.add(make_events(range(k * 40, k * 40 + 39)))
    sizes = [len(chunk) for chunk in buffer._chunks]
    assert sum(sizes) == 3000 * 39 and max(sizes) <= SMALL_CHUNK
    assert sizes == sorted(sizes, reverse=True)  # the binary counter's levels, largest first
    assert len(sizes) <= 3000 * 39 // (SMALL_CHUNK // 2) + 8 + 16
    t = buffer.slice(0, 10**9)['t']
    assert t.size == 3000 * 39 and np.all(np.diff(t) > 0)


def test_a_late_packet_merged_with_its_neighbours_comes_out_sorted() -> None:
    buffer = EventBuffer(10**6, 10**9)
    for k in range(40):
        buffer.add(make_events([k * 10 + 1, k * 10 + 2] if k != 20 else [5, 6]))  # 20 is late
    t = buffer.slice(0, 10**6)['t']
    assert t.size == 80 and np.all(np.diff(t) >= 0) and t[:4].tolist() == [1, 2, 5, 6]


# -- windows --------------------------------------------------------------------------------------
def test_a_window_is_ready_only_once_an_event_past_its_end_arrives() -> None:
    windower = Windower(WindowConfig(frames_per_exposure=3, timeout_s=60))
    windower.add_frame(make_frame(100, 200), now_s=0.0)
    windower.add_events(make_events([90, 100, 150, 200]), now_s=0.0)
    assert windower.pop_ready(0.0)[0] == []  # t == t1 does not close the closed window
    windower.add_events(make_events([201, 300]), now_s=0.0)
    (window,), reports = windower.pop_ready(0.0)
    assert reports == []
    assert window.events['t'].tolist() == [100, 150, 200]
    assert window.timestamps_ns.tolist() == [100, 150, 200]
    assert not window.timed_out
    assert windower.pop_ready(0.0)[0] == []  # each window comes out once


def test_a_frame_arriving_after_its_events_is_ready_at_once() -> None:
    windower = Windower(WindowConfig(frames_per_exposure=2))
    windower.add_events(make_events(range(0, 1000, 10)), now_s=0.0)
    windower.add_frame(make_frame(200, 300), now_s=0.0)
    (window,), _ = windower.pop_ready(0.0)
    assert window.events['t'].tolist() == list(range(200, 301, 10))


def test_a_window_without_events_past_its_end_is_served_after_the_timeout_with_a_warning() -> None:
    windower = Windower(WindowConfig(timeout_s=0.5))
    windower.add_frame(make_frame(100, 200, arrival_s=10.0), now_s=10.0)
    windower.add_events(make_events([120, 180]), now_s=10.1)
    assert windower.pop_ready(10.4)[0] == []
    (window,), reports = windower.pop_ready(10.6)
    assert window.timed_out and window.events['t'].tolist() == [120, 180]
    assert [r.kind for r in reports] == ['window_timeout'] and not reports[0].dropped
    assert windower.faults['window_timeout'] == 1


def test_a_frame_with_no_events_while_the_stream_goes_on_is_served_as_a_static_window() -> None:
    windower = Windower(WindowConfig(timeout_s=0.5))
    windower.add_frame(make_frame(100, 200, arrival_s=0.0), now_s=0.0)
    windower.add_events(make_events([50, 250]), now_s=0.1)
    ready, reports = windower.pop_ready(0.1)
    assert len(ready) == 1 and ready[0].events.size == 0 and not ready[0].timed_out
    assert reports == [] and not windower.dropped


def test_without_static_frames_a_frame_with_no_events_is_skipped_and_counted() -> None:
    windower = Windower(WindowConfig(timeout_s=0.5, static_frames=False))
    windower.add_frame(make_frame(100, 200, arrival_s=0.0), now_s=0.0)
    windower.add_events(make_events([50, 250]), now_s=0.1)
    ready, reports = windower.pop_ready(0.1)
    assert ready == [] and windower.dropped['no_events'] == 1
    assert reports == [] or reports[0].kind == 'no_events'


def test_frames_without_any_events_time_out_and_are_dropped_with_a_hint() -> None:
    windower = Windower(WindowConfig(timeout_s=0.5))
    windower.add_frame(make_frame(100, 200, arrival_s=0.0), now_s=0.0)
    ready, reports = windower.pop_ready(1.0)
    assert ready == [] and windower.dropped['no_events'] == 1
    assert 'is the event topic connected?' in reports[0].message


def test_time_jumping_backwards_resets_the_stream_and_drops_the_waiting_windows() -> None:
    windower = Windower(WindowConfig(time_jump_ns=1000, reorder_ns=1000, timeout_s=60))
    windower.add_events(make_events(range(5000, 6000, 10)), now_s=0.0)
    windower.add_frame(make_frame(5900, 6500), now_s=0.0)
    reports = windower.add_events(make_events([10, 20, 30]), now_s=0.0)  # the bag looped
    assert [r.kind for r in reports] == ['time_jump_backward']
    assert windower.dropped['time_jump'] == 1 and windower.pending == []
    assert len(windower.buffer) == 3
    # The stream goes on from the new time: a new frame gets its window.
    windower.add_frame(make_frame(15, 25), now_s=0.0)
    (window,), _ = windower.pop_ready(0.0)
    assert window.events['t'].tolist() == [20]


def test_a_frame_jumping_backwards_also_resets_the_stream() -> None:
    windower = Windower(WindowConfig(time_jump_ns=1000, reorder_ns=1000, timeout_s=60))
    windower.add_frame(make_frame(5000, 5100), now_s=0.0)
    reports = windower.add_frame(make_frame(0, 100), now_s=0.0)
    assert [r.kind for r in reports] == ['time_jump_backward']
    assert [f.t0_ns for f in windower.pending] == [0]


def test_a_short_loop_resets_however_much_shorter_than_time_jump_it_is() -> None:
    # a 0.3 s bag played again: its events step back 0.3 s, far less than time_jump (1 s)
    windower = Windower(WindowConfig(timeout_s=60))
    first = make_events(np.arange(0, 300 * MS, MS))
    windower.add_events(first, now_s=0.0)
    windower.add_frame(make_frame(250 * MS, 260 * MS), now_s=0.0)
    windower.pop_ready(0.0)
    windower.add_frame(make_frame(290 * MS, 299 * MS), now_s=0.0)  # waits: the bag ends
    reports = windower.add_events(first[:100].copy(), now_s=0.0)  # the same first packet again
    assert [r.kind for r in reports] == ['time_jump_backward']  # not taken for a duplicate
    assert windower.dropped['time_jump'] == 1 and len(windower.buffer) == 100


def test_a_step_back_within_the_reordering_tolerance_is_merged_not_reset() -> None:
    windower = Windower(WindowConfig(timeout_s=60))
    windower.add_frame(make_frame(0, 30 * MS), now_s=0.0)
    windower.add_events(make_events([10 * MS, 25 * MS]), now_s=0.0)
    reports = windower.add_events(make_events([5 * MS + REORDER_NS // 2]), now_s=0.0)
    assert reports == [] and len(windower.buffer) == 3 and len(windower.pending) == 1


def test_a_restarted_stream_resets_on_any_step_back() -> None:
    windower = Windower(WindowConfig(timeout_s=60))
    windower.add_events(make_events([10 * MS, 25 * MS]), now_s=0.0)
    reports = windower.add_events(make_events([24 * MS]), now_s=0.0, restarted=True)
    assert [r.kind for r in reports] == ['time_jump_backward']
    assert windower.buffer.slice(0, 100 * MS)['t'].tolist() == [24 * MS]


@pytest.mark.parametrize('where', ['ahead of', 'behind'])
def test_a_frame_in_another_clock_than_the_flowing_events_is_dropped_with_the_gap(where) -> None:
    windower = Windower(WindowConfig(timeout_s=60))
    windower.add_events(make_events(np.arange(14 * 10**9, 14 * 10**9 + 50 * MS, MS)), now_s=0.0)
    stamp = 1_665_782_665 * 10**9 if where == 'ahead of' else 10 * MS
    reports = windower.add_frame(make_frame(stamp, stamp + 5 * MS), now_s=0.1)
    assert [r.kind for r in reports] == ['clock_mismatch'] and reports[0].dropped
    assert f'frames are 1.666e+09 s {where}' in reports[0].message or where == 'behind'
    assert 'different clocks?' in reports[0].message and windower.pending == []
    gap = windower.last_clock_gap_ns
    assert (gap > 10**18) if where == 'ahead of' else (-15 * 10**9 < gap < -13 * 10**9)


def test_a_frame_ahead_of_events_that_stopped_waits_for_them_instead() -> None:
    windower = Windower(WindowConfig(timeout_s=60))
    windower.add_events(make_events([MS, 2 * MS]), now_s=0.0)
    reports = windower.add_frame(make_frame(100 * 10**9, 100 * 10**9 + MS), now_s=30.0)
    assert reports == [] and len(windower.pending) == 1


def test_outputs_are_stamped_in_the_frame_clock_and_a_fixed_grid_lies_on_it() -> None:
    offset = 1_700_000_000 * 10**9 + 123_456
    windower = Windower(WindowConfig(timeout_s=60, output_rate_hz=1000.0))
    windower.add_events(make_events(np.arange(0, 20 * MS, MS // 2)), now_s=0.0)
    frame = PendingFrame(np.zeros((6, 8), np.float32), 2 * MS, 7 * MS, 4 * MS, 'cam', 0.0, offset)
    windower.add_frame(frame, now_s=0.0)
    (window,), _ = windower.pop_ready(0.0)
    stamps = window.output_stamps_ns
    assert np.all(stamps % MS == 0) and len(stamps) == 5  # the 1 kHz grid of the frame clock
    assert np.all((window.timestamps_ns >= 2 * MS) & (window.timestamps_ns <= 7 * MS))
    np.testing.assert_array_equal(stamps - offset, window.timestamps_ns)


def test_time_jumping_forwards_is_reported_and_closes_the_waiting_window() -> None:
    windower = Windower(WindowConfig(time_jump_ns=1000, timeout_s=60))
    windower.add_frame(make_frame(0, 100), now_s=0.0)
    windower.add_events(make_events([10, 50]), now_s=0.0)
    reports = windower.add_events(make_events([10_000]), now_s=0.0)
    assert [r.kind for r in reports] == ['time_jump_forward']
    (window,), _ = windower.pop_ready(0.0)
    assert window.events['t'].tolist() == [10, 50]


def test_a_duplicate_packet_is_ignored_and_counted() -> None:
    windower = Windower(WindowConfig(timeout_s=60))
    packet = make_events([10, 20, 30])
    windower.add_events(packet, now_s=0.0)
    reports = windower.add_events(packet.copy(), now_s=0.0)
    assert [r.kind for r in reports] == ['duplicate_events']
    assert len(windower.buffer) == 3


def test_out_of_order_packets_still_fill_their_window_in_time_order() -> None:
    windower = Windower(WindowConfig(timeout_s=60))
    windower.add_frame(make_frame(0, 100), now_s=0.0)
    windower.add_events(make_events([60, 80]), now_s=0.0)
    windower.add_events(make_events([20, 40]), now_s=0.0)  # arrived late, before the window closed
    windower.add_events(make_events([150]), now_s=0.0)
    (window,), _ = windower.pop_ready(0.0)
    assert window.events['t'].tolist() == [20, 40, 60, 80]
    reports = windower.add_events(make_events([90]), now_s=0.0)  # too late: the window is gone
    assert [r.kind for r in reports] == ['late_events']


def test_a_duplicate_frame_is_dropped() -> None:
    windower = Windower(WindowConfig(timeout_s=60))
    windower.add_frame(make_frame(0, 100), now_s=0.0)
    reports = windower.add_frame(make_frame(0, 100), now_s=0.0)
    assert [r.kind for r in reports] == ['duplicate_frame'] and reports[0].dropped


def test_waiting_frames_are_bounded_dropping_the_oldest() -> None:
    windower = Windower(WindowConfig(max_pending=3, timeout_s=60))
    for k in range(5):
        windower.add_frame(make_frame(k * 100, k * 100 + 50), now_s=0.0)
    assert [f.t0_ns for f in windower.pending] == [200, 300, 400]
    assert windower.dropped['pending_overflow'] == 2


def test_a_frame_older_than_the_buffer_is_dropped_with_a_clock_hint() -> None:
    windower = Windower(WindowConfig(max_duration_ns=1000, time_jump_ns=10**9))
    windower.add_events(make_events(range(0, 5000, 10)), now_s=0.0)
    reports = windower.add_frame(make_frame(100, 200), now_s=0.0)
    assert [r.kind for r in reports] == ['frame_too_old'] and 'another clock' in reports[0].message


def test_a_flood_that_overflows_the_buffer_drops_the_window_it_truncated() -> None:
    windower = Windower(WindowConfig(max_events=100, timeout_s=60))
    windower.add_frame(make_frame(0, 10_000), now_s=0.0)
    windower.add_events(make_events(range(0, 50)), now_s=0.0)
    reports = windower.add_events(make_events(range(50, 200)), now_s=0.0)
    assert [r.kind for r in reports] == ['buffer_overflow']
    assert len(windower.buffer) == 100 and windower.pending == []


def test_fixed_output_rate_renders_the_grid_instants_inside_each_exposure() -> None:
    windower = Windower(WindowConfig(output_rate_hz=1e9 / 40, timeout_s=60))  # every 40 ns
    windower.add_frame(make_frame(0, 100), now_s=0.0)
    windower.add_frame(make_frame(101, 115), now_s=0.0)  # holds no grid instant: nothing to render
    windower.add_frame(make_frame(140, 200), now_s=0.0)
    windower.add_events(make_events(range(0, 300, 7)), now_s=0.0)
    ready, _ = windower.pop_ready(0.0)
    assert [w.timestamps_ns.tolist() for w in ready] == [[0, 40, 80], [160, 200]]
    assert sum(windower.dropped.values()) == 0


# -- queue and statistics -------------------------------------------------------------------------
def test_a_full_queue_drops_its_oldest_item() -> None:
    queue: DropOldestQueue[int] = DropOldestQueue(2)
    assert queue.put(1) is None and queue.put(2) is None
    assert queue.put(3) == 1
    assert [queue.get(0), queue.get(0), queue.get(0.01)] == [2, 3, None]


def test_closing_the_queue_wakes_a_waiting_consumer() -> None:
    queue: DropOldestQueue[int] = DropOldestQueue(1)
    got: list[object] = []
    # No timeout on the get: only close() can end the wait (the join's 60 s guard a hang).
    worker = threading.Thread(target=lambda: got.append(queue.get(timeout=None)), daemon=True)
    worker.start()
    time.sleep(0.05)
    queue.close()
    worker.join(60)
    assert not worker.is_alive() and got == [None]


def test_rolling_percentiles_and_rates() -> None:
    stats = RollingStats(maxlen=100)
    assert np.isnan(stats.percentiles([50])[0])
    for v in range(1, 201):
        stats.add(v)
    assert stats.percentiles([50, 100]) == [150.5, 200.0]  # only the last 100 samples are kept
    meter = RateMeter(now_s=0.0)
    meter.add(30)
    assert meter.rate(2.0) == 15.0 and meter.rate(3.0) == 0.0
