"""deblur_node's parameters: one frozen dataclass, the single source of names, defaults,
descriptions and ranges.

The node declares each field as a ROS parameter (with a ParameterDescriptor carrying the
description and range), docs/NODE.md shows ``render_markdown_table()``, and config/deblur_node.yaml
lists the same defaults; tests keep the three in step. Plain Python: no rclpy import here.
"""

from __future__ import annotations

import dataclasses
import difflib
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from deblursr_ros.window import WindowConfig

__all__ = [
    'NodeParams',
    'ParamError',
    'ParamSpec',
    'param_specs',
    'render_markdown_table',
    'unknown_parameters_message',
]


class ParamError(ValueError):
    """A parameter value out of its range or choices: names the parameter, the value and what is
    allowed.
    """


@dataclass(frozen=True)
class ParamSpec:
    name: str
    default: Any
    description: str
    low: float | None = None  # inclusive range for numbers
    high: float | None = None
    choices: tuple[str, ...] | None = None

    @property
    def type_name(self) -> str:
        if isinstance(self.default, tuple):
            return f'double[{len(self.default)}]'
        return {bool: 'bool', int: 'int', float: 'double', str: 'string'}[type(self.default)]

    @property
    def is_array(self) -> bool:
        return isinstance(self.default, tuple)

    @property
    def is_double(self) -> bool:
        """A double or an array of doubles (where an integer given is taken as a double)."""
        return isinstance(self.default, (float, tuple))

    @property
    def constraint(self) -> str:
        if self.choices:
            return ' \\| '.join(f'`{c}`' for c in self.choices)
        if self.low is not None:
            return f'[{_num(self.low)}, {_num(self.high)}]'
        return ''

    def check(self, value: Any) -> Any:
        """The value, coerced to the default's type (int -> float allowed), or ParamError."""
        if isinstance(self.default, tuple):
            return self._check_array(value)
        expected = type(self.default)
        if expected is float and isinstance(value, int) and not isinstance(value, bool):
            value = float(value)
        if type(value) is not expected:
            raise ParamError(
                f'parameter {self.name!r} must be a {self.type_name}, got {value!r} '
                f'({type(value).__name__})'
            )
        if self.choices is not None and value not in self.choices:
            raise ParamError(
                f'parameter {self.name!r} must be one of {", ".join(self.choices)}, got {value!r}'
            )
        if self.low is not None and not (self.low <= value <= self.high):
            raise ParamError(
                f'parameter {self.name!r} must be in [{_num(self.low)}, {_num(self.high)}], got '
                f'{value!r}'
            )
        return value

    def _check_array(self, value: Any) -> tuple[float, ...]:
        """A sequence of ``len(default)`` finite numbers (integers accepted) -> tuple of floats."""
        n = len(self.default)
        iterable = hasattr(value, '__iter__') and not isinstance(value, (str, bytes))
        items = list(value) if iterable else None
        if (
            items is None
            or len(items) != n
            or not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in items)
            or not all(math.isfinite(v) for v in items)
        ):
            raise ParamError(
                f'parameter {self.name!r} must be {n} finite numbers, got {value!r} '
                f'(e.g. -p {self.name}:="[{", ".join(repr(float(v)) for v in self.default)}]")'
            )
        return tuple(float(v) for v in items)


def _num(x: float | None) -> str:
    return f'{x:g}' if isinstance(x, float) else str(x)


def _p(
    default: Any,
    description: str,
    *,
    low: float | None = None,
    high: float | None = None,
    choices: tuple[str, ...] | None = None,
) -> Any:
    return field(
        default=default,
        metadata={'description': description, 'low': low, 'high': high, 'choices': choices},
    )


def parse_size(text: str) -> tuple[int, int] | None:
    """The parameter warm_up_size: 'HxW' -> (H, W), '' -> None."""
    if not text:
        return None
    h, sep, w = text.strip().lower().partition('x')
    if sep and h.isdigit() and w.isdigit() and 0 < int(h) <= 8192 and 0 < int(w) <= 8192:
        return int(h), int(w)
    raise ParamError(
        f"parameter warm_up_size must be 'HxW' (two whole numbers in 1-8192, e.g. 260x346) or "
        f"'', got {text!r}"
    )


@dataclass(frozen=True)
class NodeParams:
    # Inputs
    event_msg_type: str = _p(
        'event_packet',
        'type on ~/events: event_camera_msgs/EventPacket, the legacy event_array_msgs/EventArray '
        '(the same fields: older drivers and bags) or dvs_msgs/EventArray',
        choices=('event_packet', 'event_array', 'dvs'),
    )
    event_qos: str = _p(
        'best_effort',
        'reliability of the ~/events subscription: best_effort matches every driver '
        '(metavision_driver publishes best-effort); reliable matches only reliable publishers '
        '(libcaer_driver)',
        choices=('best_effort', 'reliable'),
    )
    event_queue_depth: int = _p(
        1000, 'history depth of the ~/events subscription (packets)', low=1, high=100000
    )
    event_clock: str = _p(
        'auto',
        'the clock of frames, ~/exposure and outputs: sensor = the decoded event times '
        '(libcaer_driver, rpg_dvs_ros: frames share the sensor clock); header = the event '
        "packets' header clock (metavision_driver decodes to sensor time since the sensor "
        'started, while a frame camera beside it stamps in ROS time), estimated per stream '
        "from the header stamps; auto = sensor where the first packet's header stamp and event "
        'time agree within 1 s, else header',
        choices=('auto', 'sensor', 'header'),
    )
    image_qos: str = _p(
        'reliable',
        'reliability of the ~/image_raw and ~/camera_info subscriptions: reliable (camera '
        'drivers and image_transport publish reliable; measured with 1280x720 mono8 frames at '
        '20 Hz from such a publisher, reliable received 200 of 200, best_effort 60 of 200 at '
        'depth 10: a lost fragment loses the frame) or best_effort (for a best-effort '
        'publisher, which a reliable subscription never matches: the node warns then)',
        choices=('reliable', 'best_effort'),
    )
    image_queue_depth: int = _p(
        10, 'history depth of the ~/image_raw subscription (frames)', low=1, high=1000
    )
    stamp_position: str = _p(
        'mid',
        'what the frame stamp marks in the exposure (the DAVIS drivers stamp mid-exposure)',
        choices=('mid', 'start', 'end'),
    )
    exposure_source: str = _p(
        'auto',
        'exposure window: auto = the latest ~/exposure value once one arrived, else exposure_us; '
        'param = always exposure_us; topic = ~/exposure, warning (and using exposure_us) while '
        'none arrived; trigger = the trigger pulse (evt3 EXT_TRIGGER edges of trigger_channel) '
        'nearest to the frame stamp at stamp_position: the exposure of a frame camera wired to '
        "the event camera's trigger input",
        choices=('auto', 'param', 'topic', 'trigger'),
    )
    exposure_us: int = _p(
        5000,
        'fixed exposure length in microseconds (libcaer_driver aps_exposure default)',
        low=1,
        high=10_000_000,
    )
    trigger_channel: int = _p(
        -1,
        'with exposure_source trigger: the trigger channel id of the exposure signal (evt3 '
        'EXT_TRIGGER id); -1 = edges of any channel',
        low=-1,
        high=15,
    )
    trigger_exposure_start: str = _p(
        'rising',
        'with exposure_source trigger: the edge that opens the exposure (the other one closes '
        'it): rising for an active-high exposure signal, falling for active-low',
        choices=('rising', 'falling'),
    )
    event_to_frame_homography: tuple[float, ...] = _p(
        (1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0),
        'the 3x3 homography (row-major) from event pixel (x, y, 1) to frame pixel coordinates: '
        'events are resampled into the frame grid (other resolutions allowed, events outside '
        "the frame dropped and counted) and the output has the frame camera's size and "
        'frame_id; identity = co-located pixels (DAVIS)',
    )
    # Output
    frames_per_exposure: int = _p(
        14,
        'sharp frames rendered per input frame, uniform over the closed exposure',
        low=1,
        high=1000,
    )
    output_rate_hz: float = _p(
        0.0,
        'if > 0: render on a fixed sensor-time grid at this rate across frames instead of '
        'frames_per_exposure (0 = off)',
        low=0.0,
        high=100000.0,
    )
    output_encoding: str = _p(
        'mono8', 'encoding of ~/sharp/image_raw', choices=('mono8', 'mono16', '32FC1')
    )
    scale: int = _p(
        1,
        'super-resolution factor of the output (1 = sensor size); with a shipped model name, 2 '
        'and 4 are rendered by that model itself, its parameters on the finer grid (model:=default '
        'was trained with x2 ground truth for it), and a scale no shipped model renders is logged '
        'and every window skipped; edi and other checkpoints render any scale (a '
        'super-resolution checkpoint its own)',
        low=1,
        high=8,
    )
    # Model
    model: str = _p(
        'fast',
        'fast (the smaller, faster model), default, edi (the EDI baseline, no weights) or a checkpoint '
        'path',
    )
    device: str = _p('cpu', 'torch device for inference: cpu, cuda or cuda:N')
    warm_up_size: str = _p(
        '',
        "HxW of the camera's frames (260x346 for a DAVIS346): each inference worker runs the "
        'model once at that size at start-up, so that the first window does not build the '
        "per-size kernels (oneDNN's; a first 260 x 346 window of fast took 65 instead of 37 ms, "
        "and a stream's first windows queued behind it); '' = a small size",
    )
    frame_noise: float = _p(
        -1.0,
        "read-noise std of the camera's frames (0-1 units): the integral normalization targets "
        'the frame after a bilateral filter for it, so the noise is not copied into every sharp '
        "frame; -1 = the model's record (the shipped models: estimated from each frame), "
        "0 = off (the paper's)",
        low=-1.0,
        high=0.99,
    )
    contrast_threshold: float = _p(
        0.0,
        "the event camera's contrast threshold (log intensity per event) for a calibrated "
        'sensor, the ON one where contrast_threshold_off differs; 0 = ON and OFF estimated from '
        "each window (their ratio from the polarity counts, then EDI's criterion) and smoothed "
        'over windows (threshold_smoothing); the shipped models take it as input, EDI uses it '
        'as its c (its own estimate: one c)',
        low=0.0,
        high=5.0,
    )
    contrast_threshold_off: float = _p(
        0.0,
        'the OFF contrast threshold where it differs from the ON one (0 = contrast_threshold)',
        low=0.0,
        high=5.0,
    )
    threshold_smoothing: float = _p(
        0.8,
        'weight of the history in the automatic threshold (an average of log c, per polarity, '
        'over consecutive windows; 0 = each window its own estimate); reset when time steps back',
        low=0.0,
        high=0.99,
    )
    threshold_interval: int = _p(
        4,
        'estimate the automatic threshold (and, with frame_noise auto, the read noise) on '
        'every N-th window only, the others using the smoothed value (the estimate is about a '
        "quarter of a fast window; a sensor's threshold does not change between frames); "
        '1 = every window',
        low=1,
        high=1000,
    )
    precision: str = _p(
        'fp32',
        "'bf16': the network under bfloat16 autocast, rendering in float32 (faster on CPUs with "
        'AMX / AVX512-BF16 and on recent GPUs, slower on other CPUs)',
        choices=('fp32', 'bf16'),
    )
    num_threads: int = _p(
        0,
        'torch intra-op threads for inference, in each inference worker, and as many for '
        "OpenCV's filters (0 = torch default: one per core, divided between the inference "
        'workers)',
        low=0,
        high=256,
    )
    inference_workers: int = _p(
        2,
        'windows deblurred at once, each in its own thread (with num_threads torch threads '
        'each); sharp frames are still published in window order. 1 on a single core, or where '
        'the camera driver and other nodes keep the second core busy',
        low=1,
        high=16,
    )
    executor: str = _p(
        'events',
        "the rclpy executor: 'events' (rclpy.experimental.EventsExecutor, written in C++: far "
        "less Python holding the GIL beside the inference worker) or 'single' "
        '(SingleThreadedExecutor)',
        choices=('events', 'single'),
    )
    static_frames: bool = _p(
        True,
        'a frame whose exposure holds no events while the event stream went on past it: publish '
        'it at every render instant (nothing changed by a contrast threshold; after the '
        "model's read-noise filter, bicubic above scale 1) instead of skipping it",
    )
    # Bounds and timing
    window_timeout_s: float = _p(
        0.5,
        'wall time a frame waits for an event past its exposure end before it is deblurred with '
        'the '
        'events so far (with a warning)',
        low=0.001,
        high=60.0,
    )
    max_buffer_events: int = _p(
        5_000_000,
        'most events buffered (13 bytes each); beyond it the oldest are discarded',
        low=1000,
        high=500_000_000,
    )
    max_buffer_duration_s: float = _p(
        2.0, 'most sensor time buffered; must exceed the exposure', low=0.001, high=600.0
    )
    max_pending_frames: int = _p(
        8,
        'most frames waiting for their events; beyond it the oldest is dropped',
        low=1,
        high=1000,
    )
    max_queued_windows: int = _p(
        2,
        'most ready windows waiting for inference; beyond it the oldest is dropped (bounds '
        'latency)',
        low=1,
        high=100,
    )
    time_jump_s: float = _p(
        1.0,
        'a step forwards in event or frame time larger than this is reported as a time jump; '
        'any step backwards (beyond 20 ms of packet reordering) resets the buffers, however short '
        'the recording: a looped bag or a restarted driver',
        low=0.001,
        high=3600.0,
    )
    diagnostics_period_s: float = _p(1.0, 'period of /diagnostics messages', low=0.05, high=60.0)
    log_throttle_s: float = _p(
        5.0,
        'each kind of fault is logged at most once per this many seconds',
        low=0.0,
        high=3600.0,
    )

    def __post_init__(self) -> None:
        for spec in param_specs():
            object.__setattr__(self, spec.name, spec.check(getattr(self, spec.name)))
        from deblursr_ros.homography import HomographyError, check_homography

        try:
            check_homography(self.event_to_frame_homography)
        except HomographyError as error:
            raise ParamError(f'parameter event_to_frame_homography: {error}') from None
        parse_size(self.warm_up_size)  # raises a ParamError that names it

    @classmethod
    def from_mapping(cls, values: Mapping[str, Any]) -> NodeParams:
        """Build from {name: value}; an unknown name is an error (a typo must not be silently
        ignored).
        """
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(values) - names)
        if unknown:
            raise ParamError(unknown_parameters_message(unknown, names))
        return cls(**dict(values))

    def window_config(self) -> WindowConfig:
        """The window logic's settings, as the node and the offline tool both build them."""
        from deblursr_ros.window import WindowConfig

        return WindowConfig(
            frames_per_exposure=self.frames_per_exposure,
            output_rate_hz=self.output_rate_hz,
            max_events=self.max_buffer_events,
            max_duration_ns=round(self.max_buffer_duration_s * 1e9),
            max_pending=self.max_pending_frames,
            timeout_s=self.window_timeout_s,
            time_jump_ns=round(self.time_jump_s * 1e9),
            static_frames=self.static_frames,
        )


def unknown_parameters_message(unknown: list[str], names: set[str]) -> str:
    """'unknown parameter 'modle' (did you mean 'model'?) ...': each unknown name with the
    closest valid one."""
    parts = []
    for name in unknown:
        close = difflib.get_close_matches(name, sorted(names), n=1, cutoff=0.5)
        parts.append(f'{name!r}' + (f' (did you mean {close[0]!r}?)' if close else ''))
    plural = 's' if len(unknown) > 1 else ''
    return (
        f'unknown parameter{plural} {", ".join(parts)}: a misspelled parameter would be ignored, '
        f'so the node does not start; its parameters are {", ".join(sorted(names))}'
    )


def param_specs() -> tuple[ParamSpec, ...]:
    """Every parameter, in declaration order."""
    return tuple(
        ParamSpec(
            f.name,
            f.default,
            f.metadata['description'],
            f.metadata['low'],
            f.metadata['high'],
            f.metadata['choices'],
        )
        for f in dataclasses.fields(NodeParams)
    )


def render_markdown_table() -> str:
    """The parameter table of docs/NODE.md (and the README)."""
    lines = ['| parameter | type | default | allowed | description |', '|---|---|---|---|---|']
    for spec in param_specs():
        if isinstance(spec.default, str):
            default = f"`'{spec.default}'`"
        elif isinstance(spec.default, tuple):
            default = '`[' + ', '.join(_num(v) for v in spec.default) + ']`'
        else:
            default = f'`{spec.default}`'

        lines.append(
            f'| `{spec.name}` | {spec.type_name} | {default} | {spec.constraint} | '
            f'{spec.description} |'
        )
    return '\n'.join(lines) + '\n'
