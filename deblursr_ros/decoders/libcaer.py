"""The uncompressed 'libcaer' encoding: 8 bytes per event, ``uint32 data; int32 ts_us`` as in
libcaer's polarity events: x = data >> 17 & 0x7FFF, y = data >> 2 & 0x7FFF, polarity =
data >> 1 & 1. ``t = time_base + ts_us * 1000``, plus 2^31 us for every rollover of ts inside the
packet (a ts below the one before it). The valid bit (bit 0) is not checked, as upstream."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from deblursr_ros.decoders.errors import MalformedPacketError
from deblursr_ros.decoders.packet import DecodedPacket, empty_triggers, pack_events

__all__ = ['LIBCAER_ROLLOVER_US', 'decode_libcaer']

LIBCAER_ROLLOVER_US = 1 << 31
_FIELDS = np.dtype([('data', '<u4'), ('ts', '<i4')])


def decode_libcaer(
    data: NDArray[np.uint8], time_base_ns: int, width: int, height: int, *, is_bigendian: bool
) -> DecodedPacket:
    """Decode one 'libcaer' packet (``data.size`` a multiple of 8, checked by the caller)."""
    fields = _FIELDS.newbyteorder('>') if is_bigendian else _FIELDS
    f = data.view(fields)
    ts = f['ts'].astype(np.int64)
    if ts.size and ts.min() < 0:
        i = int(np.argmin(ts))
        raise MalformedPacketError(
            f'libcaer event {i} has a negative timestamp {int(ts[i])} us (libcaer writes '
            '0 <= ts < 2^31): the packet is corrupt or not libcaer; drop it'
        )
    rollovers = np.zeros(ts.size, dtype=np.int64)
    if ts.size > 1:
        np.cumsum(ts[1:] < ts[:-1], out=rollovers[1:])
    t = (ts + rollovers * LIBCAER_ROLLOVER_US) * 1000 + np.int64(time_base_ns)
    word = f['data'].astype(np.uint32)
    x = (word >> 17) & 0x7FFF
    y = (word >> 2) & 0x7FFF
    on = (word >> 1) & 1
    events, n_dropped = pack_events(t, x, y, on, width, height)
    return DecodedPacket(events, empty_triggers(), n_dropped)
