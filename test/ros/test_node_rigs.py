"""deblur_node on real rigs, as processes: a hybrid rig (an events-only camera in sensor time
beside a frame camera of another resolution in ROS time) replayed through the node comes back
sharp; the real Prophesee evt3 recording with ROS-time frames of another camera gives frames at
that camera's size; a looped 0.15 s bag gives the same frames every loop; parameter traps stop the
node with the fix; no input is a warning; a best-effort camera into a reliable subscription is
named."""

from __future__ import annotations

import pathlib
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip('rclpy')
pytest.importorskip('event_camera_msgs.msg')

from deblursr_core.metrics import psnr
from deblursr_ros.bagio import BagWriter, open_bag
from deblursr_ros.images import image_to_luminance, luminance_to_fields
from deblursr_ros.tools.demo import (
    SHARP_TOPIC,
    ChildProcess,
    Recorder,
    executable,
    node_command,
    run_pipeline,
)
from deblursr_ros.tools.synth_hybrid_to_bag import FRAME_ID, HybridConfig

pytestmark = pytest.mark.ros

REPO = Path(__file__).resolve().parents[2]
HYBRID = REPO / 'bags' / 'hybrid'
NODE_EXE = pathlib.Path(sys.prefix) / 'lib' / 'deblursr_ros' / 'deblur_node'
N = 14


def _stamp(msg) -> int:
    return msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec


def _homography_param(values) -> str:
    return 'event_to_frame_homography:=[' + ', '.join(repr(float(v)) for v in values) + ']'


def _images(raw: list[bytes]) -> list:
    from rclpy.serialization import deserialize_message
    from sensor_msgs.msg import Image

    return [deserialize_message(r, Image) for r in raw]


def test_a_hybrid_rig_replayed_through_the_node_comes_back_sharp(ros_env, tmp_path) -> None:
    """Events in sensor time at 144x112 with trigger edges, frames in ROS time at 160x120: the
    exposure from the triggers, the events mapped by the homography, the clock chosen by auto."""
    homography = HybridConfig().homography()
    recorded = run_pipeline(
        HYBRID,
        tmp_path,
        model='fast',
        frames_per_exposure=N,
        node_parameters=['exposure_source:=trigger', _homography_param(homography)],
        step_timeout_s=60.0,
    )
    sharp = _images(recorded)
    with open_bag(HYBRID) as bag:
        source = [(t, bag.deserialize(raw, m)) for t, m, _r, raw in bag.messages()]
    frames = [m for t, m in source if t == '/frame_camera/image_raw']
    truth = {
        _stamp(m): image_to_luminance(m)
        for t, m in source
        if t == '/frame_camera/ground_truth/image_raw'
    }
    assert len(sharp) == N * len(frames)
    assert {(m.width, m.height, m.header.frame_id) for m in sharp} == {(160, 120, FRAME_ID)}
    truth_stamps = np.array(sorted(truth))
    sharp_db, blurry_db = [], []
    for k, msg in enumerate(sorted(sharp, key=_stamp)):
        # the clock offset is estimated: the stamps are within a fraction of a millisecond
        nearest = int(truth_stamps[np.argmin(np.abs(truth_stamps - _stamp(msg)))])
        assert abs(nearest - _stamp(msg)) < 500_000
        sharp_db.append(psnr(image_to_luminance(msg), truth[nearest]))
        blurry_db.append(psnr(image_to_luminance(frames[k // N]), truth[nearest]))
    assert np.mean(sharp_db) > np.mean(blurry_db) + 3.0, (np.mean(sharp_db), np.mean(blurry_db))


def _texture(frame_size: tuple[int, int]) -> np.ndarray:
    """The other camera's frame: a blocky grey texture (unrelated to the events)."""
    width, height = frame_size
    rng = np.random.default_rng(0)
    pixels = (0.3 + 0.4 * rng.random((height // 8, width // 8))).astype(np.float32)
    return np.kron(pixels, np.ones((8, 8), np.float32))


def _hidden_rig_bag(real_evt3: Path, out: Path, frame_size=(320, 240)) -> tuple[list, int]:
    """The real evt3 recording's packets as recorded, plus frames of another camera: frame_size,
    stamped mid-exposure in ROS time (the packets' header clock), every 200 ms of sensor time."""
    from deblursr_ros.decoders import EventDecoder

    decoder = EventDecoder()
    packets, delays, times = [], [], []
    with open_bag(real_evt3) as bag:
        for topic, msgtype, t_ns, raw in bag.messages():
            msg = bag.deserialize(raw, msgtype)
            events = decoder.decode(msg)
            if len(events):
                delays.append(_stamp(msg) - int(events['t'][0]))
                times += [int(events['t'][0]), int(events['t'][-1])]
            packets.append((topic, msgtype, t_ns, bytes(raw)))
    first_t, last_t = min(times), max(times)
    offset = int(np.median(delays))  # the frame camera's host clock: latency included
    image = _texture(frame_size)
    stamps = [t + offset for t in range(first_t + 50_000_000, last_t - 50_000_000, 200_000_000)]
    with BagWriter(out) as writer:
        records = [(t, 'frame', s) for s in stamps for t in [s + 10_000_000]]
        records += [
            (t_ns, 'packet', (topic, msgtype, raw)) for topic, msgtype, t_ns, raw in packets
        ]
        for t_ns, kind, item in sorted(records, key=lambda r: r[0]):
            if kind == 'packet':
                writer.write(item[0], item[1], t_ns, item[2])
            else:
                fields = luminance_to_fields(image, 'mono8')
                message = writer.image(item, 'other_camera', fields)
                writer.write('/other_camera/image_raw', 'sensor_msgs/msg/Image', t_ns, message)
    return stamps, offset


def test_real_prophesee_events_with_ros_time_frames_of_another_camera_give_its_frames(
    real_data, ros_env, tmp_path
) -> None:
    """metavision_driver's clocks (sensor-time events, ROS-time header stamps), a frame camera
    at 320x240 stamping in ROS time, the events mapped by a homography that crops: default
    parameters plus event_to_frame_homography."""
    bag = tmp_path / 'rig'
    stamps, _offset = _hidden_rig_bag(
        real_data / 'ros_event_camera_py' / 'test_events_1', bag, (320, 240)
    )
    crop = (0.6, 0.0, -32.0, 0.0, 0.6, -24.0, 0.0, 0.0, 1.0)  # 640x480 -> 320x240, cropped
    recorded = run_pipeline(
        bag,
        tmp_path,
        model='fast',
        frames_per_exposure=N,
        # a calibrated threshold: the frame is a texture the events do not fit, so the automatic
        # estimate has nothing to go by
        node_parameters=[_homography_param(crop), 'contrast_threshold:=0.25'],
        step_timeout_s=30.0,
    )
    sharp = _images(recorded)
    assert len(sharp) == N * len(stamps)
    assert {(m.width, m.height, m.header.frame_id) for m in sharp} == {(320, 240, 'other_camera')}
    by_frame = {}
    for msg in sharp:
        nearest = min(stamps, key=lambda s: abs(s - _stamp(msg)))
        assert abs(_stamp(msg) - nearest) <= 2_500_000  # inside its 5 ms exposure, ROS time
        by_frame.setdefault(nearest, []).append(image_to_luminance(msg))
    # the real events moved the sharp frames. The model gives the frame alone (no events) some
    # change across the exposure of its own (3-5 % of full scale here), so the test is that the
    # node's frames depart from that rendering, not that they change at all; without events the
    # departure is the mono8 rounding (at most 2/255), with them 0.017-0.053 (a few events per
    # pixel in 5 ms).
    from deblursr_core import EVENT_DTYPE, Deblurrer

    alone = Deblurrer.load('fast').deblur(
        _texture((320, 240)),
        np.empty(0, EVENT_DTYPE),
        (0, 5_000_000),
        np.linspace(0, 5_000_000, N).astype(np.int64),
        contrast_threshold=0.25,
    )
    change_alone = alone[-1] - alone[0]
    departures = [np.abs((f[-1] - f[0]) - change_alone).max() for f in by_frame.values()]
    assert min(departures) > 0.01, departures
    log = (tmp_path / 'logs' / 'deblur_node.log').read_text()
    assert 'clock_mismatch' not in log and 'frame_size_mismatch' not in log


def test_a_short_bag_looped_gives_the_same_frames_every_loop(ros_env, tmp_path) -> None:
    """bags/synthetic spans 0.15 s (6 frames 25 ms apart), far less than time_jump_s (1 s): each
    loop steps back in time by that much, and must start the node afresh."""
    bag, frames, count, loops = REPO / 'bags' / 'synthetic', 6, 3, 3
    with Recorder([SHARP_TOPIC]) as recorder:
        # the shipped fast model: a few ms per window here (EDI's search for c takes far longer)
        command = node_command('fast', count, extra_parameters=['exposure_us:=20000'])
        with ChildProcess(command, tmp_path / 'node.log') as node:
            assert recorder.wait_for_publishers(60), node.output()
            replay = [
                *executable('bag_replay', 'deblursr_ros.tools.bag_replay'),
                str(bag),
                '--loop',
                '--step',
                '--step-count',
                str(count),
                '--step-timeout',
                '10',
                '--step-answer-topic',
                SHARP_TOPIC,
                '--wait-for-subscribers',
                '30',
                '--topics',
                '/event_camera/events',
                '/event_camera/image_raw',
                '--remap',
                '/event_camera/events:=/deblur_node/events',
                '--remap',
                '/event_camera/image_raw:=/deblur_node/image_raw',
            ]
            with ChildProcess(replay, tmp_path / 'replay.log') as player:
                wanted = loops * frames * count
                deadline = time.monotonic() + 120
                while recorder.count(SHARP_TOPIC) < wanted and time.monotonic() < deadline:
                    assert player.poll() is None, player.output()
                    time.sleep(0.1)
            output = node.output()
        sharp = _images(recorder.messages[SHARP_TOPIC][:wanted])
    assert len(sharp) == wanted, output
    per_loop = frames * count
    first = sharp[:per_loop]
    assert len({_stamp(m) for m in first}) == per_loop  # every frame of the loop, once
    for k in range(1, loops):
        again = sharp[k * per_loop : (k + 1) * per_loop]
        assert [_stamp(m) for m in again] == [_stamp(m) for m in first]
        assert all(bytes(a.data) == bytes(b.data) for a, b in zip(again, first, strict=True))
    assert '[time_jump_backward]' in output


def _run_briefly(argv: list[str], timeout_s: float = 60) -> subprocess.CompletedProcess[str]:
    return subprocess.run(argv, capture_output=True, text=True, timeout=timeout_s, check=False)


def test_a_misspelled_parameter_stops_the_node_naming_the_closest_one(ros_env) -> None:
    result = _run_briefly(
        [str(NODE_EXE), '--ros-args', '-p', 'modle:=default', '-p', 'output_rate_hz:=500']
    )
    output = result.stdout + result.stderr
    assert result.returncode == 2, output
    assert "unknown parameter 'modle' (did you mean 'model'?)" in output
    assert 'expecting type' not in output and 'Traceback' not in output


def test_integers_for_doubles_start_the_node_and_no_input_warns_without_nan(
    ros_context, processes
) -> None:
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import Image

    child = processes.start(
        [
            str(NODE_EXE),
            '--ros-args',
            '-p',
            'model:=edi',
            '-p',
            'output_rate_hz:=500',
            '-p',
            'window_timeout_s:=2',
            '-p',
            'diagnostics_period_s:=0.25',
            '-p',
            'event_to_frame_homography:=[1, 0, 0, 0, 1, 0, 0, 0, 1]',
        ]
    )
    node = rclpy.create_node('diag_listener', context=ros_context)
    received: list = []
    node.create_subscription(DiagnosticArray, '/diagnostics', received.append, 10)
    # a camera publishing best effort: a reliable subscription (the default) never matches it
    node.create_publisher(
        Image,
        '/deblur_node/image_raw',
        QoSProfile(depth=5, reliability=ReliabilityPolicy.BEST_EFFORT),
    )
    executor = SingleThreadedExecutor(context=ros_context)
    executor.add_node(node)
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and not any(
            s.name == 'deblur_node: input' and 'no input' in s.message
            for m in received
            for s in m.status
        ):
            assert child.poll() is None, child.stdout.read()
            executor.spin_once(timeout_sec=0.1)
        last = received[-1]
    finally:
        executor.shutdown()
        node.destroy_node()
    status = {s.name: s for s in last.status}
    assert status['deblur_node: input'].level == DiagnosticStatus.WARN
    values = {kv.key: kv.value for s in last.status for kv in s.values}
    assert not any('nan' in v.lower() for v in values.values()), values
    assert values['latency_p50_ms'] == 'n/a'
    child.terminate()
    output = child.communicate(timeout=10)[0]
    assert '500.0 Hz grid' in output
    assert '[incompatible_qos]' in output and 'set image_qos:=best_effort' in output
