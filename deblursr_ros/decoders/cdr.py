"""The event messages read straight from their serialized bytes (ROS 2's CDR), without rclpy's or
rosbags' message objects: the node's ~/events subscription takes the bytes (``raw=True``) and the
bag tools read the same bytes from a bag.

Why: rclpy turns a message into Python objects field by field. For an EventPacket that costs
about 40 us a message under the GIL (the events buffer copied into an ``array.array``), at the
1,000 packets a second drivers send a twentieth of a core; for a dvs_msgs/EventArray it builds
one Python object per event, about 6 us an event: 10,000 events took 60 ms to convert and 7 ms
more to decode (``bench/bench_decoders.py --cdr``). Here an EventPacket's ``events`` is a view of
the message bytes and a dvs EventArray's events one numpy record array over them.

The layout is the OMG's plain CDR (XCDR version 1, which ROS 2's rmw layers and rosbag2 write):
a 4-byte encapsulation header (00 01: little-endian, 00 00: big-endian; the options ignored),
then the fields in order, each primitive aligned to its size (8 at most) counted from the end of
that header; a string is a uint32 length that counts its terminating NUL, then the bytes; a
sequence a uint32 element count, then the elements. The message fields are those of
``deblursr_ros.msgdefs``: std_msgs/Header is builtin_interfaces/Time (int32 sec, uint32 nanosec)
and a string frame_id.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from deblursr_ros.decoders.errors import MalformedPacketError
from deblursr_ros.msgdefs import EVENT_MESSAGE_TYPES, LEGACY_EVENT_ARRAY

__all__ = [
    'DVS_EVENT_DTYPE',
    'DvsEventArrayView',
    'EventPacketView',
    'Header',
    'Stamp',
    'read_dvs_event_array',
    'read_event_message',
    'read_event_packet',
]

# dvs_msgs/Event as numpy reads it: uint16 x, uint16 y, builtin_interfaces/Time ts, bool polarity
DVS_EVENT_DTYPE = np.dtype(
    [('x', '<u2'), ('y', '<u2'), ('sec', '<i4'), ('nanosec', '<u4'), ('polarity', 'u1')]
)
# byte order of the payload by the encapsulation's first two bytes (OMG DDS-XTypes 1.3, 7.6.3.1.2:
# CDR_BE = 0x0000, CDR_LE = 0x0001)
_BYTE_ORDER = {b'\x00\x00': '>', b'\x00\x01': '<'}
_ORIGIN = 4  # alignment counts from the end of the encapsulation header


@dataclass(slots=True)
class Stamp:
    """builtin_interfaces/Time."""

    sec: int
    nanosec: int


@dataclass(slots=True)
class Header:
    """std_msgs/Header."""

    stamp: Stamp
    frame_id: str


@dataclass(slots=True)
class EventPacketView:
    """event_camera_msgs/EventPacket (and the legacy event_array_msgs/EventArray, the same
    fields); ``events`` a read-only uint8 view of the message bytes."""

    header: Header
    height: int
    width: int
    seq: int
    time_base: int
    encoding: str
    is_bigendian: bool
    events: NDArray[np.uint8]


@dataclass(slots=True)
class DvsEventArrayView:
    """dvs_msgs/EventArray; ``events`` a (N,) ``DVS_EVENT_DTYPE`` array over the message bytes."""

    header: Header
    height: int
    width: int
    events: NDArray


class _Layout:
    """The precompiled field groups of the event messages in one byte order (no padding inside
    a group: each starts aligned and its fields pack)."""

    def __init__(self, order: str) -> None:
        self.order = order
        self.stamp_and_length = struct.Struct(order + 'iII')  # Header's stamp, frame_id length
        self.two_u32 = struct.Struct(order + 'II')
        self.u32 = struct.Struct(order + 'I')
        self.seq_base_length = struct.Struct(order + 'QQI')  # seq, time_base, encoding length
        self.dvs_event = struct.Struct(order + 'HHiIB')  # the first Event
        self.dvs_records = DVS_EVENT_DTYPE.newbyteorder(order)
        # every later Event on the wire: 2 bytes before sec, 1 after polarity (the last one's
        # missing: 15 bytes each, 16 apart)
        self.dvs_wire = np.dtype(
            {
                'names': DVS_EVENT_DTYPE.names,
                'formats': [self.dvs_records[name] for name in DVS_EVENT_DTYPE.names],
                'offsets': [0, 2, 6, 10, 14],
                'itemsize': 15,
            }
        )


_LAYOUTS = {head: _Layout(order) for head, order in _BYTE_ORDER.items()}


class _Fields:
    """A walk over the serialized bytes of one message."""

    __slots__ = ('data', 'layout', 'pos', 'what')

    def __init__(self, raw: Any, what: str) -> None:
        self.data = raw if isinstance(raw, (bytes, bytearray)) else memoryview(raw).cast('B')
        self.what = what
        head = bytes(self.data[:2])
        layout = _LAYOUTS.get(head)
        if layout is None:
            if len(self.data) < _ORIGIN:
                raise self.truncated(_ORIGIN)
            raise MalformedPacketError(
                f'{what}: encapsulation {head.hex()} is not plain CDR (0001 little-endian or '
                '0000 big-endian): the bytes are not a serialized ROS 2 message, or were written '
                'as XCDR2, which ROS 2 does not use for these types'
            )
        self.layout = layout
        self.pos = _ORIGIN

    def truncated(self, needed: int) -> MalformedPacketError:
        return MalformedPacketError(
            f'{self.what}: {len(self.data)} bytes, but its fields need at least {needed}: the '
            'message is truncated'
        )

    def unpack(self, group: struct.Struct, align: int) -> tuple[Any, ...]:
        pos = self.pos + (-(self.pos - _ORIGIN) % align)
        try:
            values = group.unpack_from(self.data, pos)
        except struct.error:
            raise self.truncated(pos + group.size) from None
        self.pos = pos + group.size
        return values

    def skip(self, size: int, align: int) -> int:
        """The offset of the next ``size`` bytes aligned to ``align``; moves past them."""
        pos = self.pos + (-(self.pos - _ORIGIN) % align)
        if pos + size > len(self.data):
            raise self.truncated(pos + size)
        self.pos = pos + size
        return pos

    def text(self, length: int, field: str) -> str:
        """The string of ``length`` bytes (its NUL counted) at the position."""
        start = self.skip(length, 1)
        if length == 0:  # not valid CDR (the NUL is counted), but read as ''
            return ''
        text = bytes(self.data[start : start + length - 1])
        if self.data[start + length - 1] != 0:
            raise MalformedPacketError(
                f'{self.what}: its {field} string does not end in NUL: the message is corrupt'
            )
        try:
            return text.decode()
        except UnicodeDecodeError as error:
            raise MalformedPacketError(
                f'{self.what}: its {field} string is not UTF-8 ({error}): the message is corrupt'
            ) from None

    def header(self) -> Header:
        sec, nanosec, length = self.unpack(self.layout.stamp_and_length, 4)
        return Header(Stamp(sec, nanosec), self.text(length, 'frame_id'))


def read_event_packet(raw: Any, what: str = 'EventPacket') -> EventPacketView:
    """An event_camera_msgs/EventPacket (or event_array_msgs/EventArray) from its CDR bytes."""
    f = _Fields(raw, what)
    layout = f.layout
    header = f.header()
    height, width = f.unpack(layout.two_u32, 4)
    seq, time_base, length = f.unpack(layout.seq_base_length, 8)
    encoding = f.text(length, 'encoding')
    is_bigendian = f.data[f.skip(1, 1)] != 0
    (count,) = f.unpack(layout.u32, 4)
    events = np.frombuffer(f.data, np.uint8, count, f.skip(count, 1))
    return EventPacketView(header, height, width, seq, time_base, encoding, is_bigendian, events)


def read_dvs_event_array(raw: Any) -> DvsEventArrayView:
    """A dvs_msgs/EventArray from its CDR bytes."""
    f = _Fields(raw, 'dvs EventArray')
    layout = f.layout
    header = f.header()
    height, width = f.unpack(layout.two_u32, 4)
    (count,) = f.unpack(layout.u32, 4)
    if count == 0:
        return DvsEventArrayView(header, height, width, np.empty(0, DVS_EVENT_DTYPE))
    # An Event is x, y (2-byte aligned), sec, nanosec (4-byte), polarity (1). The first starts
    # 4-aligned after the count: 13 bytes, the next x at +14. Every later one starts 2 past a
    # multiple of 4: x, y, 2 bytes to align sec, sec, nanosec, polarity, 1 byte to align the
    # next x: 16 bytes.
    first = f.unpack(layout.dvs_event, 4)
    rest = f.skip(16 * (count - 1) - 1, 2) if count > 1 else 0  # the bytes are there: allocate
    events = np.empty(count, layout.dvs_records)
    events[0] = first
    if count > 1:
        events[1:] = np.ndarray((count - 1,), layout.dvs_wire, f.data, rest, (16,))
    if layout.order != '<':
        events = events.astype(DVS_EVENT_DTYPE)
    return DvsEventArrayView(header, height, width, events)


def read_event_message(raw: Any, msgtype: str) -> EventPacketView | DvsEventArrayView:
    """An event message from its CDR bytes, by ROS 2 type name (``msgdefs.EVENT_MESSAGE_TYPES``)."""
    if msgtype == 'dvs_msgs/msg/EventArray':
        return read_dvs_event_array(raw)
    if msgtype in EVENT_MESSAGE_TYPES:
        return read_event_packet(
            raw, 'EventArray' if msgtype == LEGACY_EVENT_ARRAY else 'EventPacket'
        )
    raise MalformedPacketError(
        f'{msgtype} is not an event message type: expected one of {", ".join(EVENT_MESSAGE_TYPES)}'
    )
