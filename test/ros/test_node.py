"""deblur_node in this process, with real rclpy: the published frames are the model's answer on the
frame's window, stamped at their render times, for every input type and exposure source; the node
survives bad input and overload and reports them.
"""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest
import torch

from deblursr_core import EDI
from deblursr_core.events import EVENT_DTYPE
from deblursr_ros.images import image_to_luminance
from deblursr_ros.window import exposure_window, render_timestamps

pytestmark = pytest.mark.ros

W, H = 40, 32
MS = 1_000_000
T_BASE = 5_000 * MS  # sensor time of the first frame's stamp: 5 s


def scene(stamp_ns: int, seed: int = 0, n: int = 3000, span_ns: int = 8 * MS):
    """A blurry mono8 frame and events covering stamp -/+ span/2 (sorted)."""
    rng = np.random.default_rng(seed)
    pixels = rng.integers(30, 220, (H, W), dtype=np.uint8)
    events = np.empty(n, EVENT_DTYPE)
    events['t'] = np.sort(rng.integers(stamp_ns - span_ns // 2, stamp_ns + span_ns // 2, n))
    events['x'], events['y'] = rng.integers(0, W, n), rng.integers(0, H, n)
    events['p'] = rng.choice(np.array([-1, 1], np.int8), n)
    return pixels, events


def stamp_ns(msg) -> int:
    return msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec


def expected_frames(pixels, events, stamp, exposure_us, count, scale=1, position='mid'):
    t0, t1 = exposure_window(stamp, exposure_us * 1000, position)
    stamps = render_timestamps(t0, t1, count)
    lum = image_to_luminance(_Img(pixels))
    return stamps, EDI().deblur(lum, events, exposure=(t0, t1), timestamps=stamps, scale=scale)


class _Img:
    def __init__(self, pixels: np.ndarray) -> None:
        self.height, self.width = pixels.shape
        self.encoding, self.is_bigendian, self.step, self.data = (
            'mono8',
            0,
            pixels.shape[1],
            pixels.tobytes(),
        )


def feed(harness, pixels, events, stamp, packets: int = 3) -> None:
    """The frame first, then its events in packets (the last ones past the exposure end)."""
    harness.publish_frame(pixels, stamp)
    for chunk in np.array_split(events, packets):
        harness.publish_events(chunk, width=W, height=H)


def as_float(msg) -> np.ndarray:
    assert msg.encoding == '32FC1'
    return np.frombuffer(bytes(msg.data), '<f4').reshape(msg.height, msg.width)


def diag_values(harness) -> dict[str, str]:
    """The latest /diagnostics key/values of every status, merged."""
    with harness.lock:
        if not harness.diagnostics:
            return {}
        last = harness.diagnostics[-1]
    return {kv.key: kv.value for status in last.status for kv in status.values}


def diag_messages(harness) -> str:
    """Every status message /diagnostics has carried so far, joined."""
    with harness.lock:
        return ' | '.join(status.message for m in harness.diagnostics for status in m.status)


def test_published_frames_equal_edi_on_the_same_window_with_exact_stamps(node_harness) -> None:
    harness = node_harness(
        {
            'model': 'edi',
            'frames_per_exposure': 5,
            'output_encoding': '32FC1',
            'exposure_us': 4000,
            'window_timeout_s': 10.0,
        },
        model=EDI(),
    )
    pixels, events = scene(T_BASE)
    feed(harness, pixels, events, T_BASE)
    harness.wait_for(lambda: len(harness.received()) == 5, 20, 'five sharp frames')
    stamps, frames = expected_frames(pixels, events, T_BASE, 4000, 5)
    got = harness.received()
    assert [stamp_ns(m) for m in got] == stamps.tolist()
    assert {m.header.frame_id for m in got} == {'davis'}
    for msg, frame in zip(got, frames, strict=True):
        np.testing.assert_array_equal(as_float(msg), frame)
    assert harness.node.windows_processed == 1


def test_super_resolution_scales_the_frames_and_the_camera_info(node_harness) -> None:
    from sensor_msgs.msg import CameraInfo

    harness = node_harness(
        {
            'model': 'edi',
            'frames_per_exposure': 3,
            'output_encoding': 'mono16',
            'scale': 2,
            'window_timeout_s': 10.0,
        },
        model=EDI(),
    )
    info = CameraInfo(width=W, height=H, distortion_model='plumb_bob')
    info.k = [50.0, 0.0, 19.5, 0.0, 50.0, 15.5, 0.0, 0.0, 1.0]
    info.p = [50.0, 0.0, 19.5, 0.0, 0.0, 50.0, 15.5, 0.0, 0.0, 0.0, 1.0, 0.0]
    harness.info_pub.publish(info)
    harness.wait_for(lambda: harness.node.camera_info is not None, 5, 'camera info')
    pixels, events = scene(T_BASE, seed=1)
    feed(harness, pixels, events, T_BASE)
    harness.wait_for(
        lambda: len(harness.received()) == 3 and len(harness.infos) == 3, 20, 'frames'
    )
    stamps, frames = expected_frames(pixels, events, T_BASE, 5000, 3, scale=2)
    for msg, frame in zip(harness.received(), frames, strict=True):
        assert (msg.width, msg.height, msg.encoding) == (2 * W, 2 * H, 'mono16')
        got = np.frombuffer(bytes(msg.data), '<u2').reshape(2 * H, 2 * W)
        np.testing.assert_array_equal(got, np.rint(frame * 65535).astype(np.uint16))
    scaled = harness.infos[0]
    assert (scaled.width, scaled.height) == (2 * W, 2 * H)
    assert list(scaled.k) == [100.0, 0.0, 39.5, 0.0, 100.0, 31.5, 0.0, 0.0, 1.0]
    assert [stamp_ns(m) for m in harness.infos] == stamps.tolist()


def test_fixed_output_rate_stamps_frames_on_a_grid_across_frames(node_harness) -> None:
    harness = node_harness(
        {'model': 'edi', 'output_rate_hz': 1000.0, 'exposure_us': 4000, 'window_timeout_s': 10.0},
        model=EDI(),
    )
    for k in range(2):
        stamp = T_BASE + k * 10 * MS
        pixels, events = scene(stamp, seed=k, span_ns=12 * MS)
        feed(harness, pixels, events, stamp)
    # Each 4 ms exposure holds 5 instants of the 1 ms grid; the last packets close both windows.
    harness.wait_for(lambda: len(harness.received()) == 10, 20, 'ten grid frames')
    got = sorted(stamp_ns(m) for m in harness.received())
    assert got == [T_BASE + d for d in range(-2 * MS, 3 * MS, MS)] + [
        T_BASE + 10 * MS + d for d in range(-2 * MS, 3 * MS, MS)
    ]


def test_a_bad_burst_is_reported_by_kind_and_the_next_good_window_is_still_right(
    node_harness,
) -> None:
    harness = node_harness(
        {
            'model': 'edi',
            'frames_per_exposure': 4,
            'output_encoding': '32FC1',
            # generous: the good window must close on its own trailing events; with 0.3 s a
            # loaded CI machine delivered them late once and the window closed without them
            'window_timeout_s': 3.0,
            'diagnostics_period_s': 0.2,
            'log_throttle_s': 0.0,
        },
        model=EDI(),
    )
    bad = T_BASE - 100 * MS
    pixels, events = scene(bad)
    harness.publish_events(events[:10], width=W, height=H, encoding='h264', data=b'\x00' * 16)
    harness.publish_events(
        events[:10], width=W, height=H, data=b'\x01\x02\x03'
    )  # truncated mono word
    from event_camera_msgs.msg import EventPacket
    from rclpy.serialization import serialize_message

    whole = serialize_message(EventPacket(encoding='mono', events=b'\x00' * 16))
    harness.publish_serialized(whole[:-3])  # cut short on the wire: its events field
    harness.publish_frame(pixels, bad, encoding='yuv422')
    harness.publish_frame(
        pixels[:, :10].copy(), bad, data=pixels[:, :10].tobytes()[:-7]
    )  # short data
    harness.publish_frame(np.full((H, W), np.nan, np.float32), bad, encoding='32FC1')
    harness.publish_frame(np.zeros((H + 2, W), np.uint8), bad)  # not the events' sensor size
    # A frame whose exposure holds no events; later than the others: an earlier stamp would be a
    # frame time jump, which resets the buffer and, when the executor reads the frames after
    # the good scene's first event packets, takes those with it.
    harness.publish_frame(pixels, bad + 50 * MS)
    harness.publish_events(events, width=W, height=H)
    harness.wait_for(
        lambda: harness.node.counts()[1].get('frame_size_mismatch'), 10, 'the size check'
    )
    good_pixels, good_events = scene(T_BASE, seed=7)
    feed(harness, good_pixels, good_events, T_BASE)
    stamps, frames = expected_frames(good_pixels, good_events, T_BASE, 5000, 4)

    def good_frames() -> list:
        return [m for m in harness.received() if stamp_ns(m) >= T_BASE - 3 * MS]

    # all four (not a fixed sleep after the first: a loaded machine may take longer), then a
    # moment for any frame beyond them
    harness.wait_for(lambda: len(good_frames()) >= len(stamps), 20, 'the good window')
    time.sleep(0.2)
    good = good_frames()
    assert [stamp_ns(m) for m in good] == stamps.tolist()
    for msg, frame in zip(good, frames, strict=True):
        np.testing.assert_array_equal(as_float(msg), frame)
    faults, dropped = harness.node.counts()
    assert faults['unknown_encoding'] == 1 and faults['bad_event_packet'] == 2
    assert dropped['bad_image'] == 3 and dropped['frame_size_mismatch'] == 1
    # The frame without events in its exposure, while the events went on past it: published as
    # it is at each of its instants (static_frames), not dropped.
    assert 'no_events' not in dropped and harness.node.windows_static == 1
    quiet = bad + 50 * MS
    static = [m for m in harness.received() if abs(stamp_ns(m) - quiet) <= 3 * MS]
    assert len(static) == 4
    for msg in static:
        np.testing.assert_array_equal(as_float(msg), image_to_luminance(_Img(pixels)))
    harness.wait_for(lambda: 'dropped_bad_image' in diag_values(harness), 5, 'diagnostics')
    values = diag_values(harness)
    for key in (
        'fault_unknown_encoding',
        'fault_bad_event_packet',
        'dropped_bad_image',
        'dropped_frame_size_mismatch',
        'windows_static',
    ):
        assert int(values[key]) >= 1, key


def test_a_looped_bag_resets_the_stream_and_serves_the_next_window(node_harness) -> None:
    harness = node_harness(
        {
            'model': 'edi',
            'frames_per_exposure': 2,
            'output_encoding': '32FC1',
            'window_timeout_s': 10.0,
        },
        model=EDI(),
    )
    pixels, events = scene(T_BASE + 3_000 * MS)  # late in the bag
    feed(harness, pixels, events, T_BASE + 3_000 * MS)
    harness.wait_for(lambda: len(harness.received()) == 2, 20, 'the first window')
    pixels, events = scene(T_BASE, seed=3)  # the bag starts again, 3 s earlier
    # The frame of the new loop first (it resets the stream), then the event packets, whose
    # stamps jump back too: they reset the decoder but must not drop the frame waiting for them.
    harness.publish_frame(pixels, T_BASE)
    harness.wait_for(lambda: len(harness.node.windower.pending) == 1, 10, 'the frame to wait')
    for chunk in np.array_split(events, 3):
        harness.publish_events(chunk, width=W, height=H)
    harness.wait_for(lambda: len(harness.received()) == 4, 20, 'the window after the loop')
    stamps, frames = expected_frames(pixels, events, T_BASE, 5000, 2)
    assert [stamp_ns(m) for m in harness.received()[2:]] == stamps.tolist()
    for msg, frame in zip(harness.received()[2:], frames, strict=True):
        np.testing.assert_array_equal(as_float(msg), frame)
    faults = harness.node.counts()[0]
    assert faults['time_jump_backward'] == 1 and faults['decoder_reset'] == 1


class SlowEDI(EDI):
    """EDI that takes ``delay_s`` longer: a model slower than the frame rate."""

    def __init__(self, delay_s: float) -> None:
        super().__init__()
        self.delay_s = delay_s

    def deblur(self, *args, **kwargs):
        time.sleep(self.delay_s)
        return super().deblur(*args, **kwargs)


def test_a_model_slower_than_the_frames_drops_the_oldest_windows_and_keeps_latency_bounded(
    node_harness,
) -> None:
    delay = 0.5  # long against the 10 ms frame spacing, so a stall of the feeding test stays small
    harness = node_harness(
        {
            'model': 'edi',
            'frames_per_exposure': 1,
            'max_queued_windows': 1,
            'window_timeout_s': 10.0,
            'output_encoding': '32FC1',
        },
        model=SlowEDI(delay),
    )
    frames = 12
    for k in range(frames):  # 100 frames/s for a model that does 2
        stamp = T_BASE + k * 10 * MS
        pixels, events = scene(stamp, seed=k, n=400, span_ns=10 * MS)
        feed(harness, pixels, events, stamp, packets=1)
        time.sleep(0.01)
    closing = scene(T_BASE + frames * 10 * MS, n=100)[1]
    harness.publish_events(closing, width=W, height=H)  # closes the last window
    harness.wait_for(
        lambda: (
            harness.node.windows_processed + harness.node.counts()[1].get('overload', 0) == frames
        ),
        20,
        'every window processed or dropped',
    )
    dropped = harness.node.counts()[1]['overload']
    assert dropped >= frames // 2
    assert harness.node.windows_processed >= 2
    # With one window queued and one in the model, no frame waits much longer than two
    # inferences: measured against the node's own inference times, so a load stretches both.
    (longest,) = harness.node.latency_s.percentiles([100])
    (slowest,) = harness.node.inference_s.percentiles([100])
    assert slowest >= delay and longest < 3 * slowest, (longest, slowest)
    # What came out last is the newest window's, and right.
    harness.wait_for(
        lambda: len(harness.received()) == harness.node.frames_published, 10, 'the last frame'
    )
    last = harness.received()[-1]
    (expected_stamp,), (expected,) = expected_frames(pixels, events, stamp, 5000, 1)
    assert stamp_ns(last) == expected_stamp == T_BASE + (frames - 1) * 10 * MS
    np.testing.assert_array_equal(as_float(last), expected)


class RendezvousEDI(EDI):
    """EDI whose deblur of the window starting at ``first_t0`` waits until another window's
    deblur has started (10 s at most): with two inference workers that window finishes last.
    Counts the deblurs running at once."""

    def __init__(self, first_t0: int) -> None:
        super().__init__()
        self.first_t0 = first_t0
        self.other_started = threading.Event()
        self.lock = threading.Lock()
        self.running = self.most_running = 0

    def deblur(self, blurry, events, exposure, *args, **kwargs):
        with self.lock:
            self.running += 1
            self.most_running = max(self.most_running, self.running)
        try:
            if exposure[0] == self.first_t0:
                self.other_started.wait(10.0)
            else:
                self.other_started.set()
            return super().deblur(blurry, events, exposure, *args, **kwargs)
        finally:
            with self.lock:
                self.running -= 1


def test_two_inference_workers_deblur_two_windows_at_once_and_publish_in_window_order(
    node_harness, request
) -> None:
    threads = torch.get_num_threads()  # two workers split torch's threads between them
    request.addfinalizer(lambda: torch.set_num_threads(threads))
    stamps_in = [T_BASE, T_BASE + 10 * MS]
    first_t0 = exposure_window(T_BASE, 5000 * 1000, 'mid')[0]
    model = RendezvousEDI(first_t0)
    harness = node_harness(
        {
            'model': 'edi',
            'frames_per_exposure': 2,
            'inference_workers': 2,
            'window_timeout_s': 10.0,
            'output_encoding': '32FC1',
        },
        model=model,
    )
    scenes = [scene(stamp, seed=k, n=400, span_ns=10 * MS) for k, stamp in enumerate(stamps_in)]
    for (pixels, events), stamp in zip(scenes, stamps_in, strict=True):
        feed(harness, pixels, events, stamp, packets=1)
    harness.publish_events(scene(T_BASE + 20 * MS, n=100)[1], width=W, height=H)
    harness.wait_for(lambda: len(harness.received()) == 4, 30, 'both windows published')
    # The first window finished last (it waited for the second to start) and still went first.
    assert model.most_running == 2
    got = harness.received()
    expected_stamps, expected = [], []
    for (pixels, events), stamp in zip(scenes, stamps_in, strict=True):
        ts, frames = expected_frames(pixels, events, stamp, 5000, 2)
        expected_stamps += ts.tolist()
        expected += list(frames)
    assert [stamp_ns(m) for m in got] == expected_stamps
    for msg, frame in zip(got, expected, strict=True):
        np.testing.assert_array_equal(as_float(msg), frame)
    assert harness.node.windows_processed == 2


def test_an_event_flood_keeps_the_buffer_bounded(node_harness) -> None:
    harness = node_harness(
        {'model': 'edi', 'max_buffer_events': 20_000, 'window_timeout_s': 10.0}, model=EDI()
    )
    rng = np.random.default_rng(5)
    t = T_BASE
    for _ in range(
        40
    ):  # 40 packets of 5,000 events over 0.4 ms each: 12.5 M events/s of sensor time
        events = np.empty(5000, EVENT_DTYPE)
        events['t'] = np.sort(rng.integers(t, t + 400_000, 5000))
        events['x'], events['y'] = rng.integers(0, W, 5000), rng.integers(0, H, 5000)
        events['p'] = 1
        harness.publish_events(events, width=W, height=H)
        t += 400_000
    harness.wait_for(lambda: harness.node.windower.events_in >= 150_000, 20, 'the flood')
    assert len(harness.node.windower.buffer) <= 20_000 + 5000


# -- other inputs: dvs EventArray, the exposure topic, the stamp position, frames without events --


def publish_dvs(harness, events) -> None:
    from dvs_msgs.msg import Event, EventArray

    from deblursr_ros.ros_msgs import ns_to_time

    msg = EventArray(width=W, height=H)
    msg.header.stamp = ns_to_time(int(events['t'][0]))
    msg.events = [
        Event(x=int(e['x']), y=int(e['y']), ts=ns_to_time(int(e['t'])), polarity=bool(e['p'] > 0))
        for e in events
    ]
    harness.events_pub.publish(msg)


def test_dvs_event_arrays_give_the_same_answer_as_event_packets(node_harness) -> None:
    harness = node_harness(
        {
            'model': 'edi',
            'event_msg_type': 'dvs',
            'frames_per_exposure': 3,
            'output_encoding': '32FC1',
            'window_timeout_s': 10.0,
        },
        model=EDI(),
    )
    pixels, events = scene(T_BASE, seed=11, n=600)
    harness.publish_frame(pixels, T_BASE)
    for chunk in np.array_split(events, 3):
        publish_dvs(harness, chunk)
    harness.wait_for(lambda: len(harness.received()) == 3, 20, 'three sharp frames')
    stamps, frames = expected_frames(pixels, events, T_BASE, 5000, 3)
    assert [stamp_ns(m) for m in harness.received()] == stamps.tolist()
    for msg, frame in zip(harness.received(), frames, strict=True):
        np.testing.assert_array_equal(as_float(msg), frame)


def test_legacy_event_arrays_give_the_same_answer_as_event_packets(node_harness) -> None:
    pytest.importorskip('event_array_msgs.msg', reason='event_array_msgs is not built here')
    harness = node_harness(
        {
            'model': 'edi',
            'event_msg_type': 'event_array',
            'frames_per_exposure': 3,
            'output_encoding': '32FC1',
            'window_timeout_s': 10.0,
        },
        model=EDI(),
    )
    pixels, events = scene(T_BASE, seed=12, n=600)
    feed(harness, pixels, events, T_BASE)
    harness.wait_for(lambda: len(harness.received()) == 3, 20, 'three sharp frames')
    stamps, frames = expected_frames(pixels, events, T_BASE, 5000, 3)
    assert [stamp_ns(m) for m in harness.received()] == stamps.tolist()
    for msg, frame in zip(harness.received(), frames, strict=True):
        np.testing.assert_array_equal(as_float(msg), frame)


def test_the_exposure_topic_sets_the_window_and_the_stamp_may_mark_its_start(node_harness) -> None:
    from std_msgs.msg import Int32

    harness = node_harness(
        {
            'model': 'edi',
            'stamp_position': 'start',
            'frames_per_exposure': 2,
            'output_encoding': '32FC1',
            'window_timeout_s': 10.0,
        },
        model=EDI(),
    )
    harness.exposure_pub.publish(Int32(data=2000))  # us
    harness.wait_for(lambda: harness.node.inputs.exposure_topic_us == 2000, 10, 'the exposure')
    pixels, events = scene(T_BASE, seed=2)
    harness.publish_frame(pixels, T_BASE)
    for chunk in np.array_split(events, 3):
        harness.publish_events(chunk, width=W, height=H)
    harness.wait_for(lambda: len(harness.received()) == 2, 20, 'two sharp frames')
    stamps, frames = expected_frames(pixels, events, T_BASE, 2000, 2, position='start')
    assert stamps.tolist() == [T_BASE, T_BASE + 2 * MS]
    assert [stamp_ns(m) for m in harness.received()] == stamps.tolist()
    for msg, frame in zip(harness.received(), frames, strict=True):
        np.testing.assert_array_equal(as_float(msg), frame)


def test_a_missing_exposure_topic_falls_back_to_exposure_us_with_a_warning(node_harness) -> None:
    harness = node_harness(
        {
            'model': 'edi',
            'exposure_source': 'topic',
            'exposure_us': 3000,
            'frames_per_exposure': 2,
            'window_timeout_s': 10.0,
        },
        model=EDI(),
    )
    pixels, events = scene(T_BASE, seed=4)
    harness.publish_frame(pixels, T_BASE)
    harness.publish_events(events, width=W, height=H)
    harness.wait_for(lambda: len(harness.received()) == 2, 20, 'two sharp frames')
    assert [stamp_ns(m) for m in harness.received()] == [T_BASE - 1500_000, T_BASE + 1500_000]
    assert harness.node.counts()[0]['exposure_missing'] == 1


def test_frames_without_events_are_skipped_after_the_timeout_and_diagnosed(node_harness) -> None:
    harness = node_harness(
        {'model': 'edi', 'window_timeout_s': 0.1, 'diagnostics_period_s': 0.1}, model=EDI()
    )
    pixels, _ = scene(T_BASE)
    for k in range(3):
        harness.publish_frame(pixels, T_BASE + k * 40 * MS)
    harness.wait_for(
        lambda: harness.node.counts()[1].get('no_events') == 3, 10, 'three skipped frames'
    )
    # any message since the frames: the diagnosis lasts only while the frames are recent, and on a
    # loaded machine the three skips can be counted after it has passed
    harness.wait_for(
        lambda: 'frames without events' in diag_messages(harness), 10, 'the diagnosis'
    )
    assert harness.received() == []
    assert diag_values(harness)['windows_processed'] == '0'


def test_a_callback_never_raises_even_on_an_object_that_is_no_message(node_harness) -> None:
    harness = node_harness({'model': 'edi'}, model=EDI())
    harness.node._on_events(object())  # no header, no fields: the decoder is never reached
    harness.node._on_image(None)
    assert harness.node.counts()[0]['internal_error'] == 2


SENSOR = 14_000 * MS  # metavision_driver: decoded evt3 times are seconds since the sensor started
ROS_OFFSET = 1_665_782_651_000 * MS  # ROS time - sensor time: the header stamps' clock


def feed_metavision_clocks(harness, pixels, events, sensor_stamp) -> None:
    """A frame of another camera stamped in ROS time, then events in sensor time whose packet
    header stamps are ROS time (each 0.3 ms after its first event)."""
    harness.publish_frame(pixels, sensor_stamp + ROS_OFFSET)
    for chunk in np.array_split(events, 3):
        harness.publish_events(
            chunk, width=W, height=H, stamp_ns=int(chunk['t'][0]) + ROS_OFFSET + 300_000
        )


def test_auto_places_ros_time_frames_against_sensor_time_events(node_harness) -> None:
    harness = node_harness(
        {
            'model': 'edi',
            'frames_per_exposure': 3,
            'output_encoding': '32FC1',
            'window_timeout_s': 10.0,
        },
        model=EDI(),
    )
    pixels, events = scene(SENSOR, seed=4)
    feed_metavision_clocks(harness, pixels, events, SENSOR)
    harness.wait_for(lambda: len(harness.received()) == 3, 20, 'three sharp frames')
    # the window in sensor time: the frame stamp minus the estimated offset (header - event)
    stamps, frames = expected_frames(pixels, events, SENSOR - 300_000, 5000, 3)
    assert [stamp_ns(m) for m in harness.received()] == (stamps + ROS_OFFSET + 300_000).tolist()
    for msg, frame in zip(harness.received(), frames, strict=True):
        np.testing.assert_array_equal(as_float(msg), frame)


def test_frames_in_another_clock_than_the_events_are_named_with_the_gap(node_harness) -> None:
    harness = node_harness(
        {
            'model': 'edi',
            'event_clock': 'sensor',
            'window_timeout_s': 10.0,
            'diagnostics_period_s': 0.2,
            'log_throttle_s': 0.0,
        },
        model=EDI(),
    )
    pixels, events = scene(SENSOR, seed=4)
    for chunk in np.array_split(events, 3):  # the events first: the stream is flowing
        harness.publish_events(chunk, width=W, height=H, stamp_ns=int(chunk['t'][0]) + ROS_OFFSET)
    harness.wait_for(lambda: harness.node.windower.events_in == len(events), 10, 'the events')
    harness.publish_frame(pixels, SENSOR + ROS_OFFSET)
    harness.wait_for(
        lambda: 'dropped_clock_mismatch' in diag_values(harness), 10, 'the clock diagnosis'
    )
    values = diag_values(harness)
    assert float(values['frames_minus_events_s']) == pytest.approx(ROS_OFFSET / 1e9, rel=1e-6)
    assert values['event_clock'] == 'sensor' and harness.received() == []


def test_frames_lost_before_the_node_show_in_the_diagnostics(node_harness) -> None:
    harness = node_harness(
        {'model': 'edi', 'window_timeout_s': 0.2, 'diagnostics_period_s': 0.2},
        model=EDI(),
    )
    pixels, _ = scene(T_BASE)
    for k in [*range(8), 11, 12]:  # three frames of a 50 ms stream never arrive
        harness.publish_frame(pixels, T_BASE + k * 50 * MS)
    harness.wait_for(lambda: diag_values(harness).get('frames_lost') == '3', 10, 'frames_lost')
    assert diag_values(harness)['frames_received'] == '10'


@pytest.mark.parametrize('name', ['fast', 'default'])
def test_scale_runs_the_shipped_model_of_that_scale(node_harness, name) -> None:
    from deblursr_core import Deblurrer

    model = Deblurrer.load(name)
    harness = node_harness(
        {'model': name, 'frames_per_exposure': 3, 'output_encoding': '32FC1', 'scale': 2},
        model=model,
    )
    assert harness.node.scale_error is None
    # each renders x2 itself (INTERPOLATED_SCALES); 'default' is the one trained with x2 truth
    assert model.for_scale(2) is model
    pixels, events = scene(T_BASE, seed=2)
    feed(harness, pixels, events, T_BASE)
    harness.wait_for(lambda: len(harness.received()) == 3, 30, 'three x2 frames')
    t0, t1 = exposure_window(T_BASE, 5_000_000, 'mid')
    stamps = render_timestamps(t0, t1, 3)
    lum = image_to_luminance(_Img(pixels))
    expected = Deblurrer.load(name).deblur(lum, events, (t0, t1), stamps, scale=2)
    for msg, frame in zip(harness.received(), expected, strict=True):
        assert (msg.width, msg.height) == (2 * W, 2 * H)
        np.testing.assert_allclose(as_float(msg), frame, atol=1e-5, rtol=0)


def test_a_scale_no_shipped_model_renders_is_named_and_the_node_stays_up(node_harness) -> None:
    from deblursr_core import Deblurrer

    harness = node_harness(
        {'model': 'fast', 'frames_per_exposure': 3, 'scale': 3, 'window_timeout_s': 10.0},
        model=Deblurrer.load('fast'),
    )
    assert 'no shipped model renders scale 3: the shipped scales are 1, 2, 4' in (
        harness.node.scale_error or ''
    )
    for k in range(2):  # every window is skipped with that error; the node goes on
        stamp = T_BASE + k * 20 * MS
        feed(harness, *scene(stamp, seed=k), stamp)
    harness.wait_for(
        lambda: harness.node.counts()[1].get('inference_error') == 2, 20, 'two skipped windows'
    )
    assert harness.received() == [] and harness.node.windows_processed == 0


def test_the_startup_heap_is_moved_out_of_the_collectors_reach() -> None:
    import gc

    from deblursr_ros.node import freeze_startup_heap

    before = gc.get_freeze_count()
    alive = [[i] for i in range(1000)]  # tracked containers, alive at start-up
    try:
        freeze_startup_heap()
        assert gc.get_freeze_count() >= before + len(alive)
    finally:
        gc.unfreeze()  # the rest of the test session collects as usual


class WarmingEDI(EDI):
    """EDI with a ``warm_up_thread`` that records the thread and size it ran with."""

    def __init__(self) -> None:
        super().__init__()
        self.warmed: list[tuple[str, object]] = []
        self.lock = threading.Lock()

    def warm_up_thread(self, size=None) -> None:
        with self.lock:
            self.warmed.append((threading.current_thread().name, size))


def test_each_inference_worker_warms_up_on_its_thread_before_the_node_is_built(
    node_harness, request
) -> None:
    threads = torch.get_num_threads()
    request.addfinalizer(lambda: torch.set_num_threads(threads))
    model = WarmingEDI()
    node_harness({'model': 'edi', 'inference_workers': 2, 'warm_up_size': '40x56'}, model=model)
    # the node's constructor waited for both (its workers' first deblurs are not on a frame)
    assert sorted(model.warmed) == [('deblur_worker_0', (40, 56)), ('deblur_worker_1', (40, 56))]
