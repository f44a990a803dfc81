"""The node's input side without ROS: frames of another clock placed by the estimated offset and
their outputs stamped back in it, frames held until the clock or their trigger pulse is known,
restarts on sequence numbers going back, a clock mismatch named with its gap and a hint, lost
frames counted from stamp gaps, and the homography applied to the window's events."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from deblursr_core.events import EVENT_DTYPE
from deblursr_ros.decoders import TRIGGER_DTYPE
from deblursr_ros.decoders.encode import encode_evt3, encode_mono
from deblursr_ros.params import NodeParams
from deblursr_ros.pipeline import FrameGaps, InputPipeline
from deblursr_ros.window import render_timestamps

S, MS = 1_000_000_000, 1_000_000
W, H = 16, 12
OFFSET = 1_700_000_000 * S  # ROS time - sensor time
SENSOR_T0 = 3 * S


def stamp(t_ns: int) -> SimpleNamespace:
    return SimpleNamespace(stamp=SimpleNamespace(sec=t_ns // S, nanosec=t_ns % S), frame_id='')


def packet(events, stamp_ns: int, seq: int, encoding: str = 'mono', triggers=None):
    if encoding == 'evt3':
        data, base = encode_evt3(events, triggers), 0
    else:
        base = int(events['t'][0])
        data = encode_mono(events, base)
    return SimpleNamespace(
        header=stamp(stamp_ns),
        height=H,
        width=W,
        seq=seq,
        time_base=base,
        encoding=encoding,
        is_bigendian=False,
        events=data,
    )


def events_between(t0: int, t1: int, n: int = 200, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    ev = np.empty(n, EVENT_DTYPE)
    ev['t'] = np.sort(rng.integers(t0 // 1000, t1 // 1000, n)) * 1000
    ev['x'], ev['y'] = rng.integers(0, W, n), rng.integers(0, H, n)
    ev['p'] = rng.choice(np.array([-1, 1], np.int8), n)
    return ev


def feed_metavision_like(pipe: InputPipeline, until_ns: int, start_ns: int = SENSOR_T0 - 10 * MS):
    """1 ms evt3-free mono packets in sensor time, header stamps in ROS time (+0.3 ms)."""
    reports = []
    for k, t in enumerate(range(start_ns, until_ns, MS)):
        ev = events_between(t, t + MS, 20, seed=k)
        reports += pipe.on_events(packet(ev, int(ev['t'][0]) + OFFSET + 300_000, k), 0.0)
    return reports


def test_frames_in_the_header_clock_get_the_sensor_time_window_and_header_clock_outputs() -> None:
    pipe = InputPipeline(NodeParams(exposure_us=5000, frames_per_exposure=3))
    feed_metavision_like(pipe, SENSOR_T0 + 20 * MS)
    assert pipe.clock.chosen == 'header' and pipe.clock.offset_ns == OFFSET + 300_000
    frame_stamp = SENSOR_T0 + 10 * MS + OFFSET + 300_000  # mid-exposure, ROS time
    pipe.on_frame(np.zeros((H, W), np.float32), frame_stamp, 'cam', 0.0)
    (window,), reports = pipe.poll(0.0)
    assert reports == []
    assert (window.frame.t0_ns, window.frame.t1_ns) == (
        SENSOR_T0 + 7_500_000,
        SENSOR_T0 + 12_500_000,
    )
    np.testing.assert_array_equal(
        window.output_stamps_ns,
        render_timestamps(frame_stamp - 2_500_000, frame_stamp + 2_500_000, 3),
    )


def test_a_frame_before_the_first_event_packet_waits_for_the_clock() -> None:
    pipe = InputPipeline(NodeParams(exposure_us=5000))
    frame_stamp = SENSOR_T0 + 10 * MS + OFFSET + 300_000
    assert pipe.on_frame(np.zeros((H, W), np.float32), frame_stamp, 'cam', 0.0) == []
    assert pipe.waiting_frames == 1 and len(pipe.windower.pending) == 0
    feed_metavision_like(pipe, SENSOR_T0 + 20 * MS)
    (window,), _ = pipe.poll(0.0)
    assert window.frame.t0_ns == SENSOR_T0 + 7_500_000


def test_a_frame_waiting_for_a_clock_that_never_comes_is_dropped_after_the_timeout() -> None:
    pipe = InputPipeline(NodeParams(window_timeout_s=0.5))
    pipe.on_frame(np.zeros((H, W), np.float32), OFFSET, 'cam', 0.0)
    _, reports = pipe.poll(1.0)
    assert [r.kind for r in reports] == ['no_events'] and pipe.dropped['no_events'] == 1
    assert 'no event packet arrived' in reports[0].message


def test_sensor_clock_against_ros_time_frames_is_a_clock_mismatch_with_a_hint() -> None:
    pipe = InputPipeline(NodeParams(event_clock='sensor'))
    feed_metavision_like(pipe, SENSOR_T0 + 20 * MS)
    reports = pipe.on_frame(np.zeros((H, W), np.float32), OFFSET + SENSOR_T0, 'cam', 0.0)
    [report] = [r for r in reports if r.kind == 'clock_mismatch']
    assert report.message.startswith('frames are 1.7e+09 s ahead of the events')
    assert 'event_clock=sensor: set event_clock:=header' in report.message


def test_trigger_edges_give_each_frame_its_exposure_in_the_event_clock() -> None:
    pipe = InputPipeline(NodeParams(exposure_source='trigger', frames_per_exposure=2))
    pulses = np.zeros(6, TRIGGER_DTYPE)
    pulses['t'] = [SENSOR_T0 + k * 25 * MS + d for k in range(3) for d in (0, 18 * MS)]
    pulses['edge'] = [1, 0] * 3
    seq = 0
    for t in range(SENSOR_T0 - 5 * MS, SENSOR_T0 + 80 * MS, 5 * MS):
        ev = events_between(t, t + 5 * MS, 50, seed=seq)
        tr = pulses[(pulses['t'] >= t) & (pulses['t'] < t + 5 * MS)]
        pipe.on_events(packet(ev, t + OFFSET + 200_000, seq, 'evt3', tr), 0.0)
        seq += 1
    # the frame camera stamps mid-exposure in ROS time, 1 ms off
    pipe.on_frame(np.zeros((H, W), np.float32), SENSOR_T0 + 25 * MS + 10 * MS + OFFSET, 'cam', 0.0)
    windows, reports = pipe.poll(0.0)
    assert reports == [] and len(windows) == 1
    assert (windows[0].frame.t0_ns, windows[0].frame.t1_ns) == (
        SENSOR_T0 + 25 * MS,
        SENSOR_T0 + 43 * MS,
    )
    assert pipe.exposure_us() == 'trigger'


def test_a_frame_without_a_trigger_pulse_is_dropped_with_the_reason() -> None:
    pipe = InputPipeline(NodeParams(exposure_source='trigger', window_timeout_s=0.5))
    feed_metavision_like(pipe, SENSOR_T0 + 20 * MS)
    pipe.on_frame(np.zeros((H, W), np.float32), SENSOR_T0 + OFFSET, 'cam', 0.0)
    _, reports = pipe.poll(1.0)
    [report] = reports
    assert (
        report.kind == 'trigger_missing'
        and 'no trigger edge on any channel arrived' in report.message
    )


def test_a_sequence_number_going_back_restarts_the_stream_however_short_the_loop() -> None:
    pipe = InputPipeline(NodeParams())
    first = events_between(SENSOR_T0, SENSOR_T0 + MS)
    second = events_between(SENSOR_T0 + MS, SENSOR_T0 + 2 * MS, seed=1)
    pipe.on_events(packet(first, SENSOR_T0, 7), 0.0)
    pipe.on_events(packet(second, SENSOR_T0 + MS, 8), 0.0)
    reports = pipe.on_events(packet(first, SENSOR_T0, 7), 0.0)  # the 2 ms bag again
    assert [r.kind for r in reports] == ['decoder_reset', 'time_jump_backward']
    assert 'sequence number went back from 8 to 7' in reports[0].message
    assert len(pipe.windower.buffer) == len(first) and pipe.faults['lost_packets'] == 0


def test_frames_lost_before_the_node_are_counted_from_the_stamp_gaps() -> None:
    gaps = FrameGaps()
    stamps = [k * 50 * MS for k in range(10)] + [12 * 50 * MS, 13 * 50 * MS]
    assert [gaps.add(t) for t in stamps] == [0] * 10 + [2, 0]
    pipe = InputPipeline(NodeParams(event_clock='sensor'))
    reports = [r for t in stamps for r in pipe.on_frame(np.zeros((H, W), np.float32), t, '', 0.0)]
    assert pipe.frames_lost == 2 and 'lost_frames' in [r.kind for r in reports]


def test_prepare_maps_the_window_events_into_the_frame_grid_and_counts_the_rest() -> None:
    pipe = InputPipeline(
        NodeParams(
            event_clock='sensor', event_to_frame_homography=[2, 0, -7.5, 0, 2, 0.5, 0, 0, 1]
        )
    )
    ev = events_between(SENSOR_T0, SENSOR_T0 + 10 * MS, 400)
    pipe.on_events(packet(ev, SENSOR_T0, 0), 0.0)
    pipe.on_frame(np.zeros((2 * H, W), np.float32), SENSOR_T0 + 4 * MS, 'frame_camera', 0.0)
    (window,), reports = pipe.poll(0.0)
    assert reports == []  # no size check: the grids differ by design
    mapped = pipe.prepare(window)
    inside = (window.events['x'] >= 4) & (window.events['x'] < 12)  # 2 x - 7.5 in [0, 16)
    assert len(mapped) == 4 * inside.sum() and pipe.events_outside_frame == (~inside).sum()
    assert mapped['x'].max() < W and mapped['y'].max() < 2 * H


def test_without_a_homography_a_frame_of_another_size_is_dropped_with_the_hint() -> None:
    pipe = InputPipeline(NodeParams(event_clock='sensor'))
    pipe.on_events(packet(events_between(SENSOR_T0, SENSOR_T0 + 10 * MS), SENSOR_T0, 0), 0.0)
    pipe.on_frame(np.zeros((H + 1, W), np.float32), SENSOR_T0 + 4 * MS, '', 0.0)
    windows, [report] = pipe.poll(0.0)
    assert windows == [] and report.kind == 'frame_size_mismatch'
    assert 'set event_to_frame_homography' in report.message


@pytest.mark.parametrize('value', [0, -5])
def test_a_bad_exposure_value_is_ignored(value: int) -> None:
    pipe = InputPipeline(NodeParams())
    assert [r.kind for r in pipe.on_exposure(value)] == ['bad_exposure']
    assert pipe.exposure_topic_us is None


# -- windows without events ------------------------------------------------------------------------
def _quiet_window(image: np.ndarray, count: int = 3):
    from deblursr_ros.window import PendingFrame, Window

    frame = PendingFrame(image, 0, 2_000_000, 1_000_000, 'cam', 0.0)
    stamps = render_timestamps(0, 2_000_000, count)
    return Window(frame, np.empty(0, EVENT_DTYPE), stamps, False, 0.0)


def test_a_window_without_events_gets_the_frame_at_every_instant_without_the_model() -> None:
    from deblursr_core import EDI
    from deblursr_ros.pipeline import deblur_window

    class Refuses(EDI):
        def deblur(self, *args, **kwargs):  # the static path must not run the model
            raise AssertionError('the model ran on a window without events')

    image = np.random.default_rng(0).uniform(0.1, 0.9, (12, 16)).astype(np.float32)
    window = _quiet_window(image)
    frames, static = deblur_window(Refuses(), window, window.events, 1)
    assert static and frames.shape == (3, 12, 16)
    np.testing.assert_array_equal(frames, np.repeat(image[None], 3, axis=0))
    # Above scale 1: what EDI itself gives for an exposure without events (bicubic).
    up, _ = deblur_window(Refuses(), window, window.events, 2)
    expected = EDI().deblur(image, window.events, (0, 2_000_000), window.timestamps_ns, scale=2)
    np.testing.assert_allclose(up, expected, atol=1e-6)


def test_a_static_window_is_filtered_as_the_models_other_windows_and_keeps_its_scale_errors() -> (
    None
):
    from deblursr_core import Deblurrer
    from deblursr_core.errors import InputError
    from deblursr_core.frame_noise import denoise_frame
    from deblursr_ros.pipeline import static_frames

    model = Deblurrer.load('fast', frame_noise=0.02)
    rng = np.random.default_rng(1)
    image = np.clip(0.5 + rng.normal(0.0, 0.02, (24, 32)), 0, 1).astype(np.float32)
    frames = static_frames(model, image, 2, 1)
    np.testing.assert_array_equal(frames[0], denoise_frame(image, 0.02))
    assert not np.array_equal(frames[0], image)
    with pytest.raises(InputError, match='scale'):
        static_frames(model, image, 2, 3)  # no shipped model renders x3: the same error
