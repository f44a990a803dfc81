"""EventDecoder: one object per event stream (topic) that turns EventPacket or dvs EventArray
messages into time-sorted ``EVENT_DTYPE`` arrays, keeping the stream's state across calls."""

from __future__ import annotations

import copy
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from deblursr_core.events import empty_events
from deblursr_ros.decoders.dvs import decode_dvs_events, looks_like_dvs
from deblursr_ros.decoders.errors import DecodeError, MalformedPacketError, UnknownEncodingError
from deblursr_ros.decoders.evt3 import Evt3Stream
from deblursr_ros.decoders.libcaer import decode_libcaer
from deblursr_ros.decoders.libcaer_cmp import LibcaerCmpStream
from deblursr_ros.decoders.mono import decode_mono, decode_trigger
from deblursr_ros.decoders.packet import DecodedPacket, empty_triggers
from deblursr_ros.decoders.words import as_byte_array, as_words

__all__ = ['ENCODINGS', 'DecoderCounters', 'EventDecoder']

# the EventPacket encodings decoded here ('trigger' gives trigger edges only)
ENCODINGS = ('evt3', 'libcaer_cmp', 'libcaer', 'mono', 'trigger')
_PACKET_FIELDS = ('encoding', 'events', 'time_base', 'width', 'height')


@dataclass
class DecoderCounters:
    """Running totals of one decoder: what it decoded and what it refused or dropped."""

    packets: int = 0
    events: int = 0
    triggers: int = 0
    out_of_bounds: int = 0  # events outside the header's width x height, dropped
    bad_packets: int = 0  # packets that raised DecodeError


class EventDecoder:
    """Decode the messages of one event stream, in order.

    ``decode(msg)`` accepts anything with EventPacket's fields (an rclpy message, a rosbags one,
    a dataclass; ``events`` as bytes, array.array, list or uint8 numpy array) or with
    dvs_msgs/EventArray's fields, and returns the events sorted by t, in sensor-time ns, p = +1/-1.
    Events outside the header's width x height are dropped and counted in
    ``counters.out_of_bounds`` (a width or height of 0 checks nothing). Trigger edges (evt3
    EXT_TRIGGER, the 'trigger' encoding) are in ``last_triggers``, never among the events.
    A bad packet raises ``DecodeError`` (a ValueError) naming the problem; the stream state is
    then as before that packet, so decoding the next packet just works.

    ``compiled``: decode evt3 and libcaer_cmp with the numba state machines (the default where
    numba is installed, about 10x faster on drivers' small packets) or with the vectorized numpy
    decoders (``False``; the reference). Both give identical results.
    """

    def __init__(self, compiled: bool | None = None) -> None:
        self.counters = DecoderCounters()
        self.last_triggers: NDArray = empty_triggers()
        self._evt3 = Evt3Stream(compiled)
        self._libcaer_cmp = LibcaerCmpStream(compiled)

    def reset(self) -> None:
        """Forget the stream state (e.g. after a bag loops or a driver restarts)."""
        self._evt3.reset()
        self._libcaer_cmp.reset()
        self.last_triggers = empty_triggers()

    def decode(self, msg: Any) -> NDArray:
        """The events of one EventPacket or dvs EventArray message."""
        return self.decode_packet(msg).events

    def decode_many(self, msgs: Sequence[Any]) -> NDArray:
        """The events of consecutive messages of the stream, sorted by t: like concatenating
        ``decode(m)`` for each (and so the same stream state after), but evt3 and libcaer_cmp
        packets of one encoding and size are decoded in one pass, which is much faster for
        the small packets drivers send. ``last_triggers`` holds the triggers of all of them.

        A bad message raises ``DecodeError`` naming its index, and then the stream state is
        as before the batch (no message of it counts).
        """
        msgs = list(msgs)
        if not msgs:
            return empty_events()
        first = msgs[0]
        same = all(
            not looks_like_dvs(m)
            and all(hasattr(m, name) for name in _PACKET_FIELDS)
            and (m.encoding, m.width, m.height, bool(getattr(m, 'is_bigendian', False)))
            == (
                first.encoding,
                first.width,
                first.height,
                bool(getattr(first, 'is_bigendian', False)),
            )
            for m in msgs
        )
        if not same or first.encoding not in ('evt3', 'libcaer_cmp'):
            return self._decode_each(msgs)
        try:
            packet = self._decode_batch(msgs)
        except DecodeError:
            self._raise_for_first_bad(msgs)
            raise  # not reached: some message alone fails too
        c = self.counters
        c.packets += len(msgs)
        c.events += packet.events.size
        c.triggers += packet.triggers.size
        c.out_of_bounds += packet.n_out_of_bounds
        self.last_triggers = packet.triggers
        return packet.events

    def _decode_batch(self, msgs: list[Any]) -> DecodedPacket:
        first = msgs[0]
        width, height = _geometry(first)
        big = bool(getattr(first, 'is_bigendian', False))
        words = [
            as_words(as_byte_array(m.events), '<u2', is_bigendian=big, encoding=first.encoding)
            for m in msgs
        ]
        if first.encoding == 'evt3':
            return self._evt3.decode(np.concatenate(words), width, height)
        bases = [int(m.time_base) for m in msgs]
        return self._libcaer_cmp.decode_batch(words, bases, width, height)

    def _decode_each(self, msgs: list[Any]) -> NDArray:
        saved = copy.deepcopy((self._evt3, self._libcaer_cmp, self.counters))
        parts, triggers = [], []
        for i, msg in enumerate(msgs):
            try:
                packet = self.decode_packet(msg)
            except DecodeError as err:
                self._evt3, self._libcaer_cmp, self.counters = saved
                self.counters.bad_packets += 1
                raise type(err)(f'message {i} of {len(msgs)}: {err}') from None
            parts.append(packet.events)
            triggers.append(packet.triggers)
        self.last_triggers = np.concatenate(triggers)
        events = np.concatenate(parts)
        if events.size > 1 and np.any(events['t'][1:] < events['t'][:-1]):
            events = events[np.argsort(events['t'], kind='stable')]
        return events

    def _raise_for_first_bad(self, msgs: list[Any]) -> None:
        """Decode the messages one by one on a copy of the state, to name the bad one."""
        probe = copy.deepcopy(self)
        try:
            probe._decode_each(msgs)  # raises 'message i of n: ...'; self is untouched
        except DecodeError:
            self.counters.bad_packets += 1
            raise

    def decode_dvs(self, msg: Any) -> NDArray:
        """The events of one dvs_msgs/EventArray message."""
        return self._counted(lambda: decode_dvs_events(msg.events, *_geometry(msg))).events

    def decode_packet(self, msg: Any) -> DecodedPacket:
        """Events, triggers and the out-of-bounds count of one message."""
        if looks_like_dvs(msg):
            return self._counted(lambda: decode_dvs_events(msg.events, *_geometry(msg)))
        missing = [name for name in _PACKET_FIELDS if not hasattr(msg, name)]
        if missing:
            self.counters.bad_packets += 1
            raise MalformedPacketError(
                f'{type(msg).__name__} has no field(s) {", ".join(missing)}: pass an '
                'event_camera_msgs/msg/EventPacket or a dvs_msgs/msg/EventArray'
            )
        width, height = _geometry(msg)
        return self.decode_bytes(
            msg.encoding,
            msg.events,
            time_base=int(msg.time_base),
            width=width,
            height=height,
            is_bigendian=bool(getattr(msg, 'is_bigendian', False)),
        )

    def decode_bytes(
        self,
        encoding: str,
        data: Any,
        *,
        time_base: int = 0,
        width: int = 0,
        height: int = 0,
        is_bigendian: bool = False,
    ) -> DecodedPacket:
        """Decode an ``events`` buffer given the packet's other fields."""
        return self._counted(
            lambda: self._dispatch(encoding, data, time_base, width, height, is_bigendian)
        )

    def _dispatch(
        self, encoding: str, data: Any, time_base: int, width: int, height: int, big: bool
    ) -> DecodedPacket:
        raw = as_byte_array(data)
        if encoding == 'evt3':
            return self._evt3.decode(
                as_words(raw, '<u2', is_bigendian=big, encoding=encoding), width, height
            )
        if encoding == 'libcaer_cmp':
            words = as_words(raw, '<u2', is_bigendian=big, encoding=encoding)
            return self._libcaer_cmp.decode(words, time_base, width, height)
        if encoding in ('mono', 'libcaer', 'trigger'):
            as_words(raw, '<u8', is_bigendian=False, encoding=encoding)  # checks the length
            if encoding == 'mono':
                return decode_mono(raw, time_base, width, height, is_bigendian=big)
            if encoding == 'libcaer':
                return decode_libcaer(raw, time_base, width, height, is_bigendian=big)
            return decode_trigger(raw, time_base, is_bigendian=big)
        raise UnknownEncodingError(
            f'unknown event encoding {encoding!r}: expected one of {", ".join(ENCODINGS)}; '
            "check the driver's encoding parameter"
        )

    def _counted(self, decode: Any) -> DecodedPacket:
        try:
            packet = decode()
        except DecodeError:
            self.counters.bad_packets += 1
            raise
        c = self.counters
        c.packets += 1
        c.events += packet.events.size
        c.triggers += packet.triggers.size
        c.out_of_bounds += packet.n_out_of_bounds
        self.last_triggers = packet.triggers
        return packet


def _geometry(msg: Any) -> tuple[int, int]:
    """(width, height) from a message header; both must be non-negative integers."""
    width, height = getattr(msg, 'width', 0), getattr(msg, 'height', 0)
    for name, value in (('width', width), ('height', height)):
        if not isinstance(value, (int, np.integer)) or value < 0:
            raise MalformedPacketError(
                f'{name} must be a non-negative integer, got {value!r}: '
                'the header gives the sensor size in pixels (0 = unknown)'
            )
    return int(width), int(height)
