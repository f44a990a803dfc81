"""The 'mono' encoding (deprecated upstream, still written by older drivers): one little-endian
uint64 per event, bit 63 polarity (ON = 1), bits 48-62 y, bits 32-47 x, bits 0-31 dt in ns;
``t = time_base + dt``. Stateless. The deprecated 'trigger' encoding shares the layout (bit 63
edge, bits 0-31 dt) and gives trigger edges, not events."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from deblursr_core.events import empty_events
from deblursr_ros.decoders.packet import TRIGGER_DTYPE, DecodedPacket, empty_triggers, pack_events

__all__ = ['decode_mono', 'decode_trigger']

# the uint64 split into its fields; a view, so no shifting of 64-bit words is needed
_MONO_FIELDS = np.dtype([('dt', '<u4'), ('x', '<u2'), ('yp', '<u2')])


def _fields(data: NDArray[np.uint8], is_bigendian: bool) -> NDArray:
    if is_bigendian:
        # the whole uint64 is big-endian: bring it to little-endian first, then split
        data = data.view('>u8').astype('<u8').view(np.uint8)
    return data.view(_MONO_FIELDS)


def decode_mono(
    data: NDArray[np.uint8], time_base_ns: int, width: int, height: int, *, is_bigendian: bool
) -> DecodedPacket:
    """Decode one 'mono' packet (``data.size`` a multiple of 8, checked by the caller)."""
    f = _fields(data, is_bigendian)
    yp = f['yp']
    t = f['dt'].astype(np.int64)
    t += np.int64(time_base_ns)
    events, n_dropped = pack_events(t, f['x'], yp & 0x7FFF, yp >> 15, width, height)
    return DecodedPacket(events, empty_triggers(), n_dropped)


def decode_trigger(
    data: NDArray[np.uint8], time_base_ns: int, *, is_bigendian: bool
) -> DecodedPacket:
    """Decode one 'trigger' packet into trigger edges (channel id 0)."""
    f = _fields(data, is_bigendian)
    triggers = np.empty(f.size, dtype=TRIGGER_DTYPE)
    triggers['t'] = f['dt'].astype(np.int64) + np.int64(time_base_ns)
    triggers['id'] = 0
    triggers['edge'] = f['yp'] >> 15
    if triggers.size > 1 and np.any(triggers['t'][1:] < triggers['t'][:-1]):
        triggers = triggers[np.argsort(triggers['t'], kind='stable')]
    return DecodedPacket(empty_events(), triggers, 0)
