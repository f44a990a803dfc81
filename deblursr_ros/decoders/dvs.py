"""dvs_msgs/msg/EventArray (rpg_dvs_ros and its ROS 2 port; prophesee_event_msgs has the same
fields): the events ``x, y, ts (sec, nanosec), polarity`` as one record array read from the
message bytes (``cdr.read_dvs_event_array``, what the node and the bag tools pass), or as the
list of Event objects of an rclpy or rosbags message (one Python object an event: the columns
gathered in one pass each, about 0.7 us an event)."""

from __future__ import annotations

from typing import Any

import numpy as np

from deblursr_ros.decoders.errors import MalformedPacketError
from deblursr_ros.decoders.packet import DecodedPacket, empty_triggers, pack_events

__all__ = ['decode_dvs_events', 'looks_like_dvs']

_NS_PER_S = 1_000_000_000
_RECORD_FIELDS = ('x', 'y', 'sec', 'nanosec', 'polarity')


def looks_like_dvs(msg: Any) -> bool:
    """Whether ``msg`` has dvs_msgs/EventArray's fields (events as a list of objects or a
    record array, no ``encoding``)."""
    if hasattr(msg, 'encoding'):
        return False
    events = getattr(msg, 'events', None)
    return isinstance(events, (list, tuple)) or (
        isinstance(events, np.ndarray) and events.dtype.names is not None
    )


def decode_dvs_events(events: Any, width: int, height: int) -> DecodedPacket:
    """Decode the ``events`` of a dvs_msgs/EventArray: a record array with the fields x, y, sec,
    nanosec, polarity (``cdr.DVS_EVENT_DTYPE``) or a sequence of Event objects."""
    if isinstance(events, np.ndarray):
        missing = [name for name in _RECORD_FIELDS if name not in (events.dtype.names or ())]
        if missing:
            raise MalformedPacketError(
                f'dvs events as a record array need the fields {", ".join(_RECORD_FIELDS)}; '
                f'missing {", ".join(missing)}: read the message with cdr.read_dvs_event_array'
            )
        x = events['x'].astype(np.int64)
        y = events['y'].astype(np.int64)
        sec, nsec = events['sec'].astype(np.int64), events['nanosec'].astype(np.int64)
        on = (events['polarity'] != 0).astype(np.int8)
    else:
        x, y, sec, nsec, on = _columns(events)
    bad = (x < 0) | (x > 0xFFFF) | (y < 0) | (y > 0xFFFF)
    if bad.any():
        i = int(np.argmax(bad))
        raise MalformedPacketError(
            f'dvs event {i} has coordinates ({int(x[i])}, {int(y[i])}) outside uint16: '
            'the message is corrupt'
        )
    t = sec * _NS_PER_S + nsec
    packed, n_dropped = pack_events(t, x, y, on, width, height)
    return DecodedPacket(packed, empty_triggers(), n_dropped)


def _columns(events: Any) -> tuple[np.ndarray, ...]:
    """x, y, sec, nanosec, on of a sequence of Event objects."""
    n = len(events)
    try:
        x = np.fromiter((e.x for e in events), dtype=np.int64, count=n)
        y = np.fromiter((e.y for e in events), dtype=np.int64, count=n)
        sec = np.fromiter((e.ts.sec for e in events), dtype=np.int64, count=n)
        nsec = np.fromiter((e.ts.nanosec for e in events), dtype=np.int64, count=n)
        on = np.fromiter((bool(e.polarity) for e in events), dtype=np.int8, count=n)
    except AttributeError as err:
        raise MalformedPacketError(
            f'dvs EventArray events must have x, y, ts.sec, ts.nanosec and polarity: {err}; '
            'pass a dvs_msgs/msg/EventArray'
        ) from None
    return x, y, sec, nsec, on
