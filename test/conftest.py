"""Fixtures shared by the whole suite: the Hypothesis profile, DDS kept on this machine with a
per-test domain, a private rclpy Context per test, child processes that are always stopped, and the
folder of the real recordings.
"""

from __future__ import annotations

import os
import pathlib
import random
import signal
import subprocess
import sys
from collections.abc import Iterator
from typing import Any

import pytest
from hypothesis import HealthCheck, settings

# No per-example deadline: the first example of a property compiles numba kernels (about a second
# on a cold cache), and a loaded machine stretches every example; a test's wall time is not what
# these properties check. Tests that set their own settings() keep theirs.
settings.register_profile(
    'deblursr', deadline=None, suppress_health_check=[HealthCheck.too_slow], print_blob=True
)
settings.load_profile(os.environ.get('HYPOTHESIS_PROFILE', 'deblursr'))

REPO = pathlib.Path(__file__).resolve().parents[1]
VENV = pathlib.Path(sys.prefix)


@pytest.fixture
def real_data() -> pathlib.Path:
    """The real recordings' folder (recordings.py: DEBLURSR_REAL_DATA); skips where it is
    missing, saying how to set the variable."""
    from recordings import REAL_DATA, skip_reason

    if not REAL_DATA.is_dir():
        pytest.skip(skip_reason(REAL_DATA))
    return REAL_DATA


@pytest.fixture
def ros_env(monkeypatch: pytest.MonkeyPatch) -> dict[str, str]:
    """Discovery on loopback and a fresh random ROS_DOMAIN_ID for this test; returns the
    environment to give child processes. Nothing leaves the machine, and parallel runs do not
    cross-talk.
    """
    monkeypatch.setenv('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    monkeypatch.delenv('ROS_LOCALHOST_ONLY', raising=False)
    monkeypatch.setenv('ROS_DOMAIN_ID', str(random.randint(1, 100)))
    monkeypatch.setenv(
        'AMENT_PREFIX_PATH', str(VENV) + os.pathsep + os.environ.get('AMENT_PREFIX_PATH', '')
    )
    monkeypatch.setenv('PYTHONUNBUFFERED', '1')
    return dict(os.environ)


@pytest.fixture
def ros_context(ros_env: dict[str, str]) -> Iterator[Any]:
    """A private, initialized rclpy Context (nodes and executors must be given ``context=``)."""
    rclpy = pytest.importorskip('rclpy')
    from rclpy.signals import SignalHandlerOptions

    context = rclpy.context.Context()
    rclpy.init(context=context, signal_handler_options=SignalHandlerOptions.NO)
    try:
        yield context
    finally:
        rclpy.try_shutdown(context=context)


class Processes:
    """Starts child processes and guarantees they are gone at teardown: SIGTERM, wait, then SIGKILL
    (and then Fast DDS's shared-memory segments that a killed process left are cleaned).
    """

    def __init__(self, env: dict[str, str]) -> None:
        self.env = env
        self.children: list[subprocess.Popen[str]] = []

    def start(self, argv: list[str], **kwargs: Any) -> subprocess.Popen[str]:
        kwargs.setdefault('stdout', subprocess.PIPE)
        kwargs.setdefault('stderr', subprocess.STDOUT)
        child = subprocess.Popen(argv, env=self.env, text=True, **kwargs)
        self.children.append(child)
        return child

    def stop_all(self, timeout_s: float = 5.0) -> None:
        killed = False
        for child in self.children:
            if child.poll() is None:
                child.send_signal(signal.SIGTERM)
        for child in self.children:
            try:
                child.wait(timeout_s)
            except subprocess.TimeoutExpired:
                child.kill()
                child.wait()
                killed = True
        if killed and (VENV / 'bin' / 'fastdds').exists():
            subprocess.run(
                [str(VENV / 'bin' / 'fastdds'), 'shm', 'clean'],
                env=self.env,
                capture_output=True,
                timeout=30,
                check=False,
            )


@pytest.fixture
def processes(ros_env: dict[str, str]) -> Iterator[Processes]:
    procs = Processes(ros_env)
    try:
        yield procs
    finally:
        procs.stop_all()


class NodeHarness:
    """A deblur_node (in this process, in ``context``) plus a peer node that feeds it and records
    what it publishes; both spun by a MultiThreadedExecutor in a daemon thread.
    """

    def __init__(self, context: Any, params: dict[str, Any], model: Any = None) -> None:
        import threading

        import rclpy
        from diagnostic_msgs.msg import DiagnosticArray
        from event_camera_msgs.msg import EventPacket
        from rclpy.executors import MultiThreadedExecutor
        from rclpy.parameter import Parameter
        from rclpy.qos import QoSProfile, ReliabilityPolicy
        from sensor_msgs.msg import CameraInfo, Image
        from std_msgs.msg import Int32

        from deblursr_ros.node import DeblurNode

        self.node = DeblurNode(
            model=model,
            context=context,
            parameter_overrides=[Parameter(k, value=v) for k, v in params.items()],
        )
        self.peer = rclpy.create_node('harness', context=context)
        reliable = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
        if params.get('event_msg_type') == 'dvs':
            from dvs_msgs.msg import EventArray as EventMsg
        elif params.get('event_msg_type') == 'event_array':
            from event_array_msgs.msg import EventArray as EventMsg
        else:
            EventMsg = EventPacket
        self.event_class = EventMsg
        self.events_pub = self.peer.create_publisher(EventMsg, '/deblur_node/events', reliable)
        self.image_pub = self.peer.create_publisher(Image, '/deblur_node/image_raw', reliable)
        self.info_pub = self.peer.create_publisher(
            CameraInfo, '/deblur_node/camera_info', reliable
        )
        self.exposure_pub = self.peer.create_publisher(Int32, '/deblur_node/exposure', 10)
        self.lock = threading.Lock()
        self.images: list[Any] = []
        self.infos: list[Any] = []
        self.diagnostics: list[Any] = []
        self.peer.create_subscription(
            Image, '/deblur_node/sharp/image_raw', lambda m: self._keep(self.images, m), reliable
        )
        self.peer.create_subscription(
            CameraInfo,
            '/deblur_node/sharp/camera_info',
            lambda m: self._keep(self.infos, m),
            reliable,
        )
        self.peer.create_subscription(
            DiagnosticArray, '/diagnostics', lambda m: self._keep(self.diagnostics, m), 10
        )
        self.executor = MultiThreadedExecutor(num_threads=3, context=context)
        self.executor.add_node(self.node)
        self.executor.add_node(self.peer)
        self.thread = threading.Thread(target=self.executor.spin, daemon=True)
        self.thread.start()
        self.wait_for(
            lambda: all(
                p.get_subscription_count() > 0
                for p in (self.events_pub, self.image_pub, self.info_pub, self.exposure_pub)
            ),
            10,
            'discovery',
        )

    def _keep(self, where: list[Any], msg: Any) -> None:
        with self.lock:
            where.append(msg)

    @staticmethod
    def wait_for(predicate: Any, timeout_s: float, what: str = 'condition') -> None:
        import time

        deadline = time.monotonic() + timeout_s
        while not predicate():
            if time.monotonic() > deadline:
                raise AssertionError(f'timed out after {timeout_s} s waiting for {what}')
            time.sleep(0.01)

    def publish_events(
        self,
        events: Any,
        *,
        width: int,
        height: int,
        encoding: str = 'mono',
        data: bytes | None = None,
        stamp_ns: int | None = None,
    ) -> None:
        from deblursr_ros.decoders.encode import encode_mono
        from deblursr_ros.ros_msgs import ns_to_time

        time_base = int(events['t'][0]) if len(events) else 0
        msg = self.event_class(width=width, height=height, encoding=encoding, time_base=time_base)
        msg.header.stamp = ns_to_time(time_base if stamp_ns is None else stamp_ns)
        msg.events = encode_mono(events, time_base) if data is None else data
        self.events_pub.publish(msg)

    def publish_serialized(self, raw: bytes) -> None:
        """Bytes on ~/events as they are: what a driver's message looks like on the wire."""
        self.events_pub.publish(raw)

    def publish_frame(
        self,
        pixels: Any,
        stamp_ns: int,
        *,
        encoding: str = 'mono8',
        frame_id: str = 'davis',
        data: bytes | None = None,
    ) -> None:
        from sensor_msgs.msg import Image

        from deblursr_ros.ros_msgs import ns_to_time

        height, width = pixels.shape[:2]
        msg = Image(
            height=height,
            width=width,
            encoding=encoding,
            is_bigendian=0,
            step=pixels.nbytes // height,
        )
        msg.header.stamp = ns_to_time(stamp_ns)
        msg.header.frame_id = frame_id
        msg.data = pixels.tobytes() if data is None else data
        self.image_pub.publish(msg)

    def received(self) -> list[Any]:
        with self.lock:
            return list(self.images)

    def close(self) -> None:
        self.executor.shutdown(timeout_sec=2)
        self.node.close()
        self.peer.destroy_node()
        self.thread.join(2)


@pytest.fixture
def node_harness(ros_context: Any) -> Iterator[Any]:
    """A factory: ``node_harness(params, model)`` -> NodeHarness; all are closed at teardown."""
    made: list[NodeHarness] = []

    def make(params: dict[str, Any], model: Any = None) -> NodeHarness:
        harness = NodeHarness(ros_context, params, model)
        made.append(harness)
        return harness

    try:
        yield make
    finally:
        for harness in made:
            harness.close()
