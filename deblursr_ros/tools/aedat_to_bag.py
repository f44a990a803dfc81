"""aedat_to_bag: an AEDAT4 recording (iniVation DAVIS, decoded with the `aedat` package) as a
rosbag2 laid out the way libcaer_driver publishes:

    /event_camera/events      event_camera_msgs/EventPacket, libcaer_cmp (or mono),
                              one per --packet-us
    /event_camera/image_raw   sensor_msgs/Image mono16, stamped MID-exposure in sensor time
    /event_camera/exposure    std_msgs/Int32, the frame's exposure in us, recorded when the
                              exposure starts

Record times are sensor times (the file has no host clock): a packet when its time slice closes, a
frame when its readout ends, its exposure when the exposure begins (so a subscriber has it before
the frame, whatever order the middleware delivers two topics in).

    aedat_to_bag recording.aedat4 bags/davis346_cars [--encoding libcaer_cmp] [--storage mcap]

"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

__all__ = ['convert_aedat', 'main', 'write_event_packets']

EVENTS_TOPIC = '/event_camera/events'
FRAME_TOPIC = '/event_camera/image_raw'
EXPOSURE_TOPIC = '/event_camera/exposure'
FRAME_ID = 'camera'
ENCODINGS = ('libcaer_cmp', 'mono')


def _encode(events: NDArray[np.void], encoding: str) -> tuple[int, bytes]:
    """(time_base ns, payload) of one packet, with the project's encoders
    (deblursr_ros.decoders.encode).

    libcaer_cmp carries whole microseconds after time_base, as libcaer_driver writes it: time_base
    is the first event's time (events must sit on the sensor's microsecond grid); mono carries ns
    after time_base."""
    from deblursr_ros.decoders import encode

    time_base = int(events['t'][0])
    if encoding == 'libcaer_cmp':
        return time_base, encode.encode_libcaer_cmp(events, time_base)
    return time_base, encode.encode_mono(events, time_base)


def write_event_packets(
    bag: Any,
    topic: str,
    events: NDArray[np.void],
    height: int,
    width: int,
    packet_ns: int,
    encoding: str,
    frame_id: str,
    others: Iterable[tuple[int, str, str, Any]] = (),
) -> int:
    """Writes `events` as EventPackets of `packet_ns` of sensor time each, merged in record-time
    order with `others` ((record time, msgtype, topic, message), sorted); returns the number of
    packets.

    A packet is recorded when its slice closes; its header stamp is that time (drivers stamp host
    arrival). Empty slices are skipped, as a driver publishes nothing when no event came.
    """
    if encoding not in ENCODINGS:
        raise ValueError(f'event encoding must be one of {ENCODINGS}, got {encoding!r}')
    pending = list(others)
    k = 0
    packets = 0
    if len(events):
        start = int(events['t'][0])
        slice_ids = (events['t'] - start) // packet_ns
        bounds = np.flatnonzero(np.diff(slice_ids)) + 1
        for chunk in np.split(events, bounds):
            closes = start + (int((chunk['t'][0] - start) // packet_ns) + 1) * packet_ns
            while k < len(pending) and pending[k][0] <= closes:
                bag.write(pending[k][2], pending[k][1], pending[k][0], pending[k][3])
                k += 1
            time_base, payload = _encode(chunk, encoding)
            message = bag.event_packet(
                closes, frame_id, height, width, packets, time_base, encoding, payload
            )
            bag.write(topic, 'event_camera_msgs/msg/EventPacket', closes, message)
            packets += 1
    for t_ns, msgtype, other_topic, message in pending[k:]:
        bag.write(other_topic, msgtype, t_ns, message)
    return packets


def convert_aedat(
    source: str | Path,
    output: str | Path,
    encoding: str = 'libcaer_cmp',
    packet_us: int = 1000,
    storage: str = 'mcap',
) -> dict[str, int]:
    """AEDAT4 -> rosbag2; returns the message count per topic."""
    from deblursr_core.data.aedat import read_aedat
    from deblursr_ros.bagio import BagWriter
    from deblursr_ros.images import ImageFields

    recording = read_aedat(source)
    with BagWriter(output, storage=storage) as bag:
        others = []
        for frame in recording.frames:
            pixels = frame.pixels
            # libcaer_driver publishes mono16; 8-bit APS values scale by 257 so v / 255 is kept
            # exactly.
            mono16 = (
                pixels.astype(np.uint16) * np.uint16(257) if pixels.dtype == np.uint8 else pixels
            )
            mono16 = np.ascontiguousarray(mono16.astype('<u2'))
            fields = ImageFields(
                height=mono16.shape[0],
                width=mono16.shape[1],
                encoding='mono16',
                is_bigendian=0,
                step=mono16.shape[1] * 2,
                data=mono16.tobytes(),
            )
            stamp = frame.mid_exposure_ns
            exposure_us = round((frame.exposure_end_ns - frame.exposure_begin_ns) / 1000)
            others.append(
                (
                    frame.exposure_begin_ns,
                    'std_msgs/msg/Int32',
                    EXPOSURE_TOPIC,
                    bag.int32(exposure_us),
                )
            )
            others.append(
                (
                    frame.readout_end_ns,
                    'sensor_msgs/msg/Image',
                    FRAME_TOPIC,
                    bag.image(stamp, FRAME_ID, fields),
                )
            )
        others.sort(key=lambda r: r[0])
        write_event_packets(
            bag,
            EVENTS_TOPIC,
            recording.events,
            recording.height,
            recording.width,
            packet_us * 1000,
            encoding,
            FRAME_ID,
            others,
        )
        return dict(bag.counts)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog='aedat_to_bag', description=__doc__.split('\n\n')[0])
    parser.add_argument('source', help='.aedat4 file')
    parser.add_argument('output', help='rosbag2 folder to create')
    parser.add_argument(
        '--encoding',
        default='libcaer_cmp',
        choices=ENCODINGS,
        help='EventPacket encoding (default libcaer_cmp, what libcaer_driver publishes)',
    )
    parser.add_argument(
        '--packet-us', type=int, default=1000, help='sensor time per EventPacket (default 1000)'
    )
    parser.add_argument('--storage', default='mcap', choices=('mcap', 'sqlite3'))
    args = parser.parse_args(sys.argv[1:] if argv is None else argv)
    try:
        counts = convert_aedat(
            args.source, args.output, args.encoding, args.packet_us, args.storage
        )
    except (ValueError, OSError) as error:
        print(f'aedat_to_bag: error: {error}', file=sys.stderr)
        return 2
    for topic, count in sorted(counts.items()):
        print(f'{topic}: {count}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
