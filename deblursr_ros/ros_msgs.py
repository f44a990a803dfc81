"""Small builders of rclpy messages for deblur_node: Image, scaled CameraInfo, diagnostics,
parameter descriptors.

Images are filled with ``msg.data = bytes``: assigning an ndarray to a uint8[] field copies element
by element (about 1000x slower: 5.6 ms against 0.007 ms for 346x260 mono8, measured). The node
publishes its images serialized (``serialize_image``): rclpy's conversion of an Image message to
C and its serialization hold the GIL; a window's 14 images at 346 x 260 mono8 took 1.96 ms to
publish as messages against 1.54 as bytes, to a subscriber in another process
(``bench/bench_node_gil.py``).
"""

from __future__ import annotations

import math
import struct
from collections.abc import Iterable

from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
from sensor_msgs.msg import CameraInfo, Image

from deblursr_ros.diagnostics import StatusEntry
from deblursr_ros.images import ImageFields
from deblursr_ros.params import ParamSpec

__all__ = [
    'StatusEntry',
    'make_diagnostics',
    'make_image',
    'ns_to_time',
    'parameter_descriptor',
    'scale_camera_info',
    'serialize_image',
    'time_to_ns',
]

_LEVELS = {
    'ok': DiagnosticStatus.OK,
    'warn': DiagnosticStatus.WARN,
    'error': DiagnosticStatus.ERROR,
}


def ns_to_time(t_ns: int) -> Time:
    """builtin_interfaces/Time from integer nanoseconds (exact, also for negative times)."""
    sec, nanosec = divmod(int(t_ns), 1_000_000_000)
    return Time(sec=sec, nanosec=nanosec)


def time_to_ns(stamp: Time) -> int:
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def make_image(fields: ImageFields, stamp_ns: int, frame_id: str) -> Image:
    msg = Image(
        height=fields.height,
        width=fields.width,
        encoding=fields.encoding,
        is_bigendian=fields.is_bigendian,
        step=fields.step,
    )
    msg.header.stamp = ns_to_time(stamp_ns)
    msg.header.frame_id = frame_id
    msg.data = fields.data
    return msg


def _cdr_string(value: str) -> bytes:
    """A CDR string (at a 4-aligned offset): its length with the NUL, its UTF-8 bytes, the NUL."""
    raw = value.encode('utf-8')
    return struct.pack('<I', len(raw) + 1) + raw + b'\0'


def _pad4(parts: list[bytes], size: int) -> int:
    """Pad the payload so far (``size`` bytes) to a multiple of 4 (zeros: rclpy leaves whatever
    was in its buffer there); the new size."""
    padding = -size % 4
    if padding:
        parts.append(bytes(padding))
    return size + padding


def serialize_image(fields: ImageFields, stamp_ns: int, frame_id: str) -> bytes:
    """The sensor_msgs/Image of ``make_image(fields, stamp_ns, frame_id)`` serialized as rclpy's
    ``serialize_message`` lays it out (CDR, little-endian: the 4-byte encapsulation header, then
    the fields, each aligned to its size from the header's end; the padding zeros here), for
    ``Publisher.publish(bytes)``."""
    sec, nanosec = divmod(int(stamp_ns), 1_000_000_000)
    parts = [b'\0\1\0\0', struct.pack('<iI', sec, nanosec)]
    size = 8
    frame = _cdr_string(frame_id)
    parts.append(frame)
    size = _pad4(parts, size + len(frame))
    parts.append(struct.pack('<II', fields.height, fields.width))
    size += 8
    encoding = _cdr_string(fields.encoding)
    parts.append(encoding)
    size += len(encoding)
    parts.append(struct.pack('<B', fields.is_bigendian))
    size = _pad4(parts, size + 1)
    parts.append(struct.pack('<II', fields.step, len(fields.data)))
    parts.append(fields.data)
    return b''.join(parts)


def scale_camera_info(info: CameraInfo, scale: int, stamp_ns: int, frame_id: str) -> CameraInfo:
    """Camera info of the published image: the input's ROI and binning applied, then enlarged
    ``scale`` times.

    K and P of a CameraInfo describe the full, unbinned sensor (REP 104); the output is the ROI,
    binned, then upsampled. With pixel centres at integer coordinates, a coordinate u maps to (u +
    0.5) * f - 0.5 under a resize by f. The result has binning 0 (= 1) and an empty ROI: it
    describes the output image itself.
    """
    bin_x, bin_y = max(1, int(info.binning_x)), max(1, int(info.binning_y))
    off_x, off_y = int(info.roi.x_offset), int(info.roi.y_offset)
    if info.roi.width and info.roi.height:
        width, height = int(info.roi.width) // bin_x, int(info.roi.height) // bin_y
    else:
        width, height = int(info.width) // bin_x, int(info.height) // bin_y
    fx_scale, fy_scale = scale / bin_x, scale / bin_y

    def u(c: float, offset: int, f: float) -> float:
        return (c - offset + 0.5) * f - 0.5

    out = CameraInfo()
    out.header.stamp = ns_to_time(stamp_ns)
    out.header.frame_id = frame_id
    out.width, out.height = width * scale, height * scale
    out.distortion_model = info.distortion_model
    out.d = list(info.d)
    out.r = list(info.r)
    k = [float(v) for v in info.k]
    if any(k):
        k[0], k[1], k[2] = k[0] * fx_scale, k[1] * fx_scale, u(k[2], off_x, fx_scale)
        k[4], k[5] = k[4] * fy_scale, u(k[5], off_y, fy_scale)
    out.k = k
    p = [float(v) for v in info.p]
    if any(p):
        p[0], p[1], p[2], p[3] = (
            p[0] * fx_scale,
            p[1] * fx_scale,
            u(p[2], off_x, fx_scale),
            p[3] * fx_scale,
        )
        p[5], p[6], p[7] = p[5] * fy_scale, u(p[6], off_y, fy_scale), p[7] * fy_scale
    out.p = p
    return out


def make_diagnostics(
    entries: Iterable[StatusEntry], stamp: Time, hardware_id: str
) -> DiagnosticArray:
    msg = DiagnosticArray()
    msg.header.stamp = stamp
    for entry in entries:
        status = DiagnosticStatus(
            level=_LEVELS[entry.level],
            name=entry.name,
            message=entry.message,
            hardware_id=hardware_id,
        )
        status.values = [KeyValue(key=str(k), value=_fmt(v)) for k, v in entry.values.items()]
        msg.status.append(status)
    return msg


def _fmt(value: object) -> str:
    if isinstance(value, float):
        return f'{value:.3f}' if math.isfinite(value) else 'n/a'  # never 'nan' on the wire
    return str(value)


def parameter_descriptor(spec: ParamSpec) -> ParameterDescriptor:
    """A read-only descriptor with the spec's description and its range or choices."""
    desc = ParameterDescriptor(name=spec.name, description=spec.description, read_only=True)
    if spec.choices:
        desc.additional_constraints = 'one of: ' + ', '.join(spec.choices)
    elif spec.low is not None and isinstance(spec.default, float):
        desc.floating_point_range = [
            FloatingPointRange(from_value=float(spec.low), to_value=float(spec.high), step=0.0)
        ]
    elif spec.low is not None:
        desc.integer_range = [
            IntegerRange(from_value=int(spec.low), to_value=int(spec.high), step=0)
        ]
    return desc
