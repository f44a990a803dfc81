"""dvs_msgs/msg/EventArray (rpg_dvs_ros and its ROS 2 port; prophesee_event_msgs has the same
fields): a list of Event objects ``x, y, ts (sec, nanosec), polarity``. One Python object per event
is unavoidable here; the columns are gathered in one pass each."""

from __future__ import annotations

from typing import Any

import numpy as np

from deblursr_ros.decoders.errors import MalformedPacketError
from deblursr_ros.decoders.packet import DecodedPacket, empty_triggers, pack_events

__all__ = ['decode_dvs_events', 'looks_like_dvs']

_NS_PER_S = 1_000_000_000


def looks_like_dvs(msg: Any) -> bool:
    """Whether ``msg`` has dvs_msgs/EventArray's fields (events as a list of objects, no
    ``encoding``)."""
    return not hasattr(msg, 'encoding') and isinstance(getattr(msg, 'events', None), (list, tuple))


def decode_dvs_events(events: Any, width: int, height: int) -> DecodedPacket:
    """Decode the ``events`` list of a dvs_msgs/EventArray."""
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
