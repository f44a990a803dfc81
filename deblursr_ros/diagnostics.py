"""deblur_node's /diagnostics content, as a pure function of a snapshot of its state: three
statuses (input, windows, inference) with their levels, messages and values. Plain Python, no
ROS (ros_msgs.make_diagnostics turns the statuses into a DiagnosticArray).

Levels: WARN when a fault or a dropped window happened since the previous message (the kinds are
in the message), when there is no input at all, or when one input is silent while the other
flows; OK otherwise. Values are numbers or words, never NaN: a figure with nothing measured yet
(latency before the first window) reads ``n/a``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field

__all__ = [
    'NOT_MEASURED',
    'DiagnosticsSnapshot',
    'StatusEntry',
    'build_statuses',
    'input_silence',
    'new_problems',
]

NOT_MEASURED = 'n/a'


@dataclass(frozen=True)
class StatusEntry:
    name: str
    level: str  # ok | warn | error
    message: str
    values: Mapping[str, object] = field(default_factory=dict)


@dataclass(frozen=True)
class DiagnosticsSnapshot:
    """What the node knows at one instant (times: monotonic seconds; -inf = never)."""

    now_s: float
    started_s: float
    silence_s: float  # an input quiet for this long is silent
    last_events_s: float
    last_frames_s: float
    rates: Mapping[str, float]  # events, event_packets, frames (per second)
    faults: Mapping[str, int]
    dropped: Mapping[str, int]
    seen_before: Mapping[str, int]  # fault/dropped counts at the previous message
    events_total: int = 0
    frames_received: int = 0
    frames_accepted: int = 0
    frames_lost: int = 0
    sensor: tuple[int, int] | None = None  # (H, W)
    exposure_us: int | str = 0
    events_out_of_sensor: int = 0
    events_outside_frame: int = 0
    events_unsampled: int = 0
    clock_mode: str = 'auto'
    clock_chosen: str | None = None
    clock_offset_ns: int = 0
    header_minus_event_ns: int | None = None
    frames_minus_events_ns: int | None = None
    windows_processed: int = 0
    windows_static: int = 0  # processed without the model: no events in the exposure
    frames_published: int = 0
    pending_frames: int = 0
    buffered_events: int = 0
    latency_s: tuple[float, float] = (math.nan, math.nan)  # p50, p99
    inference_s: tuple[float, float] = (math.nan, math.nan)
    queue_depth: int = 0
    queue_max: int = 0
    model: str = ''
    device: str = ''
    precision: str = ''
    extra_input: Mapping[str, object] = field(default_factory=dict)
    threshold: Mapping[str, object] = field(default_factory=dict)  # model_loading.threshold_report


def counted(faults: Mapping[str, int], dropped: Mapping[str, int]) -> dict[str, int]:
    """{'fault <kind>': n, 'dropped <kind>': n}: the keys ``new_problems`` compares."""
    return {
        **{f'fault {k}': int(v) for k, v in faults.items()},
        **{f'dropped {k}': int(v) for k, v in dropped.items()},
    }


def new_problems(now: Mapping[str, int], before: Mapping[str, int]) -> list[str]:
    """The kinds whose count grew since the previous message, sorted."""
    return sorted(k for k, n in now.items() if n > before.get(k, 0))


def input_silence(s: DiagnosticsSnapshot) -> str | None:
    """'no input', 'events without frames', 'frames without events' or None."""
    events = s.now_s - s.last_events_s < s.silence_s
    frames = s.now_s - s.last_frames_s < s.silence_s
    if events and not frames:
        return 'events without frames'
    if frames and not events:
        return 'frames without events'
    if not events and not frames and s.now_s - s.started_s >= s.silence_s:
        return 'no input'
    return None


def _ms(seconds: float) -> float | str:
    return seconds * 1e3 if math.isfinite(seconds) else NOT_MEASURED


def _seconds(ns: int | None) -> float | str:
    return NOT_MEASURED if ns is None else ns / 1e9


def build_statuses(s: DiagnosticsSnapshot) -> tuple[list[StatusEntry], dict[str, int]]:
    """The three statuses, and the counts to pass as ``seen_before`` next time."""
    counts = counted(s.faults, s.dropped)
    new = new_problems(counts, s.seen_before)
    silence = input_silence(s)
    input_values: dict[str, object] = {
        'events_per_s': s.rates.get('events', 0.0),
        'event_packets_per_s': s.rates.get('event_packets', 0.0),
        'frames_per_s': s.rates.get('frames', 0.0),
        'events_total': s.events_total,
        'frames_received': s.frames_received,
        'frames_accepted': s.frames_accepted,
        'frames_lost': s.frames_lost,
        'sensor': f'{s.sensor[1]}x{s.sensor[0]}' if s.sensor else 'unknown',
        'exposure_us': s.exposure_us,
        'event_clock': s.clock_mode
        + (f' ({s.clock_chosen})' if s.clock_mode == 'auto' and s.clock_chosen else ''),
        'clock_offset_s': s.clock_offset_ns / 1e9,
        'header_minus_event_s': _seconds(s.header_minus_event_ns),
        'frames_minus_events_s': _seconds(s.frames_minus_events_ns),
        'events_out_of_sensor': s.events_out_of_sensor,
        'events_outside_frame': s.events_outside_frame,
        'events_unsampled': s.events_unsampled,
        **s.extra_input,
        **{f'fault_{k}': v for k, v in sorted(s.faults.items())},
    }
    window_values: dict[str, object] = {
        'windows_processed': s.windows_processed,
        'windows_static': s.windows_static,
        'frames_published': s.frames_published,
        'windows_dropped': sum(s.dropped.values()),
        **{f'dropped_{k}': v for k, v in sorted(s.dropped.items())},
        'pending_frames': s.pending_frames,
        'buffered_events': s.buffered_events,
    }
    inference_values: dict[str, object] = {
        'model': s.model,
        'device': s.device,
        'precision': s.precision,
        'latency_p50_ms': _ms(s.latency_s[0]),
        'latency_p99_ms': _ms(s.latency_s[1]),
        'inference_p50_ms': _ms(s.inference_s[0]),
        'inference_p99_ms': _ms(s.inference_s[1]),
        'queue_depth': s.queue_depth,
        'queue_max': s.queue_max,
        **(s.threshold or {'contrast_threshold_source': NOT_MEASURED}),
    }
    input_problems = ([silence] if silence else []) + [k for k in new if k.startswith('fault')]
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
    return entries, counts
