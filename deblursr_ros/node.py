"""deblur_node: sharp, high-rate frames from a live event camera (``ros2 run deblursr_ros
deblur_node``).

Thin rclpy shell over plain modules: ``InputPipeline`` (pipeline.py: decoders, the event clock,
trigger exposures, the ``Windower``), image conversions (images.py), the diagnostics
(diagnostics.py) and the model (model_loading.py, deblursr_core). Callbacks only decode, buffer
and hand ready windows to a bounded ``DropOldestQueue``; ``inference_workers`` threads take them
in turn, map the events into the frame grid, run the model and publish in window order, so
subscriptions never stall and a slow model drops the oldest windows (counted) instead of
building latency. Bad input never raises out of a callback: it is logged (throttled per kind),
counted on /diagnostics, and only the affected window is lost. See docs/NODE.md for topics,
parameters, QoS, diagnostics and the failure table.
"""

from __future__ import annotations

import collections
import functools
import gc
import os
import sys
import threading
import time
from collections.abc import Callable
from typing import Any

import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup
from rclpy.event_handler import SubscriptionEventCallbacks
from rclpy.exceptions import ParameterException
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import CameraInfo, Image
from std_msgs.msg import Int32

from deblursr_core.allocator import tune_allocator
from deblursr_ros.decoders.jit import warm_up as decoder_warm_up
from deblursr_ros.diagnostics import DiagnosticsSnapshot, build_statuses
from deblursr_ros.images import ImageError, image_to_luminance, luminance_stack_to_fields
from deblursr_ros.images import warm_up as images_warm_up
from deblursr_ros.model_loading import (
    Model,
    ModelLoadError,
    load_model,
    load_model_for,
    prepare_scale,
    threshold_report,
)
from deblursr_ros.msgdefs import LEGACY_EVENT_ARRAY
from deblursr_ros.params import (
    NodeParams,
    ParamError,
    param_specs,
    parse_size,
    unknown_parameters_message,
)
from deblursr_ros.pipeline import InputPipeline, deblur_window, header_stamp_ns
from deblursr_ros.ros_msgs import (
    make_diagnostics,
    ns_to_time,
    parameter_descriptor,
    scale_camera_info,
    serialize_image,
)
from deblursr_ros.spinning import spin_until_shutdown
from deblursr_ros.window import DropOldestQueue, RateMeter, Report, RollingStats, Window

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


def _reliability(name: str) -> ReliabilityPolicy:
    return ReliabilityPolicy.RELIABLE if name == 'reliable' else ReliabilityPolicy.BEST_EFFORT


# event_msg_type -> the ROS 2 type of ~/events, whose bytes the pipeline reads in place
_EVENT_TYPE_NAMES = {
    'event_packet': 'event_camera_msgs/msg/EventPacket',
    'event_array': LEGACY_EVENT_ARRAY,
    'dvs': 'dvs_msgs/msg/EventArray',
}


def _event_message_type(kind: str) -> type:
    """The rclpy class subscribed on ~/events for ``event_msg_type`` (imported by name, not from
    ``_EVENT_TYPE_NAMES``: test_setup.py checks package.xml against the imports it finds)."""
    if kind == 'dvs':
        from dvs_msgs.msg import EventArray

        return EventArray
    if kind == 'event_array':
        try:
            from event_array_msgs.msg import EventArray
        except ImportError as error:
            raise ParamError(
                f'event_msg_type event_array needs the event_array_msgs package ({error}): '
                'build it (tools/build_msgs.sh), or replay legacy bags with bag_replay, which '
                'publishes them as event_camera_msgs/EventPacket (the same fields) where '
                'event_array_msgs is missing'
            ) from None
        return EventArray
    from event_camera_msgs.msg import EventPacket

    return EventPacket


class DeblurNode(Node):
    def __init__(self, *, model: Model | None = None, **kwargs: Any) -> None:
        super().__init__('deblur_node', **kwargs)
        self.params = self._declare_parameters()
        p = self.params
        if p.num_threads > 0 or p.inference_workers > 1:
            import torch

            # num_threads 0 with several workers: torch's default (one per core) split between
            # them, so that two workers on 2 cores do not run 4 threads
            per_worker = torch.get_num_threads() // p.inference_workers
            threads = p.num_threads if p.num_threads > 0 else max(1, per_worker)
            torch.set_num_threads(threads)
            # OpenCV's filters (the frame's read-noise filter, the threshold estimate's Gaussian)
            # run on a pool of their own, one thread per core unless told: the same count
            import cv2

            cv2.setNumThreads(threads)
        self.model = model if model is not None else load_model_for(p)
        # The model of the output scale now, not on the first window. Where none renders it the
        # node says so and stays up: every window is then skipped with the same error.
        self.scale_error: str | None = None
        try:
            scale_note = prepare_scale(self.model, p.scale)
        except Exception as error:  # noqa: BLE001 - a node never dies of a parameter's value
            scale_note = f'scale {p.scale}: no model'
            self.scale_error = f'{type(error).__name__}: {error}'
            self.get_logger().error(
                f'parameter scale={p.scale}: {self.scale_error}; every window will be skipped '
                'with this error until the node runs with a supported scale'
            )
        self.inputs = InputPipeline(p)
        # compiled before the first packet and the first published window, not on them
        decoder_warm_up()
        images_warm_up((p.output_encoding,))
        self.queue: DropOldestQueue[Window] = DropOldestQueue(p.max_queued_windows)
        self.camera_info: CameraInfo | None = None
        # Counters shared with the worker threads (under _lock); the pipeline has its own,
        # touched only by the callbacks of _inputs (mutually exclusive).
        self._lock = threading.Lock()
        # Windows are taken from the queue one at a time under _take_lock, each with the next
        # sequence number; a worker publishes only on its window's turn (_turn), so the output
        # stays in window order whatever finishes first.
        self._take_lock = threading.Lock()
        self._taken = 0
        self._last_stamp_ns: int | None = None  # the last window taken (under _take_lock)
        self._turn = threading.Condition()
        self._publish_next = 0  # the sequence number whose frames go out next (under _turn)
        self.faults: collections.Counter[str] = collections.Counter()
        self.dropped: collections.Counter[str] = collections.Counter()
        self.windows_processed = 0
        self.windows_static = 0  # of them, answered without the model (no events: pipeline.py)
        self.frames_published = 0
        self._last_logged: dict[str, float] = {}
        self._suppressed: collections.Counter[str] = collections.Counter()
        self._seen_at_last_diag: dict[str, int] = {}
        now = time.monotonic()
        self._started_s = now
        self._rates = {k: RateMeter(now) for k in ('events', 'event_packets', 'frames')}
        self._last_input = {'events': float('-inf'), 'frames': float('-inf')}
        self.latency_s = RollingStats()  # frame arrival -> last sharp frame published
        self.inference_s = RollingStats()
        self.frames_lost_in_transport = 0  # reported by the middleware (best effort)

        self._inputs = MutuallyExclusiveCallbackGroup()
        event_qos = QoSProfile(
            history=HistoryPolicy.KEEP_LAST,
            depth=p.event_queue_depth,
            reliability=_reliability(p.event_qos),
            durability=DurabilityPolicy.VOLATILE,
        )
        image_qos = QoSProfile(
            history=HistoryPolicy.KEEP_LAST,
            depth=p.image_queue_depth,
            reliability=_reliability(p.image_qos),
            durability=DurabilityPolicy.VOLATILE,
        )
        # The events come as their serialized bytes, read in place by the pipeline
        # (decoders.cdr): rclpy's conversion built Python objects field by field, about 40 us
        # an EventPacket and 6 us a dvs Event under the GIL.
        self._event_msgtype = _EVENT_TYPE_NAMES[p.event_msg_type]
        self.create_subscription(
            _event_message_type(p.event_msg_type),
            '~/events',
            self._on_events,
            event_qos,
            callback_group=self._inputs,
            event_callbacks=self._qos_events('~/events', 'event_qos', p.event_qos),
            raw=True,
        )
        # ~/exposure before ~/image_raw: an exposure published with a frame is taken first.
        self.create_subscription(
            Int32, '~/exposure', self._on_exposure, 10, callback_group=self._inputs
        )
        self.create_subscription(
            Image,
            '~/image_raw',
            self._on_image,
            image_qos,
            callback_group=self._inputs,
            event_callbacks=self._qos_events('~/image_raw', 'image_qos', p.image_qos),
        )
        self.create_subscription(
            CameraInfo,
            '~/camera_info',
            self._on_camera_info,
            QoSProfile(depth=10, reliability=_reliability(p.image_qos)),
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
        self._warm = [threading.Event() for _ in range(p.inference_workers)]
        self._workers = [
            threading.Thread(target=self._work, args=(i,), name=f'deblur_worker_{i}', daemon=True)
            for i in range(p.inference_workers)
        ]
        for worker in self._workers:
            worker.start()
        for warm in self._warm:  # each worker's first deblur before the first frame (_work)
            warm.wait(timeout=WORKER_WARM_UP_TIMEOUT_S)
        if hasattr(self.model, 'last_threshold'):
            self.model.last_threshold = None  # the warm-ups' windows are not the stream's
        self.get_logger().info(
            f'deblurring ~/events ({p.event_msg_type}, {p.event_qos}) + ~/image_raw '
            f'({p.image_qos}) with model {p.model!r} on {p.device}: '
            f'{p.frames_per_exposure} frames per exposure'
            + (f', {p.inference_workers} inference workers' if p.inference_workers > 1 else '')
            + (f', {p.output_rate_hz} Hz grid' if p.output_rate_hz > 0 else '')
            + f', {scale_note}, {p.output_encoding}, event_clock {p.event_clock}, '
            f'exposure_source {p.exposure_source}'
            + ('' if self.inputs.mapper.is_identity else ', events mapped into the frame grid')
        )

    # Shortcuts into the pipeline, for tests and tools that watch the window logic.
    @property
    def windower(self) -> Any:
        return self.inputs.windower

    @property
    def decoder(self) -> Any:
        return self.inputs.decoder

    # -- parameters -------------------------------------------------------------------------------
    def _declare_parameters(self) -> NodeParams:
        """Declare every parameter; an integer given for a double is taken as one (ROS types are
        strict: `-p output_rate_hz:=500` would be refused), and an override that names no
        parameter stops the node, naming the closest one (rclpy would ignore it silently)."""
        overrides = self._parameter_overrides
        values = {}
        for spec in param_specs():
            default = list(spec.default) if isinstance(spec.default, tuple) else spec.default
            given = overrides.get(spec.name)
            ignore = False
            if given is not None and spec.is_double:
                if given.type_ == Parameter.Type.INTEGER:
                    default, ignore = float(given.value), True
                elif given.type_ == Parameter.Type.INTEGER_ARRAY:
                    default, ignore = [float(v) for v in given.value], True
            param = self.declare_parameter(
                spec.name, default, parameter_descriptor(spec), ignore_override=ignore
            )
            values[spec.name] = param.value
        # qos_overrides.* belong to rclpy's QoS overriding, not to the node's own parameters
        unknown = sorted(
            name
            for name in set(overrides) - set(self._parameters)
            if not name.startswith('qos_overrides.')
        )
        if unknown:
            raise ParamError(unknown_parameters_message(unknown, {s.name for s in param_specs()}))
        return NodeParams.from_mapping(values)

    def _qos_events(self, topic: str, parameter: str, value: str) -> SubscriptionEventCallbacks:
        """Warnings for a publisher whose QoS never matches ours, and counts of samples the
        middleware reports lost (best effort)."""
        other = 'best_effort' if value == 'reliable' else 'reliable'

        def incompatible(_info: Any) -> None:
            self._note(
                'incompatible_qos',
                f'a publisher on {topic} offers a QoS that {parameter}:={value} cannot match (a '
                f'best-effort publisher never reaches a reliable subscription): set '
                f'{parameter}:={other}',
            )

        def lost(info: Any) -> None:
            count = int(getattr(info, 'total_count_change', 1) or 1)
            with self._lock:
                self.frames_lost_in_transport += count if topic == '~/image_raw' else 0
            self._note(
                f'lost_in_transport_{topic[2:]}',
                f'the middleware lost {count} samples on {topic} before the node got them '
                '(best effort over a busy link or queue: raise the queue depth or use reliable)',
                count=count,
            )

        return SubscriptionEventCallbacks(incompatible_qos=incompatible, message_lost=lost)

    # -- callbacks (group _inputs: never concurrent with each other) ------------------------------
    @_guarded
    def _on_events(self, raw: bytes) -> None:
        now = time.monotonic()
        self._rates['event_packets'].add()
        events_before = self.inputs.windower.events_in
        self._handle(self.inputs.on_event_bytes(raw, self._event_msgtype, now))
        added = self.inputs.windower.events_in - events_before
        self._rates['events'].add(added)
        if added:
            self._last_input['events'] = now
        self._dispatch(now)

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
        self._handle(self.inputs.on_frame(image, header_stamp_ns(msg), msg.header.frame_id, now))
        self._dispatch(now)

    @_guarded
    def _on_camera_info(self, msg: CameraInfo) -> None:
        self.camera_info = msg

    @_guarded
    def _on_exposure(self, msg: Int32) -> None:
        self._handle(self.inputs.on_exposure(int(msg.data)))

    @_guarded
    def _on_tick(self) -> None:
        self._dispatch(time.monotonic())

    # -- windows ----------------------------------------------------------------------------------
    def _dispatch(self, now: float) -> None:
        ready, reports = self.inputs.poll(now)
        self._handle(reports)
        for window in ready:
            old = self.queue.put(window)
            if old is not None:
                self._note(
                    'overload',
                    'inference is slower than the frames: dropped the oldest waiting window '
                    f'(stamp {old.frame.stamp_ns} ns)',
                    dropped=True,
                )

    # -- worker threads ---------------------------------------------------------------------------
    def _work(self, index: int) -> None:
        try:
            warm_up_thread = getattr(self.model, 'warm_up_thread', None)
            if warm_up_thread is not None:
                warm_up_thread(parse_size(self.params.warm_up_size))
        except Exception as error:  # noqa: BLE001 - a cold worker still works
            self.get_logger().warning(f'inference worker {index} could not warm up: {error}')
        finally:
            self._warm[index].set()
        while not self._stop.is_set():
            taken = self._take()
            if taken is None:
                continue
            window, seq = taken
            try:
                self._infer(window, seq)
            except Exception as error:  # noqa: BLE001 - the worker must survive any one window
                self._note(
                    'publish_error',
                    f'could not publish the frames of the window stamped {window.frame.stamp_ns} '
                    f'ns: {type(error).__name__}: {error}',
                    dropped=True,
                )
            finally:
                self._end_turn(seq)

    def _take(self) -> tuple[Window, int] | None:
        """The next window and its sequence number, or None after a timeout or once stopped."""
        with self._take_lock:
            window = self.queue.get(timeout=0.1)
            if window is None or self._stop.is_set():
                return None
            # Time stepped back (a looped bag, a restarted driver): the automatic threshold's
            # history belongs to the old stream. Checked as windows are taken, in order, so the
            # reset falls exactly between the old stream's windows and the new one's.
            tracker = getattr(self.model, 'threshold_tracker', None)
            stamp = window.frame.stamp_ns
            if tracker is not None and self._last_stamp_ns is not None:
                if stamp < self._last_stamp_ns:
                    tracker.reset()
            self._last_stamp_ns = stamp
            seq, self._taken = self._taken, self._taken + 1
            return window, seq

    def _wait_turn(self, seq: int) -> bool:
        """Block until window ``seq`` may publish (every earlier one has published or failed);
        False once the node stops."""
        with self._turn:
            while self._publish_next != seq:
                if self._stop.is_set():
                    return False
                self._turn.wait(0.1)
        return not self._stop.is_set()

    def _end_turn(self, seq: int) -> None:
        """Window ``seq`` is done (published, skipped or failed): the next one's turn."""
        if not self._wait_turn(seq):
            return
        with self._turn:
            self._publish_next = seq + 1
            self._turn.notify_all()

    def _infer(self, window: Window, seq: int) -> None:
        p, frame = self.params, window.frame
        start = time.monotonic()
        try:
            events = self.inputs.prepare(window)
            sharp, static = deblur_window(self.model, window, events, p.scale)
        except Exception as error:  # noqa: BLE001 - a bad window or a model failure: skip it
            self._note(
                'inference_error',
                f'skipped the frame stamped {frame.stamp_ns} ns: {type(error).__name__}: {error}',
                dropped=True,
            )
            return
        if not static:  # the model's time: a static window takes none of it
            self.inference_s.add(time.monotonic() - start)
        info = self.camera_info
        scaled = scale_camera_info(info, p.scale, 0, frame.frame_id) if info is not None else None
        stamps = window.output_stamps_ns.tolist()
        if static:  # the same frame at every instant: converted once
            converted = luminance_stack_to_fields(sharp[:1], p.output_encoding) * len(stamps)
        else:
            converted = luminance_stack_to_fields(sharp, p.output_encoding)
        messages = [  # serialized: rclpy's conversion of a message holds the GIL (ros_msgs.py)
            serialize_image(fields, stamp_ns, frame.frame_id)
            for stamp_ns, fields in zip(stamps, converted, strict=True)
        ]
        if not self._wait_turn(seq):
            return
        for stamp_ns, msg in zip(stamps, messages, strict=True):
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
            self.windows_static += static
            self.frames_published += len(window.timestamps_ns)

    # -- faults, logs, diagnostics ----------------------------------------------------------------
    def _handle(self, reports: list[Report]) -> None:
        for report in reports:  # the pipeline counted them already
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
        """(faults, dropped windows) by kind: the node's, the pipeline's and the Windower's."""
        inputs = self.inputs
        with self._lock:
            faults = collections.Counter(self.faults) + inputs.faults + inputs.windower.faults
            dropped = collections.Counter(self.dropped) + inputs.dropped + inputs.windower.dropped
        return dict(faults), dict(dropped)

    def snapshot(self, now: float) -> DiagnosticsSnapshot:
        """The state /diagnostics reports (diagnostics.build_statuses turns it into statuses)."""
        faults, dropped = self.counts()
        inputs, p = self.inputs, self.params
        with self._lock:
            processed, published = self.windows_processed, self.frames_published
            static = self.windows_static
            lost_in_transport = self.frames_lost_in_transport
        return DiagnosticsSnapshot(
            now_s=now,
            started_s=self._started_s,
            silence_s=_SILENCE_S + p.diagnostics_period_s,
            last_events_s=self._last_input['events'],
            last_frames_s=self._last_input['frames'],
            rates={k: meter.rate(now) for k, meter in self._rates.items()},
            faults=faults,
            dropped=dropped,
            seen_before=self._seen_at_last_diag,
            events_total=inputs.windower.events_in,
            frames_received=inputs.frames_received,
            frames_accepted=inputs.windower.frames_in,
            frames_lost=inputs.frames_lost + lost_in_transport,
            sensor=inputs.sensor_size,
            exposure_us=inputs.exposure_us(),
            events_out_of_sensor=inputs.decoder.counters.out_of_bounds,
            events_outside_frame=inputs.events_outside_frame,
            events_unsampled=inputs.events_unsampled,
            clock_mode=p.event_clock,
            clock_chosen=inputs.clock.chosen,
            clock_offset_ns=inputs.clock.offset_ns,
            header_minus_event_ns=inputs.clock.delay_ns,
            frames_minus_events_ns=inputs.windower.last_clock_gap_ns,
            windows_processed=processed,
            windows_static=static,
            frames_published=published,
            pending_frames=inputs.waiting_frames,
            buffered_events=len(inputs.windower.buffer),
            latency_s=tuple(self.latency_s.percentiles([50, 99])),
            inference_s=tuple(self.inference_s.percentiles([50, 99])),
            threshold=threshold_report(self.model),
            queue_depth=len(self.queue),
            queue_max=p.max_queued_windows,
            model=p.model,
            device=p.device,
            precision=p.precision,
        )

    @_guarded
    def _on_diagnostics(self) -> None:
        snapshot = self.snapshot(time.monotonic())
        entries, self._seen_at_last_diag = build_statuses(snapshot)
        silence = entries[0].message
        if 'events without frames' in silence:
            self._note(
                'events_without_frames',
                'events arrive but no frame on ~/image_raw: no window can form. A DAVIS: is '
                'its frame output (aps_enabled) on, and ~/image_raw remapped? An events-only '
                'camera (Prophesee): pair it with a frame camera on ~/image_raw '
                '(event_to_frame_homography, event_clock, exposure_source trigger; docs/NODE.md)',
            )
        elif 'frames without events' in silence:
            self._note(
                'frames_without_events',
                'frames arrive but no events on ~/events: check the remapping and event_qos',
            )
        elif 'no input' in silence:
            self._log(
                'no_input',
                'nothing arrived on ~/events or ~/image_raw yet: check the remappings '
                '(-r ~/events:=..., -r ~/image_raw:=...), event_qos and image_qos',
            )
        self.diag_pub.publish(
            make_diagnostics(entries, self.get_clock().now().to_msg(), 'deblur_node')
        )

    # -- lifecycle --------------------------------------------------------------------------------
    def close(self, timeout_s: float = 0.3) -> None:
        """Stop the workers and destroy the node. A running inference is not waited for beyond
        ``timeout_s`` (the workers are daemon threads and publish nothing once stopped), so
        shutdown stays well within 2 s.
        """
        self._stop.set()
        self.queue.close()
        deadline = time.monotonic() + timeout_s
        for worker in self._workers:
            worker.join(max(0.0, deadline - time.monotonic()))
        with self._publish_lock:
            self.destroy_node()


# The inference workers share the GIL with the executor's callback threads. Every torch call
# inside one deblur releases and retakes it, and each retake can wait a whole switch interval
# while a callback runs Python: with the default 5 ms, a 260 x 346 deblur beside one busy Python
# thread took 491 ms instead of 72 ms (median of 15); with 0.2 ms, 89 ms.
GIL_SWITCH_INTERVAL_S = 0.0002
# the longest the node waits at start-up for each inference worker's warm-up deblur
WORKER_WARM_UP_TIMEOUT_S = 60.0


def freeze_startup_heap() -> None:
    """Move every object alive after start-up out of the garbage collector's reach. A loaded
    model, torch, numba and rclpy leave about 260 k tracked objects; a full collection over them
    took 112-147 ms, with every thread stopped at the GIL. The collector starts one when the
    long-lived objects have grown by a quarter (rare once running: none in 40 s of
    `bags/davis346_cars` at 25 Hz, two during start-up), and a long run churns enough for one
    now and then. After ``gc.freeze()`` a full collection visits only what was made since (under
    0.01 ms after start-up). Frozen objects are still freed by reference counting; only their
    reference cycles stay."""
    gc.collect()
    gc.freeze()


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
    tune_allocator()  # each window's tensors reused, not faulted in again (allocator.py)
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
            freeze_startup_heap()  # the model is loaded and warm: no full collection over it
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
