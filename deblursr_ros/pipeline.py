"""deblur_node's input side, without ROS: event packets, frames and exposures in, windows ready
for the model out. The node's callbacks and the offline ``deblur_bag`` both drive this one class,
so offline equals live.

On top of the ``Windower`` (window.py) it places each input in one clock and one pixel grid:
- the event clock (clock.py, ``event_clock``): frames and ~/exposure are in the frames' clock,
  windows in the decoded event times, ``frame_time = event_time + offset``; a frame that
  arrives before the first event packet (the offset unknown yet) waits for it;
- the exposure of a frame: ``exposure_source`` (the ~/exposure value, ``exposure_us``, or the
  trigger pulse nearest to its stamp, triggers.py); a frame waits for its pulse;
- the frame grid: with a non-identity ``event_to_frame_homography`` (homography.py) the window's
  events are resampled into the frame's pixel grid (``prepare``, run on the inference worker);
- restarts: a packet whose sequence number or header stamp goes back starts the stream anew
  (decoder, clock, triggers and buffers reset), however short the recording.
Everything dropped or odd is counted by kind and returned as ``Report``s for the shell to log.
"""

from __future__ import annotations

import collections
import threading
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from deblursr_ros.clock import EventClock
from deblursr_ros.decoders import DecodeError, EventDecoder, UnknownEncodingError
from deblursr_ros.decoders.cdr import read_event_message
from deblursr_ros.homography import EventToFrameMap
from deblursr_ros.params import NodeParams
from deblursr_ros.triggers import TriggerExposures
from deblursr_ros.window import (
    REORDER_NS,
    PendingFrame,
    Report,
    Window,
    Windower,
    exposure_window,
)

__all__ = [
    'FrameGaps',
    'HeldFrame',
    'InputPipeline',
    'deblur_window',
    'header_stamp_ns',
    'static_frames',
]


def header_stamp_ns(msg: Any) -> int:
    """The header stamp of any message (rclpy or rosbags) in integer nanoseconds."""
    stamp = msg.header.stamp
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


@dataclass(frozen=True)
class HeldFrame:
    """A frame not placed in the event clock yet: waiting for the first event packet (the
    clock offset) or for its trigger pulse."""

    image: NDArray[np.float32]
    stamp_ns: int  # the frame's own clock
    frame_id: str
    arrival_s: float
    exposure_ns: int


class FrameGaps:
    """Frames lost before the node, estimated from stamp gaps: once the spacing of the recent
    frames is known (median of the last 15), a gap of k spacings means k - 1 frames lost. (Image
    carries no sequence number; a camera with a varying frame rate shows no such losses.)"""

    def __init__(self) -> None:
        self._intervals: collections.deque[int] = collections.deque(maxlen=15)
        self._last_ns: int | None = None

    def add(self, stamp_ns: int) -> int:
        """The number of frames missing before this one."""
        last, self._last_ns = self._last_ns, stamp_ns
        if last is None or stamp_ns <= last:
            if last is not None and stamp_ns < last:
                self._intervals.clear()  # a new stream
            return 0
        gap = stamp_ns - last
        if len(self._intervals) >= 5:
            spacing = float(np.median(self._intervals))
            if gap > 1.5 * spacing:
                return max(0, round(gap / spacing) - 1)
        self._intervals.append(gap)
        return 0


class InputPipeline:
    """Event packets, frames and exposures in; ready windows (and reports) out."""

    def __init__(self, params: NodeParams) -> None:
        self.params = params
        self.windower = Windower(params.window_config())
        self.decoder = EventDecoder()
        self.clock = EventClock(params.event_clock)
        self.triggers = (
            TriggerExposures(params.trigger_channel, params.trigger_exposure_start)
            if params.exposure_source == 'trigger'
            else None
        )
        self.mapper = EventToFrameMap(params.event_to_frame_homography)
        self.sensor_size: tuple[int, int] | None = None  # (H, W) from the event packets
        self.exposure_topic_us: int | None = None
        self.faults: collections.Counter[str] = collections.Counter()
        self.dropped: collections.Counter[str] = collections.Counter()
        self.frames_received = 0
        self.frames_lost = 0
        # written by the inference workers only (prepare, under _prepare_lock)
        self.events_outside_frame = 0
        self.events_unsampled = 0
        self._prepare_lock = threading.Lock()
        self._held: list[HeldFrame] = []
        self._gaps = FrameGaps()
        self._last_stamp_ns: int | None = None
        self._last_seq: int | None = None

    # -- inputs -----------------------------------------------------------------------------------
    def on_event_bytes(self, raw: Any, msgtype: str, now_s: float) -> list[Report]:
        """One event message as its serialized bytes (what the node's subscription and a bag
        give), of the ROS 2 type ``msgtype``: read in place (``decoders.cdr``), no message
        objects built."""
        try:
            msg = read_event_message(raw, msgtype)
        except DecodeError as error:
            return [self._fault('bad_event_packet', f'dropped an event packet: {error}')]
        return self.on_events(msg, now_s)

    def on_events(self, msg: Any, now_s: float) -> list[Report]:
        """One event message (EventPacket, legacy EventArray or dvs EventArray: an rclpy or
        rosbags message, or a ``decoders.cdr`` view)."""
        reports: list[Report] = []
        stamp_ns = header_stamp_ns(msg)
        seq = getattr(msg, 'seq', None)
        restarted = self._restarted(stamp_ns, seq, reports)
        self._check_sequence(seq, reports)
        self._last_stamp_ns = stamp_ns
        try:
            events = self.decoder.decode(msg)
        except ValueError as error:
            kind = (
                'unknown_encoding'
                if isinstance(error, UnknownEncodingError)
                else 'bad_event_packet'
            )
            reports.append(self._fault(kind, f'dropped an event packet: {error}'))
            return reports
        width, height = int(getattr(msg, 'width', 0)), int(getattr(msg, 'height', 0))
        if width > 0 and height > 0:
            self.sensor_size = (height, width)
        if len(events):
            self.clock.observe(stamp_ns, int(events['t'][0]))
        if self.triggers is not None:
            self.triggers.add(self.decoder.last_triggers)
            if len(events):
                self.triggers.advance(int(events['t'][-1]))
        reports += self.windower.add_events(events, now_s, restarted=restarted)
        reports += self._release_held(now_s)
        return reports

    def on_frame(
        self, image: NDArray[np.float32], stamp_ns: int, frame_id: str, now_s: float
    ) -> list[Report]:
        """One frame (luminance in [0, 1]) stamped in the frames' clock."""
        reports: list[Report] = []
        self.frames_received += 1
        lost = self._gaps.add(stamp_ns)
        if lost:
            self.frames_lost += lost
            reports.append(
                self._fault(
                    'lost_frames',
                    f'{lost} frames missing before the frame stamped {stamp_ns} ns (its stamp '
                    'is that many frame periods after the last): lost between the camera and '
                    'the node? (image_qos, image_queue_depth)',
                    count=lost,
                )
            )
        exposure_ns = 0 if self.triggers is not None else self._exposure_ns(reports)
        held = HeldFrame(image, int(stamp_ns), frame_id, now_s, exposure_ns)
        if self.triggers is None and self.clock.ready:
            return reports + self._place(held, None, now_s)
        self._held.append(held)
        while len(self._held) > self.params.max_pending_frames:
            old = self._held.pop(0)
            reports.append(
                self._drop(
                    'pending_overflow',
                    f'{self.params.max_pending_frames} frames were already waiting for '
                    f'{self._held_for()}: dropped the oldest (stamp {old.stamp_ns} ns)',
                )
            )
        return reports + self._release_held(now_s)

    def on_exposure(self, value_us: int) -> list[Report]:
        """A ~/exposure value in microseconds."""
        if value_us <= 0:
            return [
                self._fault(
                    'bad_exposure', f'ignored exposure {value_us} us on ~/exposure: expected > 0'
                )
            ]
        self.exposure_topic_us = int(value_us)
        return []

    def poll(self, now_s: float) -> tuple[list[Window], list[Report]]:
        """The windows ready now (``now_s`` = inf: the input has ended), oldest first, with the
        frames that cannot be served (size, clock) dropped and reported."""
        reports = self._release_held(now_s)
        ready, more = self.windower.pop_ready(now_s)
        reports += more
        windows = []
        for window in ready:
            shape = window.frame.image.shape
            if self.mapper.is_identity and self.sensor_size and shape != self.sensor_size:
                reports.append(
                    self._drop(
                        'frame_size_mismatch',
                        f'skipped a frame of {shape[1]}x{shape[0]} pixels: the events come from '
                        f'a {self.sensor_size[1]}x{self.sensor_size[0]} sensor (a frame camera '
                        'beside the event camera? set event_to_frame_homography)',
                    )
                )
                continue
            windows.append(window)
        return windows, reports

    def prepare(self, window: Window) -> NDArray:
        """The window's events in the frame's pixel grid (the inference workers call this)."""
        if self.mapper.is_identity:
            return window.events
        mapped = self.mapper.map(window.events, window.frame.image.shape, self.sensor_size)
        with self._prepare_lock:
            self.events_outside_frame += mapped.n_outside
            self.events_unsampled += mapped.n_unsampled
        return mapped.events

    def exposure_us(self) -> int | str:
        """The exposure frames get now (for diagnostics)."""
        if self.triggers is not None:
            return 'trigger'
        if self.params.exposure_source != 'param' and self.exposure_topic_us:
            return self.exposure_topic_us
        return self.params.exposure_us

    @property
    def waiting_frames(self) -> int:
        return len(self._held) + len(self.windower.pending)

    # -- internals --------------------------------------------------------------------------------
    def _restarted(self, stamp_ns: int, seq: Any, reports: list[Report]) -> bool:
        """Whether this packet starts the stream anew; then the decoder, the clock and the
        triggers are reset before it is decoded (evt3 would otherwise read the old stream's
        clock and count a wrap). The buffers are reset by the Windower, on this packet's events
        (a frame of the new stream may be waiting for them already)."""
        why = None
        last_stamp, last_seq = self._last_stamp_ns, self._last_seq
        if last_stamp is not None and stamp_ns < last_stamp - REORDER_NS:
            why = f'event packet stamps jumped backwards by {(last_stamp - stamp_ns) / 1e9:.3f} s'
        elif seq is not None and last_seq is not None and int(seq) < last_seq:
            why = f'the event packet sequence number went back from {last_seq} to {int(seq)}'
        if why is None:
            return False
        self.decoder.reset()
        self.clock.reset()
        if self.triggers is not None:
            self.triggers.reset()
        self._gaps = FrameGaps()
        reports.append(
            self._fault(
                'decoder_reset',
                f'{why} (a looped bag or a restarted driver): reset the event decoder and the '
                'event clock',
            )
        )
        return True

    def _check_sequence(self, seq: Any, reports: list[Report]) -> None:
        """EventPacket.seq counts packets: a gap means the subscription queue or the network lost
        some."""
        if seq is None:
            return
        last, self._last_seq = self._last_seq, int(seq)
        if last is not None and seq > last + 1:
            reports.append(
                self._fault(
                    'lost_packets',
                    f'{seq - last - 1} event packets lost before seq {seq} (queue too '
                    'shallow or the node too slow: see event_queue_depth)',
                    count=int(seq - last - 1),
                )
            )

    def _exposure_ns(self, reports: list[Report]) -> int:
        source = self.params.exposure_source
        if source != 'param' and self.exposure_topic_us is not None:
            return self.exposure_topic_us * 1000
        if source == 'topic':
            reports.append(
                self._fault(
                    'exposure_missing',
                    'no message on ~/exposure yet: using exposure_us = '
                    f'{self.params.exposure_us} us for this frame',
                )
            )
        return self.params.exposure_us * 1000

    def _held_for(self) -> str:
        return 'their trigger pulse' if self.triggers is not None else 'the first event packet'

    def _release_held(self, now_s: float) -> list[Report]:
        """Place the held frames that can be placed now; drop those that waited too long."""
        if not self._held:
            return []
        reports: list[Report] = []
        waiting = []
        timeout = self.params.window_timeout_s
        for held in self._held:
            late = now_s - held.arrival_s > timeout
            if not self.clock.ready:
                if late:
                    reports.append(
                        self._drop(
                            'no_events',
                            f'skipped the frame stamped {held.stamp_ns} ns: no event packet '
                            'arrived within window_timeout_s (is the event topic connected?)',
                        )
                    )
                else:
                    waiting.append(held)
                continue
            if self.triggers is None:
                reports += self._place(held, None, now_s)
                continue
            offset = self.clock.offset_ns
            pairing = self.triggers.pair(held.stamp_ns - offset, self.params.stamp_position)
            if pairing.status == 'paired':
                reports += self._place(held, pairing.window, now_s)
            elif pairing.status == 'missing' or late:
                reason = pairing.reason or self.triggers.describe_missing()
                reports.append(
                    self._drop(
                        'trigger_missing',
                        f'no trigger pulse for the frame stamped {held.stamp_ns} ns: {reason} '
                        f'(exposure_source trigger, trigger_channel {self.params.trigger_channel},'
                        f' {self.clock.describe()})',
                    )
                )
            else:
                waiting.append(held)
        self._held = waiting
        return reports

    def _place(
        self, held: HeldFrame, window: tuple[int, int] | None, now_s: float
    ) -> list[Report]:
        offset = self.clock.offset_ns
        if window is None:
            t0, t1 = exposure_window(held.stamp_ns, held.exposure_ns, self.params.stamp_position)
            window = (t0 - offset, t1 - offset)
        frame = PendingFrame(
            held.image,
            window[0],
            window[1],
            held.stamp_ns - offset,
            held.frame_id,
            held.arrival_s,
            offset,
        )
        reports = self.windower.add_frame(frame, now_s)
        return [self._with_clock_hint(r) if r.kind == 'clock_mismatch' else r for r in reports]

    def _with_clock_hint(self, report: Report) -> Report:
        if self.clock.chosen == 'header':
            hint = (
                "set event_clock:=sensor if the frames are stamped in the event sensor's own time"
            )
        else:
            hint = (
                'set event_clock:=header if the frames come from another camera stamping in '
                'ROS time'
            )
        return report._replace(message=f'{report.message} {self.clock.describe()}: {hint}')

    def _fault(self, kind: str, message: str, count: int = 1) -> Report:
        self.faults[kind] += count
        return Report(kind, message, False)

    def _drop(self, kind: str, message: str) -> Report:
        self.dropped[kind] += 1
        return Report(kind, message, True)


def deblur_window(model: Any, window: Window, events: NDArray, scale: int) -> tuple[NDArray, bool]:
    """The window's sharp frames (N, H * scale, W * scale) from ``model`` and its ``events`` (in
    the frame's grid), and whether they are static: a window without events (its stream went on
    past the exposure, or the frame grid's mapping left none) is answered by ``static_frames``
    without running the model."""
    frame = window.frame
    if events.size == 0:
        return static_frames(model, frame.image, len(window.timestamps_ns), scale), True
    sharp = model.deblur(
        frame.image,
        events,
        exposure=(frame.t0_ns, frame.t1_ns),
        timestamps=window.timestamps_ns,
        scale=scale,
    )
    return sharp, False


def static_frames(model: Any, image: NDArray, count: int, scale: int) -> NDArray[np.float32]:
    """``count`` copies of the blurry frame for an exposure with no events: no pixel's log
    intensity changed by a contrast threshold, so the frame is the best estimate of every instant.
    Taken after the model's read-noise filter (frame_noise.denoise_frame, the target its other
    windows are normalized to, so the output does not flicker between filtered and raw frames)
    and upsampled bicubically above scale 1. A scale the model does not render raises its error,
    as its deblur would. The result is a read-only view: one frame seen ``count`` times."""
    import torch
    import torch.nn.functional as F

    from deblursr_core.frame_noise import denoise_frame

    chosen = model.for_scale(scale) if hasattr(model, 'for_scale') else model
    frame = np.asarray(image, np.float32)
    noise = getattr(chosen, 'frame_noise', 0.0)
    if noise:
        frame = denoise_frame(frame, noise)
    if scale > 1:
        up = F.interpolate(
            torch.from_numpy(np.ascontiguousarray(frame))[None, None],
            scale_factor=int(scale),
            mode='bicubic',
            align_corners=False,
        )
        frame = up[0, 0].clamp_(0.0, 1.0).numpy()
    return np.broadcast_to(frame, (count, *frame.shape))
