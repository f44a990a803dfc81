"""Exposure windows over a live event stream: a bounded event buffer keyed by sensor time, the
frames waiting for their events, and the drop policy. Plain Python and numpy (no rclpy), so it is
tested without ROS.

A frame stamped ``stamp_ns`` with exposure ``exposure_ns`` covers the closed window ``[t0, t1]``.
The window is ready once an event with ``t > t1`` has arrived (the event stream is time-ordered, so
nothing more can fall in it), or, failing that, ``timeout_s`` of wall time after the frame arrived.
Memory stays bounded: the buffer keeps at most ``max_events`` events and ``max_duration_ns`` of
sensor time, at most ``max_pending`` frames wait, and ready windows go through a
``DropOldestQueue``. Everything dropped is counted by reason.
"""

from __future__ import annotations

import collections
import itertools
import threading
import zlib
from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import Generic, NamedTuple, TypeVar

import numpy as np
from numpy.typing import NDArray

from deblursr_core.events import time_index

__all__ = [
    'REORDER_NS',
    'STAMP_POSITIONS',
    'DropOldestQueue',
    'EventBuffer',
    'FixedRateClock',
    'PendingFrame',
    'RateMeter',
    'Report',
    'RollingStats',
    'Window',
    'WindowConfig',
    'Windower',
    'exposure_window',
    'render_timestamps',
]

STAMP_POSITIONS: tuple[str, ...] = ('mid', 'start', 'end')
_SMALL_CHUNK = 65536  # packets smaller than this are merged, so the buffer holds few chunks
_MERGE_RUN = 16  # ... once this many small ones are in a row; then the merged one with the chunk
# before it while that is no larger and the two fit in _SMALL_CHUNK (a binary counter: each event
# copied about log2(_SMALL_CHUNK / (16 x packet size)) times; merged into one growing chunk
# instead, a DAVIS346's 39-event packets cost 53-87 us each in copies with 2 s of them buffered,
# merged by doubling 14-16 us: bench/bench_buffer.py)
_RECENT_SIGNATURES = 64  # duplicate packets are recognised among this many recent ones
# Packets of one publisher arrive in order (DDS keeps a writer's order); evt3 times may step back
# a few ms where the sensor's TIME_HIGH jitters. Anything further back is a new stream.
REORDER_NS = 20_000_000
_EVENTS_RECENT_S = 2.0  # events that came within this wall time count as flowing

T = TypeVar('T')


def exposure_window(stamp_ns: int, exposure_ns: int, stamp_position: str) -> tuple[int, int]:
    """The closed exposure ``(t0_ns, t1_ns)`` of a frame whose stamp is at ``stamp_position`` of
    it.

    DAVIS drivers (libcaer_driver, rpg_dvs_ros) stamp frames at mid-exposure: ``t0 = stamp -
    exposure / 2``.
    """
    if exposure_ns <= 0:
        raise ValueError(f'exposure must be positive, got {exposure_ns} ns')
    if stamp_position == 'mid':
        t0 = int(stamp_ns) - int(exposure_ns) // 2
    elif stamp_position == 'start':
        t0 = int(stamp_ns)
    elif stamp_position == 'end':
        t0 = int(stamp_ns) - int(exposure_ns)
    else:
        raise ValueError(
            f'stamp_position must be one of {", ".join(STAMP_POSITIONS)}, got {stamp_position!r}'
        )
    return t0, t0 + int(exposure_ns)


def render_timestamps(t0_ns: int, t1_ns: int, count: int) -> NDArray[np.int64]:
    """``count`` integer timestamps uniform over the closed interval ``[t0, t1]`` (both ends
    included).

    A single timestamp is the middle of the exposure. Exact integer arithmetic: the ends are hit
    exactly.
    """
    if count < 1:
        raise ValueError(f'count must be at least 1, got {count}')
    if t1_ns <= t0_ns:
        raise ValueError(f'expected t1 > t0, got t0={t0_ns} t1={t1_ns}')
    if count == 1:
        return np.array([(t0_ns + t1_ns) // 2], np.int64)
    k = np.arange(count, dtype=np.int64)
    return np.int64(t0_ns) + (np.int64(t1_ns - t0_ns) * k) // np.int64(count - 1)


class FixedRateClock:
    """Output timestamps on a fixed grid ``k * period`` across frames, each emitted once.

    ``timestamps(t0, t1)`` gives the grid points in ``[t0, t1]`` later than any already given, so
    overlapping windows never render the same instant twice.
    """

    def __init__(self, rate_hz: float) -> None:
        if not rate_hz > 0:
            raise ValueError(f'rate_hz must be positive, got {rate_hz}')
        self.period_ns = max(1, round(1e9 / rate_hz))
        self._last_ns: int | None = None

    def timestamps(self, t0_ns: int, t1_ns: int) -> NDArray[np.int64]:
        start = t0_ns if self._last_ns is None else max(t0_ns, self._last_ns + 1)
        first = -(-start // self.period_ns)  # ceil division
        last = t1_ns // self.period_ns
        if last < first:
            return np.empty(0, np.int64)
        stamps = np.arange(first, last + 1, dtype=np.int64) * np.int64(self.period_ns)
        self._last_ns = int(stamps[-1])
        return stamps

    def reset(self) -> None:
        self._last_ns = None


class EventBuffer:
    """Events kept in time-sorted chunks (one per packet), bounded in count and in sensor-time
    span.

    Chunks may arrive out of order (a late or reordered packet); ``slice`` still returns sorted
    events. ``complete_from_ns`` is the time from which every event that arrived is still held: a
    window starting before it may have lost events to the bounds.
    """

    def __init__(self, max_events: int, max_duration_ns: int) -> None:
        if max_events < 1 or max_duration_ns < 1:
            raise ValueError(
                f'buffer bounds must be positive, got max_events={max_events} '
                f'max_duration_ns={max_duration_ns}'
            )
        self.max_events = int(max_events)
        self.max_duration_ns = int(max_duration_ns)
        self.clear()

    def clear(self) -> None:
        self._chunks: list[np.ndarray] = []
        self._fresh = 0  # trailing small chunks added since the last merge
        self._count = 0
        self._ordered = True  # every chunk starts at or after the previous one's end
        self.newest_ns: int | None = None
        self.complete_from_ns: int | None = None

    def __len__(self) -> int:
        return self._count

    @property
    def chunk_count(self) -> int:
        return len(self._chunks)

    def add(self, events: np.ndarray) -> int:
        """Append a chunk (sorted here if it is not); returns how many events the bounds then
        discarded.
        """
        if len(events) == 0:
            return 0
        t = events['t']
        if not np.all(t[1:] >= t[:-1]):
            events = events[np.argsort(t, kind='stable')]
            t = events['t']
        if self._chunks and int(t[0]) < int(self._chunks[-1]['t'][-1]):
            self._ordered = False
        self._chunks.append(events)
        self._count += len(events)
        self.newest_ns = int(t[-1]) if self.newest_ns is None else max(self.newest_ns, int(t[-1]))
        self._fresh = self._fresh + 1 if len(events) < _SMALL_CHUNK else 0
        if self._fresh >= _MERGE_RUN:
            self._merge_tail(self._fresh)
        return self._enforce_bounds()

    def slice(self, t0_ns: int, t1_ns: int) -> np.ndarray:
        """A sorted copy of the events with ``t0 <= t <= t1``."""
        pieces = []
        for chunk in self._chunks:
            t = chunk['t']
            if int(t[0]) > t1_ns or int(t[-1]) < t0_ns:
                continue
            lo = time_index(t, t0_ns, 'left')
            hi = time_index(t, t1_ns, 'right', lo)
            if hi > lo:
                pieces.append(chunk[lo:hi])
        if not pieces:
            dtype = self._chunks[0].dtype if self._chunks else np.dtype([('t', '<i8')])
            return np.empty(0, dtype)
        out = np.concatenate(pieces)
        if not self._ordered and len(pieces) > 1:
            out = out[np.argsort(out['t'], kind='stable')]
        return out

    def trim_before(self, t_ns: int) -> int:
        """Discard the events with ``t < t_ns``; returns how many were discarded.

        A partly discarded chunk is kept as a view: its memory is freed with the rest of it, so at
        most one chunk's worth is held beyond the bounds.
        """
        kept, dropped = [], 0
        for i, chunk in enumerate(self._chunks):
            t = chunk['t']
            if self._ordered and int(t[0]) >= t_ns:
                kept.extend(self._chunks[i:])  # in order: nothing later is older
                break
            if int(t[-1]) < t_ns:
                dropped += len(chunk)
            elif int(t[0]) < t_ns:
                lo = time_index(t, t_ns, 'left')
                dropped += lo
                kept.append(chunk[lo:])
            else:
                kept.append(chunk)
        self._chunks = kept
        self._fresh = min(self._fresh, len(kept))
        self._count -= dropped
        if dropped:
            self._raise_complete_from(t_ns)
        return dropped

    def _raise_complete_from(self, t_ns: int) -> None:
        if self.complete_from_ns is None or t_ns > self.complete_from_ns:
            self.complete_from_ns = t_ns

    def _enforce_bounds(self) -> int:
        assert self.newest_ns is not None
        dropped = self.trim_before(self.newest_ns - self.max_duration_ns)
        while self._count > self.max_events:
            excess = self._count - self.max_events
            oldest = self._chunks[0]
            if len(oldest) <= excess:
                self._chunks.pop(0)
                self._fresh = min(self._fresh, len(self._chunks))
                self._count -= len(oldest)
                dropped += len(oldest)
                cut = int(oldest['t'][-1]) + 1
            else:
                self._chunks[0] = oldest[excess:]
                self._count -= excess
                dropped += excess
                cut = int(self._chunks[0]['t'][0])
            self._raise_complete_from(cut)
        return dropped

    def _merge_tail(self, count: int) -> None:
        """Merge the last ``count`` chunks into one sorted chunk, then it with the chunk before
        it while that one is no larger and the two hold at most _SMALL_CHUNK events (small
        packets, merged by doubling)."""
        self._merge_last(count)
        chunks = self._chunks
        while (
            len(chunks) > 1
            and len(chunks[-2]) <= len(chunks[-1])
            and len(chunks[-2]) + len(chunks[-1]) <= _SMALL_CHUNK
        ):
            self._merge_last(2)
        self._fresh = 0
        # merging neighbours keeps chunks in order; out of order, the merge may have sorted it
        if not self._ordered:
            self._ordered = all(
                int(b['t'][0]) >= int(a['t'][-1]) for a, b in itertools.pairwise(chunks)
            )

    def _merge_last(self, count: int) -> None:
        tail = self._chunks[-count:]
        # as bytes: numpy concatenates structured arrays field by field, and promotes their
        # dtypes once per array (10 us each)
        merged = np.concatenate([np.ascontiguousarray(c).view(np.uint8) for c in tail])
        merged = merged.view(tail[0].dtype)
        if any(int(b['t'][0]) < int(a['t'][-1]) for a, b in itertools.pairwise(tail)):
            merged = merged[np.argsort(merged['t'], kind='stable')]
        self._chunks[-count:] = [merged]


@dataclass(frozen=True)
class PendingFrame:
    """A frame waiting for the events of its exposure ``[t0_ns, t1_ns]``."""

    image: NDArray[np.float32]  # (H, W) luminance in [0, 1]
    t0_ns: int
    t1_ns: int
    stamp_ns: int
    frame_id: str = ''
    arrival_s: float = 0.0  # monotonic wall time it arrived
    offset_ns: int = 0  # event clock -> the frame's own clock (output stamps are in it)


@dataclass(frozen=True)
class Window:
    """A frame with the events of its exposure and the instants to render, ready for the model."""

    frame: PendingFrame
    events: np.ndarray  # EVENT_DTYPE, sorted, t0 <= t <= t1
    timestamps_ns: NDArray[np.int64]  # render instants, event clock
    timed_out: bool
    ready_s: float

    @property
    def output_stamps_ns(self) -> NDArray[np.int64]:
        """The render instants in the frame's clock: the stamps of the sharp frames."""
        return self.timestamps_ns + np.int64(self.frame.offset_ns)


class Report(NamedTuple):
    """Something worth a log line: ``kind`` names it (a diagnostics key), ``dropped`` says a window
    was lost.
    """

    kind: str
    message: str
    dropped: bool = False


@dataclass(frozen=True)
class WindowConfig:
    frames_per_exposure: int = 14
    output_rate_hz: float = 0.0  # > 0: a fixed output grid across frames instead of N per frame
    max_events: int = 5_000_000  # 13 bytes each: 65 MB
    max_duration_ns: int = 2_000_000_000
    max_pending: int = 8  # frames waiting for their events
    timeout_s: float = 0.5  # wall time a frame waits for events past its end
    time_jump_ns: int = 1_000_000_000  # a step forwards larger than this is reported
    # a window with no events whose stream went on past it is served (static), not dropped
    static_frames: bool = True
    # A step backwards larger than this resets the stream (a looped bag, a restarted driver);
    # smaller ones are packets out of order, merged in time order.
    reorder_ns: int = REORDER_NS


@dataclass
class Windower:
    """Turns events and frames into ready windows; counts every fault and drop by kind."""

    config: WindowConfig = field(default_factory=WindowConfig)

    def __post_init__(self) -> None:
        cfg = self.config
        self.buffer = EventBuffer(cfg.max_events, cfg.max_duration_ns)
        self.clock = FixedRateClock(cfg.output_rate_hz) if cfg.output_rate_hz > 0 else None
        self.pending: list[PendingFrame] = []
        self.faults: collections.Counter[str] = (
            collections.Counter()
        )  # anomalies, windows still served
        self.dropped: collections.Counter[str] = collections.Counter()  # windows lost, by reason
        self.events_in = 0
        self.frames_in = 0
        self._ready: list[Window] = []
        self._signatures: collections.deque[tuple[int, int, int, int]] = collections.deque()
        self._last_frame_t1: int | None = None
        self._last_taken_t1: int | None = None
        self._last_events_s = float('-inf')
        self.last_clock_gap_ns: int | None = None

    # -- inputs -----------------------------------------------------------------------------------
    def add_events(
        self, events: np.ndarray, now_s: float, restarted: bool = False
    ) -> list[Report]:
        """Buffer a decoded packet (any order); returns the faults it revealed. ``restarted``:
        the packet's stream is known to have started again (its sequence number or header stamp
        went back), so any step back in time resets, not only one beyond ``reorder_ns``."""
        reports: list[Report] = []
        if len(events) == 0:
            return reports
        t = events['t']
        t_min, t_max = int(t.min()), int(t.max())
        newest = self.buffer.newest_ns
        back = 0 if restarted else self.config.reorder_ns
        # Before the duplicate check: a short looped bag repeats its first packets exactly.
        if newest is not None and t_min < newest - back:
            reports += self.reset(
                'time_jump_backward',
                f'event time jumped backwards by {(newest - t_min) / 1e9:.3f} s (a looped bag or '
                'a restarted camera): cleared the buffer and the waiting frames',
            )
            newest = None
        signature = (len(events), t_min, t_max, zlib.crc32(np.ascontiguousarray(events).data))
        if signature in self._signatures:
            return [
                *reports,
                self._fault(
                    'duplicate_events',
                    f'dropped a duplicate packet of {len(events)} events '
                    f'at t={t_min} ns (the same packet was received twice)',
                ),
            ]
        self._remember(signature)
        if newest is not None and t_min > newest + self.config.time_jump_ns:
            reports.append(
                self._fault(
                    'time_jump_forward',
                    f'event time jumped forwards by {(t_min - newest) / 1e9:.3f} s',
                )
            )
        if self._last_taken_t1 is not None and t_min <= self._last_taken_t1:
            reports.append(
                self._fault(
                    'late_events',
                    f'{int((t <= self._last_taken_t1).sum())} events arrived after their window '
                    'was processed (packets out of order)',
                )
            )
        self.events_in += len(events)
        self._last_events_s = now_s
        self.buffer.add(events)
        # Collect what is ready before the bounds can discard events of a ready window.
        self._collect(now_s, reports)
        return reports + self._check_complete()

    def add_frame(self, frame: PendingFrame, now_s: float) -> list[Report]:
        """Queue a frame; returns the faults (a refused frame is a dropped window)."""
        self.frames_in += 1
        reports: list[Report] = []
        back = self.config.reorder_ns
        if self._last_frame_t1 is not None and frame.t1_ns < self._last_frame_t1 - back:
            reports += self.reset(
                'time_jump_backward',
                f'frame time jumped backwards by {(self._last_frame_t1 - frame.t1_ns) / 1e9:.3f} '
                's (a looped '
                'bag or a restarted camera): cleared the buffer and the waiting frames',
            )
        if any(p.t0_ns == frame.t0_ns and p.t1_ns == frame.t1_ns for p in self.pending) or (
            self._last_taken_t1 is not None and frame.t1_ns == self._last_taken_t1
        ):
            return [
                *reports,
                self._drop(
                    'duplicate_frame', f'dropped a duplicate frame stamped {frame.stamp_ns} ns'
                ),
            ]
        mismatch = self._clock_gap(frame, now_s)
        if mismatch is not None:
            return [*reports, mismatch]
        complete = self.buffer.complete_from_ns
        if complete is not None and frame.t0_ns < complete:
            newest = self.buffer.newest_ns or 0
            return [
                *reports,
                self._drop(
                    'frame_too_old',
                    f'frame exposure starts at {frame.t0_ns} ns, '
                    f'{(newest - frame.t0_ns) / 1e9:.3f} s before the '
                    'newest event and before the oldest buffered one: its events are gone (frames '
                    'stamped in '
                    'another clock than the events? or raise max_buffer_duration_s)',
                ),
            ]
        self._last_frame_t1 = frame.t1_ns
        self.pending.append(frame)
        self.pending.sort(key=lambda p: p.t1_ns)
        while len(self.pending) > self.config.max_pending:
            old = self.pending.pop(0)
            reports.append(
                self._drop(
                    'pending_overflow',
                    f'{self.config.max_pending} frames were already waiting for events: '
                    f'dropped the oldest (stamp {old.stamp_ns} ns)',
                )
            )
        self._collect(now_s, reports)
        return reports

    def pop_ready(self, now_s: float) -> tuple[list[Window], list[Report]]:
        """The windows ready now (events past their end, or timed out), oldest first, and any
        faults.
        """
        reports: list[Report] = []
        self._collect(now_s, reports)
        ready, self._ready = self._ready, []
        return ready, reports

    def reset(self, kind: str, message: str) -> list[Report]:
        """Forget the buffer, the waiting frames and the stream's history (after a time jump)."""
        lost = len(self.pending) + len(self._ready)
        self.buffer.clear()
        self.pending, self._ready = [], []
        self._signatures.clear()
        self._last_frame_t1 = self._last_taken_t1 = None
        if self.clock is not None:
            self.clock.reset()
        if lost:
            self.dropped['time_jump'] += lost
        return [self._fault(kind, message + (f' ({lost} windows dropped)' if lost else ''))]

    # -- internals --------------------------------------------------------------------------------
    def _clock_gap(self, frame: PendingFrame, now_s: float) -> Report | None:
        """A dropped-window report when the frame lies far outside the flowing event stream:
        further than the buffer holds and than a time jump (frames and events in different
        clocks). ``last_clock_gap_ns`` keeps the gap (frame - events) for diagnostics."""
        newest = self.buffer.newest_ns
        if newest is None or now_s - self._last_events_s > _EVENTS_RECENT_S:
            return None  # no events flowing: the frame waits and times out (no_events)
        limit = max(self.config.max_duration_ns, self.config.time_jump_ns)
        if frame.t0_ns > newest + limit:
            gap = frame.t0_ns - newest
            where = 'ahead of'
        elif frame.t1_ns < newest - limit:
            gap = frame.t1_ns - newest
            where = 'behind'
        else:
            return None
        self.last_clock_gap_ns = gap
        return self._drop(
            'clock_mismatch',
            f'frames are {abs(gap) / 1e9:.4g} s {where} the events (frame exposure '
            f'[{frame.t0_ns}, {frame.t1_ns}] ns, newest event {newest} ns): different clocks?',
        )

    def _collect(self, now_s: float, reports: list[Report]) -> None:
        newest = self.buffer.newest_ns
        waiting = []
        for frame in self.pending:
            complete = newest is not None and newest > frame.t1_ns
            timed_out = not complete and now_s - frame.arrival_s > self.config.timeout_s
            if complete or timed_out:
                self._take(frame, timed_out, now_s, reports)
            else:
                waiting.append(frame)
        self.pending = waiting

    def _take(
        self, frame: PendingFrame, timed_out: bool, now_s: float, reports: list[Report]
    ) -> None:
        events = self.buffer.slice(frame.t0_ns, frame.t1_ns)
        if self._last_taken_t1 is None or frame.t1_ns > self._last_taken_t1:
            self._last_taken_t1 = frame.t1_ns
        if len(events) == 0 and not (self.config.static_frames and not timed_out):
            why = (
                'no events arrived within window_timeout_s (is the event topic connected?)'
                if timed_out
                else 'the event stream has none in its exposure'
            )
            reports.append(
                self._drop('no_events', f'skipped the frame stamped {frame.stamp_ns} ns: {why}')
            )
            return
        if timed_out:
            reports.append(
                self._fault(
                    'window_timeout',
                    f'no event past the end of the frame stamped {frame.stamp_ns} ns arrived '
                    f'within {self.config.timeout_s} s: deblurring it with the {len(events)} '
                    'events so far',
                )
            )
        if self.clock is not None:
            # The grid is on the output clock (the frame's), the windows on the event clock.
            offset = frame.offset_ns
            stamps = self.clock.timestamps(frame.t0_ns + offset, frame.t1_ns + offset) - offset
            if len(stamps) == 0:
                return  # no output instant falls in this exposure: nothing to render, nothing lost
        else:
            stamps = render_timestamps(frame.t0_ns, frame.t1_ns, self.config.frames_per_exposure)
        self._ready.append(Window(frame, events, stamps, timed_out, now_s))

    def _check_complete(self) -> list[Report]:
        complete = self.buffer.complete_from_ns
        if complete is None:
            return []
        reports, kept = [], []
        for frame in self.pending:
            if frame.t0_ns < complete:
                reports.append(
                    self._drop(
                        'buffer_overflow',
                        f'the event buffer discarded events of the frame stamped '
                        f'{frame.stamp_ns} ns (bound: {self.config.max_events} events, '
                        f'{self.config.max_duration_ns / 1e9} s): raise max_buffer_events or the '
                        'exposure is '
                        'too long',
                    )
                )
            else:
                kept.append(frame)
        self.pending = kept
        return reports

    def _remember(self, signature: tuple[int, int, int, int]) -> None:
        self._signatures.append(signature)
        if len(self._signatures) > _RECENT_SIGNATURES:
            self._signatures.popleft()

    def _fault(self, kind: str, message: str) -> Report:
        self.faults[kind] += 1
        return Report(kind, message, False)

    def _drop(self, kind: str, message: str) -> Report:
        self.dropped[kind] += 1
        return Report(kind, message, True)


class DropOldestQueue(Generic[T]):
    """A thread-safe bounded queue: putting into a full queue discards (and returns) the oldest
    item.

    Between the executor's callbacks and the inference worker, so a slow model bounds latency
    instead of letting work pile up.
    """

    def __init__(self, maxlen: int) -> None:
        if maxlen < 1:
            raise ValueError(f'maxlen must be at least 1, got {maxlen}')
        self._items: collections.deque[T] = collections.deque()
        self._maxlen = maxlen
        self._cond = threading.Condition()
        self._closed = False

    def put(self, item: T) -> T | None:
        with self._cond:
            dropped = self._items.popleft() if len(self._items) >= self._maxlen else None
            self._items.append(item)
            self._cond.notify()
            return dropped

    def get(self, timeout: float | None = None) -> T | None:
        """The oldest item, or None after ``timeout`` seconds or once closed."""
        with self._cond:
            if not self._cond.wait_for(lambda: self._items or self._closed, timeout):
                return None
            return self._items.popleft() if self._items else None

    def close(self) -> None:
        with self._cond:
            self._closed = True
            self._cond.notify_all()

    def __len__(self) -> int:
        with self._cond:
            return len(self._items)


class RollingStats:
    """Percentiles over the last ``maxlen`` samples (thread-safe)."""

    def __init__(self, maxlen: int = 1000) -> None:
        self._samples: collections.deque[float] = collections.deque(maxlen=maxlen)
        self._lock = threading.Lock()

    def add(self, value: float) -> None:
        with self._lock:
            self._samples.append(float(value))

    def percentiles(self, qs: Iterable[float]) -> list[float]:
        with self._lock:
            data = np.array(self._samples)
        qs = list(qs)
        if data.size == 0:
            return [float('nan')] * len(qs)
        return [float(v) for v in np.percentile(data, qs)]

    def __len__(self) -> int:
        return len(self._samples)


class RateMeter:
    """Counts per second over the interval since the last ``rate`` call (thread-safe)."""

    def __init__(self, now_s: float) -> None:
        self._count = 0
        self._since = now_s
        self._lock = threading.Lock()

    def add(self, count: int = 1) -> None:
        with self._lock:
            self._count += count

    def rate(self, now_s: float) -> float:
        with self._lock:
            elapsed = now_s - self._since
            value = self._count / elapsed if elapsed > 0 else 0.0
            self._count, self._since = 0, now_s
            return value
