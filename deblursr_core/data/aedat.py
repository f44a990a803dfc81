"""AEDAT4 recordings (iniVation DAVIS cameras, decoded with the `aedat` package): the events and
the APS frames with their exposure times, in the library's units (EVENT_DTYPE, nanoseconds).

The one reader of the format in the project: the simulator's threshold calibration
(deblursr_core.sim.calibrate) and the bag converter (deblursr_ros.tools.aedat_to_bag) both use it.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from deblursr_core.errors import InputError
from deblursr_core.events import EVENT_DTYPE

__all__ = ['AedatFrame', 'AedatRecording', 'read_aedat']

_RAW_EVENT = [('t', '<u8'), ('x', '<u2'), ('y', '<u2'), ('on', '?')]  # the aedat package's


@dataclass(frozen=True)
class AedatFrame:
    exposure_begin_ns: int
    exposure_end_ns: int
    readout_end_ns: int
    pixels: NDArray[np.uint8] | NDArray[np.uint16]  # (H, W), as the sensor read them out

    @property
    def mid_exposure_ns(self) -> int:
        return (self.exposure_begin_ns + self.exposure_end_ns) // 2


@dataclass(frozen=True)
class AedatRecording:
    height: int
    width: int
    events: NDArray[np.void]  # EVENT_DTYPE, sorted by time
    frames: list[AedatFrame]


def read_aedat(path: str | Path) -> AedatRecording:
    """Events and APS frames of an AEDAT4 file (times in ns of the sensor's microsecond clock).

    Raises FileNotFoundError for a missing file and InputError for one that does not decode or
    holds no event or frame stream.
    """
    import aedat

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f'no AEDAT4 file at {path}: pass the path of a .aedat4 recording')
    try:
        decoder = aedat.Decoder(str(path))
        streams = decoder.id_to_stream()
        chunks, frames = [], []
        for packet in decoder:
            if 'events' in packet:
                chunks.append(packet['events'])
            elif 'frame' in packet:
                f = packet['frame']
                pixels = np.asarray(f['pixels'])
                frames.append(
                    AedatFrame(
                        int(f['exposure_begin_t']) * 1000,
                        int(f['exposure_end_t']) * 1000,
                        int(f['end_t']) * 1000,
                        pixels[..., 0] if pixels.ndim == 3 else pixels,
                    )
                )
    except (OSError, RuntimeError) as error:  # the aedat package raises these on a broken file
        raise InputError(
            f'cannot decode {path} as AEDAT4 ({error}): is the file complete?'
        ) from None
    sizes = [
        (s['height'], s['width']) for s in streams.values() if s['type'] in ('events', 'frame')
    ]
    if not sizes:
        raise InputError(f'{path} has no event or frame stream: expected a DAVIS recording')
    height, width = sizes[0]
    raw = np.concatenate(chunks) if chunks else np.empty(0, _RAW_EVENT)
    events = np.empty(len(raw), EVENT_DTYPE)
    events['t'] = raw['t'].astype(np.int64) * 1000
    events['x'], events['y'] = raw['x'], raw['y']
    events['p'] = np.where(raw['on'], 1, -1)
    events = events[np.argsort(events['t'], kind='stable')]
    return AedatRecording(int(height), int(width), events, frames)
