"""The 'mono' encoding (deprecated upstream, still written by older drivers): one little-endian
uint64 per event, bit 63 polarity (ON = 1), bits 48-62 y, bits 32-47 x, bits 0-31 dt in ns;
``t = time_base + dt``. Stateless. The deprecated 'trigger' encoding shares the layout (bit 63
edge, bits 0-31 dt) and gives trigger edges, not events."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from deblursr_core.events import empty_events
from deblursr_ros.decoders.packet import TRIGGER_DTYPE, DecodedPacket, EventWriter, empty_triggers

__all__ = ['decode_mono', 'decode_trigger']

# the uint64 split into its fields; a view, so no shifting of 64-bit words is needed. yp as
# int16: bit 15 (polarity) is its sign, so an arithmetic shift gives -1 (ON) or 0 (OFF)
_MONO_FIELDS = np.dtype([('dt', '<u4'), ('x', '<u2'), ('yp', '<i2')])
# events per chunk: the chunk's output (13 B each) and temporaries stay in the L2 cache while
# its four fields are written
_CHUNK_EVENTS = 1 << 15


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
    writer = EventWriter(f.size, width, height)
    base = np.int64(time_base_ns)
    sign = np.empty(min(f.size, _CHUNK_EVENTS), dtype=np.int16)
    for a in range(0, f.size, _CHUNK_EVENTS):
        chunk = f[a : a + _CHUNK_EVENTS]
        yp = chunk['yp']
        s = sign[: yp.size]
        np.right_shift(yp, 15, out=s)  # -1 ON, 0 OFF
        s |= 1  # -1 ON, +1 OFF
        np.negative(s, out=s)  # p = +1 ON, -1 OFF
        writer.write(np.add(chunk['dt'], base), chunk['x'], yp & 0x7FFF, s)
    events, n_dropped = writer.finish()
    return DecodedPacket(events, empty_triggers(), n_dropped)


def decode_trigger(
    data: NDArray[np.uint8], time_base_ns: int, *, is_bigendian: bool
) -> DecodedPacket:
    """Decode one 'trigger' packet into trigger edges (channel id 0)."""
    f = _fields(data, is_bigendian)
    triggers = np.empty(f.size, dtype=TRIGGER_DTYPE)
    triggers['t'] = f['dt'].astype(np.int64) + np.int64(time_base_ns)
    triggers['id'] = 0
    triggers['edge'] = f['yp'] < 0  # bit 15
    if triggers.size > 1 and np.any(triggers['t'][1:] < triggers['t'][:-1]):
        triggers = triggers[np.argsort(triggers['t'], kind='stable')]
    return DecodedPacket(empty_events(), triggers, 0)
