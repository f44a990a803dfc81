"""deblur_node as its own process (the installed executable), fed by a publisher in this test: the
known answer of a checkpoint, the real recording test_events_2 (events only), a clean stop on
SIGTERM/SIGINT with no stale shared memory, also in the middle of an inference (that is, without
waiting for the windows queued behind it), and a clear non-zero exit when the model cannot be
loaded. How fast the node stops is a benchmark figure (bench/bench_node_overload.py), not a test's.
"""

from __future__ import annotations

import pathlib
import signal
import sys
import threading
import time

import numpy as np
import pytest
from fastdds_shm import left_behind, mapped_segments, segments_now

from deblursr_core.events import EVENT_DTYPE

pytestmark = pytest.mark.ros

NODE_EXE = pathlib.Path(sys.prefix) / 'lib' / 'deblursr_ros' / 'deblur_node'
W, H = 40, 32
MS = 1_000_000
TEST_EVENTS_2 = ('ros_event_camera_py', 'test_events_2')


def node_argv(**params: object) -> list[str]:
    argv = [str(NODE_EXE), '--ros-args']
    for name, value in params.items():
        argv += ['-p', f'{name}:={value}']
    return argv


class Peer:
    """A node in this process that talks to the child: publishers to its inputs, recorders of its
    outputs.
    """

    def __init__(self, context) -> None:
        import rclpy
        from diagnostic_msgs.msg import DiagnosticArray
        from event_camera_msgs.msg import EventPacket
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.qos import QoSProfile, ReliabilityPolicy
        from sensor_msgs.msg import Image

        self.node = rclpy.create_node('peer', context=context)
        reliable = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
        self.events_pub = self.node.create_publisher(EventPacket, '/deblur_node/events', reliable)
        self.image_pub = self.node.create_publisher(Image, '/deblur_node/image_raw', reliable)
        self.lock = threading.Lock()
        self.images: list = []
        self.diagnostics: list = []
        self.image_sub = self.node.create_subscription(
            Image, '/deblur_node/sharp/image_raw', self._image, reliable
        )
        self.node.create_subscription(DiagnosticArray, '/diagnostics', self._diag, 10)
        self.executor = SingleThreadedExecutor(context=context)
        self.executor.add_node(self.node)
        self.thread = threading.Thread(target=self.executor.spin, daemon=True)
        self.thread.start()

    def _image(self, msg) -> None:
        with self.lock:
            self.images.append(msg)

    def _diag(self, msg) -> None:
        with self.lock:
            self.diagnostics.append(msg)

    def wait_for(self, predicate, timeout_s: float, what: str, child=None) -> None:
        deadline = time.monotonic() + timeout_s
        while not predicate():
            if child is not None and child.poll() is not None:
                raise AssertionError(
                    f'the node exited ({child.returncode}) while waiting for {what}: '
                    f'{child.stdout.read()}'
                )
            if time.monotonic() > deadline:
                if child is not None:
                    child.send_signal(signal.SIGTERM)
                    child.wait(5)
                    what += ': node output:\n' + child.stdout.read()
                raise AssertionError(f'timed out after {timeout_s} s waiting for {what}')
            time.sleep(0.02)

    def matched(self) -> bool:
        """Both directions discovered: the node reads our topics, and its diagnostics reach us (a
        best-effort reader drops samples of writers it has not matched yet, so matching on our side
        alone is not enough).
        """
        with self.lock:
            heard = bool(self.diagnostics)
        return (
            heard
            and self.image_sub.get_publisher_count() > 0
            and all(p.get_subscription_count() > 0 for p in (self.events_pub, self.image_pub))
        )

    def diag_values(self) -> dict[str, str]:
        with self.lock:
            if not self.diagnostics:
                return {}
            last = self.diagnostics[-1]
        out = {kv.key: kv.value for s in last.status for kv in s.values}
        out['messages'] = ' | '.join(s.message for s in last.status)
        return out

    def messages_heard(self) -> str:
        """Every status message heard so far, joined: a diagnosis can pass before a wait for it."""
        with self.lock:
            return ' | '.join(s.message for m in self.diagnostics for s in m.status)

    def close(self) -> None:
        self.executor.shutdown(timeout_sec=2)
        self.node.destroy_node()


# Only a guard against a hang: a node that does not stop at all fails here, whatever the load.
STOP_GUARD_S = 60


def stop(child, sig: int) -> None:
    child.send_signal(sig)
    child.wait(STOP_GUARD_S)


def test_the_node_process_publishes_what_the_checkpoint_gives_and_stops_cleanly_on_sigterm(
    tmp_path,
    ros_context,
    processes,
) -> None:
    import torch
    from event_camera_msgs.msg import EventPacket
    from sensor_msgs.msg import Image

    from deblursr_core import Deblurrer, DeblurSRNet, ModelConfig, save_checkpoint
    from deblursr_ros.decoders.encode import encode_mono
    from deblursr_ros.ros_msgs import ns_to_time
    from deblursr_ros.window import exposure_window, render_timestamps

    torch.manual_seed(0)
    cfg = ModelConfig.preset('fast')
    checkpoint = save_checkpoint(tmp_path / 'tiny.pt', DeblurSRNet(cfg), cfg)
    peer = Peer(ros_context)
    before = segments_now()  # ours and anyone else's: not the child's
    child = processes.start(
        node_argv(
            model=checkpoint,
            frames_per_exposure=3,
            output_encoding='32FC1',
            num_threads=1,
            window_timeout_s=10.0,
        )
    )
    try:
        peer.wait_for(peer.matched, 30, 'the node to subscribe', child)
        time.sleep(0.3)
        rng = np.random.default_rng(0)
        pixels = rng.integers(0, 256, (H, W), dtype=np.uint8)
        stamp = 7_000 * MS
        events = np.empty(2000, EVENT_DTYPE)
        events['t'] = np.sort(rng.integers(stamp - 4 * MS, stamp + 4 * MS, 2000))
        events['x'], events['y'] = rng.integers(0, W, 2000), rng.integers(0, H, 2000)
        events['p'] = rng.choice(np.array([-1, 1], np.int8), 2000)
        image = Image(height=H, width=W, encoding='mono8', step=W)
        image.header.stamp, image.header.frame_id = ns_to_time(stamp), 'davis'
        image.data = pixels.tobytes()
        peer.image_pub.publish(image)
        for chunk in np.array_split(events, 2):
            packet = EventPacket(width=W, height=H, encoding='mono', time_base=int(chunk['t'][0]))
            packet.header.stamp = ns_to_time(int(chunk['t'][0]))
            packet.events = encode_mono(chunk, int(chunk['t'][0]))
            peer.events_pub.publish(packet)
        peer.wait_for(lambda: len(peer.images) == 3, 30, 'three sharp frames', child)
        own = mapped_segments(child.pid) - before

        t0, t1 = exposure_window(stamp, 5_000_000, 'mid')
        stamps = render_timestamps(t0, t1, 3)
        torch.set_num_threads(1)
        expected = Deblurrer.load(checkpoint).deblur(
            pixels / np.float32(255), events, exposure=(t0, t1), timestamps=stamps
        )
        with peer.lock:
            got = list(peer.images)
        assert [
            m.header.stamp.sec * 10**9 + m.header.stamp.nanosec for m in got
        ] == stamps.tolist()
        for msg, frame in zip(got, expected, strict=True):
            np.testing.assert_allclose(
                np.frombuffer(bytes(msg.data), '<f4').reshape(H, W), frame, atol=1e-6, rtol=0
            )
        assert child.poll() is None
        stop(child, signal.SIGTERM)
    finally:
        peer.close()
    assert child.returncode == 0, child.stdout.read()
    assert {s for s in own if 'port' not in s}, f'no shared-memory segment of its own: {own}'
    assert left_behind(own) == set()


def test_the_real_recording_without_frames_keeps_the_node_healthy_and_says_why_nothing_comes_out(
    real_data,
    ros_context,
    processes,
) -> None:
    from deblursr_ros.bagio import open_bag

    params_file = pathlib.Path(__file__).resolve().parents[2] / 'config' / 'deblur_node.yaml'
    argv = node_argv(model='edi', diagnostics_period_s=0.25, event_qos='reliable')
    child = processes.start(
        [*argv[:2], '--params-file', str(params_file), *argv[2:]]
    )  # -p wins over it
    peer = Peer(ros_context)
    try:
        from event_camera_msgs.msg import EventPacket
        from rclpy.qos import QoSProfile, ReliabilityPolicy

        raw_pub = peer.node.create_publisher(
            EventPacket,
            '/deblur_node/events',
            QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE),
        )
        peer.wait_for(
            lambda: raw_pub.get_subscription_count() > 0 and peer.matched(),
            30,
            'the node to subscribe',
            child,
        )
        time.sleep(0.3)
        with open_bag(real_data.joinpath(*TEST_EVENTS_2)) as bag:
            for _, _, _, raw in bag.messages():
                raw_pub.publish(bytes(raw))  # serialized CDR as recorded
                time.sleep(0.002)
        peer.wait_for(
            lambda: peer.diag_values().get('events_total') == '571266',
            20,
            'all 571,266 events decoded',
            child,
        )
        peer.wait_for(
            lambda: 'events without frames' in peer.messages_heard(),
            10,
            'the diagnosis',
            child,
        )
        values = peer.diag_values()
        assert values['windows_processed'] == '0' and values['sensor'] == '346x260'
        assert peer.images == [] and child.poll() is None
        stop(child, signal.SIGINT)
    finally:
        peer.close()
    output = child.stdout.read()
    assert child.returncode == 0, output
    assert '[events_without_frames]' in output


@pytest.mark.parametrize('problem', ['missing', 'corrupt'])
def test_a_model_that_cannot_be_loaded_stops_the_node_with_a_clear_message(
    problem,
    tmp_path,
    processes,
) -> None:
    path = tmp_path / 'model.pt'
    if problem == 'corrupt':
        path.write_bytes(b'not a checkpoint')
    child = processes.start(node_argv(model=path))
    child.wait(60)
    output = child.stdout.read()
    assert child.returncode == 2
    assert f"fatal: cannot load model '{path}' on device 'cpu'" in output
    assert (
        'no checkpoint at' if problem == 'missing' else 'is not a loadable checkpoint'
    ) in output


def test_an_out_of_range_parameter_stops_the_node_with_a_clear_message(processes) -> None:
    child = processes.start(node_argv(model='edi', scale=0))
    child.wait(60)
    output = child.stdout.read()
    assert child.returncode == 2 and 'fatal' in output and 'scale' in output


def test_a_scale_no_shipped_model_renders_is_logged_and_the_node_process_stays_up(
    ros_context, processes
) -> None:
    peer = Peer(ros_context)
    child = processes.start(node_argv(model='fast', scale=3, num_threads=1))
    try:
        peer.wait_for(peer.matched, 60, 'the node to start and publish diagnostics', child)
        assert child.poll() is None
        stop(child, signal.SIGTERM)
    finally:
        peer.close()
    output = child.stdout.read()
    assert child.returncode == 0, output
    assert (
        'parameter scale=3: InputError: no shipped model renders scale 3: the shipped ' in output
    )
    assert 'scales are 1, 2, 4' in output and 'every window will be skipped' in output


def test_a_parameter_without_its_p_flag_stops_the_node_with_a_clear_message(processes) -> None:
    child = processes.start([str(NODE_EXE), '--ros-args', 'executor:=single'])
    child.wait(60)
    output = child.stdout.read()
    assert child.returncode == 2, output
    assert "fatal: unknown ROS arguments ['executor:=single']" in output
    assert '-p name:=value' in output and 'Traceback' not in output


def test_sigterm_during_inference_stops_the_node_without_draining_its_queue(
    ros_context, processes
) -> None:
    from event_camera_msgs.msg import EventPacket
    from sensor_msgs.msg import Image

    from deblursr_ros.decoders.encode import encode_mono
    from deblursr_ros.ros_msgs import ns_to_time

    # WINDOWS frames are queued at once (the queue holds them all); each is an EDI deblur of
    # 346 x 260 x FRAMES sharp frames. The signal goes out as soon as the first window's frames
    # have come: the worker is then inside the second inference, with the rest queued. A node
    # that waited for its work would publish all WINDOWS x FRAMES frames; these are counts, so a
    # fast or a loaded machine only changes how long the test takes.
    width, height, n, windows, frames = 346, 260, 20_000, 6, 100
    child = processes.start(
        node_argv(
            model='edi',
            event_clock='sensor',  # the packet below carries no header stamp, only event times
            frames_per_exposure=frames,
            max_queued_windows=windows,
            max_pending_frames=windows,
            window_timeout_s=60.0,
            diagnostics_period_s=0.1,
        )
    )
    peer = Peer(ros_context)
    try:
        peer.wait_for(peer.matched, 30, 'the node to subscribe', child)
        time.sleep(0.3)
        rng = np.random.default_rng(0)
        period = 10 * MS  # exposures of 5 ms (the node's default), 10 ms apart
        first = 9_000 * MS
        stamps = first + period * np.arange(windows)
        events = np.empty(n, EVENT_DTYPE)
        events['t'] = np.sort(rng.integers(first - 4 * MS, stamps[-1] + 6 * MS, n))
        events['x'], events['y'] = rng.integers(0, width, n), rng.integers(0, height, n)
        events['p'] = 1
        for stamp in stamps:
            image = Image(height=height, width=width, encoding='mono8', step=width)
            image.header.stamp = ns_to_time(int(stamp))
            image.data = rng.integers(0, 256, (height, width), dtype=np.uint8).tobytes()
            peer.image_pub.publish(image)
        peer.wait_for(
            # received, not accepted: frames are placed in the event clock once events arrive
            lambda: peer.diag_values().get('frames_received') == str(windows),
            30,
            'every frame',
            child,
        )
        packet = EventPacket(
            width=width, height=height, encoding='mono', time_base=int(events['t'][0])
        )
        packet.events = encode_mono(events, int(events['t'][0]))
        peer.events_pub.publish(packet)  # its last event closes every window
        peer.wait_for(lambda: len(peer.images) >= frames, 120, 'the first window', child)
        stop(child, signal.SIGTERM)
    finally:
        peer.close()
    assert child.returncode == 0, child.stdout.read()
    with peer.lock:
        published = len(peer.images)
    assert frames <= published < windows * frames, published
