"""deblur_node: sharp, high-rate frames from a live event camera (``ros2 run deblursr_ros
deblur_node``).

Thin rclpy shell over plain modules: ``EventDecoder`` (decoders), ``Windower`` (window.py), image
conversions (images.py) and the model (deblursr_core). Callbacks only decode, buffer and hand ready
windows to a bounded ``DropOldestQueue``; one worker thread runs the model and publishes, so
subscriptions never stall and a slow model drops the oldest windows (counted) instead of building
latency. Bad input never raises out of a callback: it is logged (throttled per kind), counted on
/diagnostics, and only the affected window is lost. See docs/NODE.md for topics, parameters, QoS,
diagnostics and the failure table.
"""

from __future__ import annotations

import collections
import functools
import os
import sys
import threading
import time
from collections.abc import Callable
from typing import Any, Protocol

import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup
from rclpy.exceptions import ParameterException
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import CameraInfo, Image
from std_msgs.msg import Int32

from deblursr_ros.decoders import EventDecoder, UnknownEncodingError
from deblursr_ros.decoders.jit import warm_up as decoder_warm_up
from deblursr_ros.images import ImageError, image_to_luminance, luminance_to_fields
from deblursr_ros.params import NodeParams, ParamError, param_specs
from deblursr_ros.ros_msgs import (
    StatusEntry,
    make_diagnostics,
    make_image,
    ns_to_time,
    parameter_descriptor,
    scale_camera_info,
    time_to_ns,
)
from deblursr_ros.spinning import spin_until_shutdown
from deblursr_ros.window import (
    DropOldestQueue,
    PendingFrame,
    RateMeter,
    Report,
    RollingStats,
    Window,
    Windower,
    exposure_window,
)

__all__ = ['DeblurNode', 'ModelLoadError', 'load_model', 'main']

_SILENCE_S = 1.0  # an input quiet for this long while the other flows is reported
_TICK_S = 0.05  # how often timeouts are checked


def _guarded(callback: Callable[..., None]) -> Callable[..., None]:
    """A callback that never raises: an unexpected error is logged, counted as 'internal_error' and
    the input dropped, so one bad message (or a bug it triggers) cannot stop the executor."""

    @functools.wraps(callback)
    def run(self: DeblurNode, *args: Any) -> None:
        try:
            callback(self, *args)
        except Exception as error:  # noqa: BLE001 - the node must go on serving the next input
            self._note(
                'internal_error',
                f'{callback.__name__} failed on an input and dropped it: '
                f'{type(error).__name__}: {error}',
            )

    return run


class Model(Protocol):
    def deblur(
        self, blurry: Any, events: Any, exposure: tuple[int, int], timestamps: Any, scale: int = 1
    ) -> Any: ...


class ModelLoadError(RuntimeError):
    """The model named by the ``model`` parameter could not be loaded: the node does not start."""


def load_model(
    name: str, device: str, precision: str = 'fp32', frame_noise: float = -1.0
) -> Model:
    """'edi' (no weights), 'fast', 'default' or a checkpoint path, on ``device`` (``precision``:
    the network's, 'fp32' or 'bf16'; ``frame_noise``: the frames' read noise for the
    normalization target, < 0 = the checkpoint's record; EDI has neither)."""
    try:
        if name == 'edi':
            from deblursr_core import EDI

            return EDI()  # numpy: runs on the CPU whatever the device
        from deblursr_core import Deblurrer

        deblurrer = Deblurrer.load(
            model=name,
            device=device,
            precision=precision,
            frame_noise=None if frame_noise < 0 else frame_noise,
        )
        deblurrer.warm_up()  # compile before the first frame, not on it
        return deblurrer
    except Exception as error:  # any failure to load is fatal at start, with its reason
        raise ModelLoadError(
            f'cannot load model {name!r} on device {device!r}: {error} '
            "(set the parameter model to 'fast', 'default', 'edi' or the path of a checkpoint, "
            "and device to 'cpu' where there is no GPU)"
        ) from error


class DeblurNode(Node):
    def __init__(self, *, model: Model | None = None, **kwargs: Any) -> None:
        super().__init__('deblur_node', **kwargs)
        self.params = self._declare_parameters()
        p = self.params
        if p.num_threads > 0:
            import torch

            torch.set_num_threads(p.num_threads)
        self.model = (
            model
            if model is not None
            else load_model(p.model, p.device, p.precision, p.frame_noise)
        )
        self.windower = Windower(p.window_config())
        self.decoder = EventDecoder()
        decoder_warm_up()  # compile the decoders before the first packet, not on it
        self.queue: DropOldestQueue[Window] = DropOldestQueue(p.max_queued_windows)
        self.sensor_size: tuple[int, int] | None = None  # (H, W) from the event packets
        self.camera_info: CameraInfo | None = None
        self.exposure_topic_us: int | None = None
        # Counters shared with the worker thread (under _lock); the Windower has its own, touched
        # only by the callbacks of _inputs (mutually exclusive).
        self._lock = threading.Lock()
        self.faults: collections.Counter[str] = collections.Counter()
        self.dropped: collections.Counter[str] = collections.Counter()
        self.windows_processed = 0
        self.frames_published = 0
        self._last_logged: dict[str, float] = {}
        self._suppressed: collections.Counter[str] = collections.Counter()
        self._seen_at_last_diag: dict[str, int] = {}
        now = time.monotonic()
        self._rates = {k: RateMeter(now) for k in ('events', 'event_packets', 'frames')}
        self._last_input = {'events': float('-inf'), 'frames': float('-inf')}
        self._last_packet_stamp_ns: int | None = None
        self._last_seq: int | None = None
        self.latency_s = RollingStats()  # frame arrival -> last sharp frame published
        self.inference_s = RollingStats()

        self._inputs = MutuallyExclusiveCallbackGroup()
        reliability = (
            ReliabilityPolicy.RELIABLE
            if p.event_qos == 'reliable'
            else ReliabilityPolicy.BEST_EFFORT
        )
        event_qos = QoSProfile(
            history=HistoryPolicy.KEEP_LAST,
            depth=p.event_queue_depth,
            reliability=reliability,
            durability=DurabilityPolicy.VOLATILE,
        )
        frame_qos = QoSProfile(
            history=HistoryPolicy.KEEP_LAST, depth=10, reliability=ReliabilityPolicy.BEST_EFFORT
        )
        if p.event_msg_type == 'dvs':
            from dvs_msgs.msg import EventArray as EventMsg
        else:
            from event_camera_msgs.msg import EventPacket as EventMsg
        self.create_subscription(
            EventMsg, '~/events', self._on_events, event_qos, callback_group=self._inputs
        )
        # ~/exposure before ~/image_raw: an exposure published with a frame is taken first.
        self.create_subscription(
            Int32, '~/exposure', self._on_exposure, 10, callback_group=self._inputs
        )
        self.create_subscription(
            Image, '~/image_raw', self._on_image, frame_qos, callback_group=self._inputs
        )
        self.create_subscription(
            CameraInfo,
            '~/camera_info',
            self._on_camera_info,
            frame_qos,
            callback_group=self._inputs,
        )
        # Deep enough for two exposures' worth of frames published at once.
        out_depth = max(10, 2 * p.frames_per_exposure)
        self.image_pub = self.create_publisher(Image, '~/sharp/image_raw', out_depth)
        self.info_pub = self.create_publisher(CameraInfo, '~/sharp/camera_info', out_depth)
        self.diag_pub = self.create_publisher(DiagnosticArray, '/diagnostics', 10)
        self.create_timer(
            min(_TICK_S, p.window_timeout_s / 4), self._on_tick, callback_group=self._inputs
        )
        self.create_timer(
            p.diagnostics_period_s, self._on_diagnostics, callback_group=self._inputs
        )

        self._stop = threading.Event()
        self._publish_lock = threading.Lock()
        self._worker = threading.Thread(target=self._work, name='deblur_worker', daemon=True)
        self._worker.start()
        self.get_logger().info(
            f'deblurring ~/events ({p.event_msg_type}, {p.event_qos}) + ~/image_raw with model '
            f'{p.model!r} on {p.device}: {p.frames_per_exposure} frames per exposure'
            + (f', {p.output_rate_hz} Hz grid' if p.output_rate_hz > 0 else '')
            + f', scale {p.scale}, {p.output_encoding}'
        )

    # -- parameters -------------------------------------------------------------------------------
    def _declare_parameters(self) -> NodeParams:
        values = {}
        for spec in param_specs():
            param = self.declare_parameter(spec.name, spec.default, parameter_descriptor(spec))
            values[spec.name] = param.value
        return NodeParams.from_mapping(values)

    # -- callbacks (group _inputs: never concurrent with each other) ------------------------------
    @_guarded
    def _on_events(self, msg: Any) -> None:
        now = time.monotonic()
        self._rates['event_packets'].add()
        stamp_ns = time_to_ns(msg.header.stamp)
        last = self._last_packet_stamp_ns
        if last is not None and stamp_ns < last - self.windower.config.time_jump_ns:
            # A looped bag: reset the decoder before it reads the packet with the old stream's
            # state (evt3 would count a clock wrap). The buffer is reset by the Windower once the
            # decoded times jump back too, and not here: a frame of the new loop may already wait.
            self.decoder.reset()
            self._note(
                'decoder_reset',
                f'event packet stamps jumped backwards by {(last - stamp_ns) / 1e9:.3f} s (a '
                'looped bag or a restarted driver): reset the event decoder',
            )
        self._last_packet_stamp_ns = stamp_ns
        self._check_sequence(getattr(msg, 'seq', None))
        try:
            events = self.decoder.decode(msg)
        except ValueError as error:
            kind = (
                'unknown_encoding'
                if isinstance(error, UnknownEncodingError)
                else 'bad_event_packet'
            )
            self._note(kind, f'dropped an event packet: {error}')
            return
        if int(msg.width) > 0 and int(msg.height) > 0:
            self.sensor_size = (int(msg.height), int(msg.width))
        self._rates['events'].add(len(events))
        if len(events):
            self._last_input['events'] = now
        self._handle(self.windower.add_events(events, now))
        self._dispatch(now)

    def _check_sequence(self, seq: int | None) -> None:
        """EventPacket.seq counts packets: a gap means the subscription queue or the network lost
        some.
        """
        if seq is None:
            return
        last, self._last_seq = self._last_seq, int(seq)
        if last is not None and seq > last + 1:
            self._note(
                'lost_packets',
                f'{seq - last - 1} event packets lost before seq {seq} (queue too '
                'shallow or the node too slow: see event_queue_depth)',
                count=seq - last - 1,
            )

    @_guarded
    def _on_image(self, msg: Image) -> None:
        now = time.monotonic()
        self._rates['frames'].add()
        self._last_input['frames'] = now
        try:
            image = image_to_luminance(msg)
        except ImageError as error:
            self._note('bad_image', f'dropped a frame: {error}', dropped=True)
            return
        stamp_ns = time_to_ns(msg.header.stamp)
        t0, t1 = exposure_window(stamp_ns, self._exposure_ns(), self.params.stamp_position)
        frame = PendingFrame(image, t0, t1, stamp_ns, msg.header.frame_id, now)
        self._handle(self.windower.add_frame(frame, now))
        self._dispatch(now)

    @_guarded
    def _on_camera_info(self, msg: CameraInfo) -> None:
        self.camera_info = msg

    @_guarded
    def _on_exposure(self, msg: Int32) -> None:
        if msg.data <= 0:
            self._note(
                'bad_exposure', f'ignored exposure {msg.data} us on ~/exposure: expected > 0'
            )
            return
        self.exposure_topic_us = int(msg.data)

    @_guarded
    def _on_tick(self) -> None:
        now = time.monotonic()
        ready, reports = self.windower.pop_ready(now)
        self._handle(reports)
        self._enqueue(ready)

    # -- windows ----------------------------------------------------------------------------------
    def _exposure_ns(self) -> int:
        source = self.params.exposure_source
        if source != 'param' and self.exposure_topic_us is not None:
            return self.exposure_topic_us * 1000
        if source == 'topic':
            self._note(
                'exposure_missing',
                'no message on ~/exposure yet: using exposure_us = '
                f'{self.params.exposure_us} us for this frame',
            )
        return self.params.exposure_us * 1000

    def _dispatch(self, now: float) -> None:
        ready, reports = self.windower.pop_ready(now)
        self._handle(reports)
        self._enqueue(ready)

    def _enqueue(self, windows: list[Window]) -> None:
        for window in windows:
            shape = window.frame.image.shape
            if self.sensor_size is not None and shape != self.sensor_size:
                self._note(
                    'frame_size_mismatch',
                    f'skipped a frame of {shape[1]}x{shape[0]} pixels: the events '
                    f'come from a {self.sensor_size[1]}x{self.sensor_size[0]} sensor',
                    dropped=True,
                )
                continue
            old = self.queue.put(window)
            if old is not None:
                self._note(
                    'overload',
                    'inference is slower than the frames: dropped the oldest waiting window '
                    f'(stamp {old.frame.stamp_ns} ns)',
                    dropped=True,
                )

    # -- worker thread ----------------------------------------------------------------------------
    def _work(self) -> None:
        while not self._stop.is_set():
            window = self.queue.get(timeout=0.1)
            if window is None or self._stop.is_set():
                continue
            try:
                self._infer(window)
            except Exception as error:  # noqa: BLE001 - the worker must survive any one window
                self._note(
                    'publish_error',
                    f'could not publish the frames of the window stamped {window.frame.stamp_ns} '
                    f'ns: {type(error).__name__}: {error}',
                    dropped=True,
                )

    def _infer(self, window: Window) -> None:
        p, frame = self.params, window.frame
        start = time.monotonic()
        try:
            sharp = self.model.deblur(
                frame.image,
                window.events,
                exposure=(frame.t0_ns, frame.t1_ns),
                timestamps=window.timestamps_ns,
                scale=p.scale,
            )
        except Exception as error:  # noqa: BLE001 - a bad window or a model failure: skip it
            self._note(
                'inference_error',
                f'skipped the frame stamped {frame.stamp_ns} ns: {type(error).__name__}: {error}',
                dropped=True,
            )
            return
        self.inference_s.add(time.monotonic() - start)
        info = self.camera_info
        scaled = scale_camera_info(info, p.scale, 0, frame.frame_id) if info is not None else None
        for stamp_ns, image in zip(window.timestamps_ns.tolist(), sharp, strict=True):
            msg = make_image(
                luminance_to_fields(image, p.output_encoding), stamp_ns, frame.frame_id
            )
            with self._publish_lock:  # never publish on a destroyed node
                if self._stop.is_set():
                    return
                self.image_pub.publish(msg)
                if scaled is not None:
                    scaled.header.stamp = ns_to_time(stamp_ns)
                    self.info_pub.publish(scaled)
        self.latency_s.add(time.monotonic() - frame.arrival_s)
        with self._lock:
            self.windows_processed += 1
            self.frames_published += len(window.timestamps_ns)

    # -- faults, logs, diagnostics ----------------------------------------------------------------
    def _handle(self, reports: list[Report]) -> None:
        for report in reports:  # the Windower counted them already
            self._log(report.kind, report.message)

    def _note(self, kind: str, message: str, dropped: bool = False, count: int = 1) -> None:
        with self._lock:
            (self.dropped if dropped else self.faults)[kind] += count
        self._log(kind, message)

    def _log(self, kind: str, message: str) -> None:
        now = time.monotonic()
        with self._lock:
            if now - self._last_logged.get(kind, float('-inf')) < self.params.log_throttle_s:
                self._suppressed[kind] += 1
                return
            self._last_logged[kind] = now
            suppressed, self._suppressed[kind] = self._suppressed[kind], 0
        more = f' (+{suppressed} more since the last report)' if suppressed else ''
        self.get_logger().warning(f'[{kind}] {message}{more}')

    def counts(self) -> tuple[dict[str, int], dict[str, int]]:
        """(faults, dropped windows) by kind: the node's and the Windower's together."""
        with self._lock:
            faults = collections.Counter(self.faults) + self.windower.faults
            dropped = collections.Counter(self.dropped) + self.windower.dropped
        return dict(faults), dict(dropped)

    @_guarded
    def _on_diagnostics(self) -> None:
        now = time.monotonic()
        faults, dropped = self.counts()
        rates = {k: meter.rate(now) for k, meter in self._rates.items()}
        silence = _SILENCE_S + self.params.diagnostics_period_s
        quiet = []
        events_recent = now - self._last_input['events'] < silence
        frames_recent = now - self._last_input['frames'] < silence
        if events_recent and not frames_recent:
            quiet.append('events without frames')
            self._note(
                'events_without_frames',
                'events arrive but no frame on ~/image_raw: no window can '
                "form (is the camera's frame output (aps_enabled) on, and ~/image_raw remapped?)",
            )
        if frames_recent and not events_recent:
            quiet.append('frames without events')
            self._note(
                'frames_without_events',
                'frames arrive but no events on ~/events: check the remapping and event_qos',
            )
        new = sorted(
            k
            for k, n in {
                **{f'fault {k}': v for k, v in faults.items()},
                **{f'dropped {k}': v for k, v in dropped.items()},
            }.items()
            if n > self._seen_at_last_diag.get(k, 0)
        )
        self._seen_at_last_diag = {
            **{f'fault {k}': v for k, v in faults.items()},
            **{f'dropped {k}': v for k, v in dropped.items()},
        }
        lat50, lat99 = self.latency_s.percentiles([50, 99])
        inf50, inf99 = self.inference_s.percentiles([50, 99])
        p = self.params
        input_values: dict[str, object] = {
            'events_per_s': rates['events'],
            'event_packets_per_s': rates['event_packets'],
            'frames_per_s': rates['frames'],
            'events_total': self.windower.events_in,
            'frames_accepted': self.windower.frames_in,
            'sensor': f'{self.sensor_size[1]}x{self.sensor_size[0]}'
            if self.sensor_size
            else 'unknown',
            'exposure_us': (
                self.exposure_topic_us
                if p.exposure_source != 'param' and self.exposure_topic_us
                else p.exposure_us
            ),
            'events_out_of_sensor': self.decoder.counters.out_of_bounds,
            **{f'fault_{k}': v for k, v in sorted(faults.items())},
        }
        with self._lock:
            processed, published = self.windows_processed, self.frames_published
        window_values: dict[str, object] = {
            'windows_processed': processed,
            'frames_published': published,
            'windows_dropped': sum(dropped.values()),
            **{f'dropped_{k}': v for k, v in sorted(dropped.items())},
            'pending_frames': len(self.windower.pending),
            'buffered_events': len(self.windower.buffer),
        }
        inference_values: dict[str, object] = {
            'model': p.model,
            'device': p.device,
            'precision': p.precision,
            'latency_p50_ms': lat50 * 1e3,
            'latency_p99_ms': lat99 * 1e3,
            'inference_p50_ms': inf50 * 1e3,
            'inference_p99_ms': inf99 * 1e3,
            'queue_depth': len(self.queue),
            'queue_max': p.max_queued_windows,
        }
        input_problems = quiet + [k for k in new if k.startswith('fault')]
        window_problems = [k for k in new if k.startswith('dropped')]
        entries = [
            StatusEntry(
                'deblur_node: input',
                'warn' if input_problems else 'ok',
                '; '.join(input_problems) or 'ok',
                input_values,
            ),
            StatusEntry(
                'deblur_node: windows',
                'warn' if window_problems else 'ok',
                '; '.join(window_problems) or 'ok',
                window_values,
            ),
            StatusEntry('deblur_node: inference', 'ok', 'ok', inference_values),
        ]
        self.diag_pub.publish(
            make_diagnostics(entries, self.get_clock().now().to_msg(), 'deblur_node')
        )

    # -- lifecycle --------------------------------------------------------------------------------
    def close(self, timeout_s: float = 0.3) -> None:
        """Stop the worker and destroy the node. A running inference is not waited for beyond
        ``timeout_s`` (the worker is a daemon thread and publishes nothing once stopped), so
        shutdown stays well within 2 s.
        """
        self._stop.set()
        self.queue.close()
        self._worker.join(timeout_s)
        with self._publish_lock:
            self.destroy_node()


# The inference worker shares the GIL with the executor's callback threads. Every torch call
# inside one deblur releases and retakes it, and each retake can wait a whole switch interval
# while a callback runs Python: with the default 5 ms, a 260 x 346 deblur beside one busy Python
# thread took 491 ms instead of 72 ms (median of 15); with 0.2 ms, 89 ms.
GIL_SWITCH_INTERVAL_S = 0.0002


def make_executor(kind: str, context: Any) -> Any:
    """The node's executor. 'events': rclpy's EventsExecutor (experimental in Jazzy, C++). The
    SingleThreadedExecutor rebuilds its wait set in Python on every wake-up; py-spy found that
    code holding the GIL more than all the callbacks together, while the inference worker waited
    for it. Paired runs on davis346_cars: inference 58-74 instead of 76-91 ms, 11.7 instead of
    10.0 windows/s at 1x (docs/PERFORMANCE.md, section 4). 'single': the SingleThreadedExecutor."""
    if kind == 'events':
        from rclpy.experimental import EventsExecutor

        return EventsExecutor(context=context)
    return SingleThreadedExecutor(context=context)


def main(args: list[str] | None = None) -> int:
    """The console script. Exits the process itself once ROS is shut down (see ``_exit_now``)."""
    sys.setswitchinterval(GIL_SWITCH_INTERVAL_S)
    try:
        rclpy.init(args=args)
    except _rclpy.UnknownROSArgsError as error:
        print(
            f'[deblur_node] fatal: unknown ROS arguments {error}: after --ros-args a parameter '
            'needs -p (-p name:=value) and a remapping -r (-r ~/events:=/camera/events)',
            file=sys.stderr,
            flush=True,
        )
        return 2
    node = executor = None
    code = 0
    try:
        try:
            node = DeblurNode()
        except (ModelLoadError, ParamError, ParameterException) as error:
            # No fallback: serving another model than the one asked for would hide a
            # misconfiguration.
            print(f'[deblur_node] fatal: {error}', file=sys.stderr, flush=True)
            code = 2
        else:
            # Every callback is in one mutually exclusive group and inference has its own thread,
            # so one executor thread is all the node can use (a multi-threaded one only adds
            # threads contending for the GIL with the inference worker). See make_executor.
            executor = make_executor(node.params.executor, node.context)
            executor.add_node(node)
            spin_until_shutdown(executor, node.context)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if executor is not None:
            # the EventsExecutor holds the node's handles in C++: release them first, or the
            # DDS participant (and its shared-memory segments) outlives the node
            executor.remove_node(node)
            executor.shutdown()
        if node is not None:
            node.close()
        rclpy.try_shutdown()
    _exit_now(code)
    return code


def _exit_now(code: int) -> None:
    """Destroy the DDS participant (Fast DDS removes its shared-memory segments), flush, and leave
    without the interpreter's teardown: unloading torch and numpy takes about a second on a loaded
    CPU, and SIGTERM must stop the node within 2 s. Nothing of ours runs at exit; a daemon
    inference thread is simply dropped.
    """
    from rclpy.utilities import get_default_context

    get_default_context().destroy()
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)


if __name__ == '__main__':
    sys.exit(main())
