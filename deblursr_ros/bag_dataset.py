"""Training data from bags a user brings with frames and events (rosbag2 sqlite3/MCAP or ROS 1).

The frames' header stamps (mid-exposure, as libcaer_driver and rpg_dvs_ros stamp them) and the
decoded events become a stream, then samples with the HQF protocol
(``deblursr_core.data.real.samples_from_stream``), written as the library's shards. It lives on the
ROS side because it needs the bag reader and the decoders (plain numpy and rosbags, no rclpy);
the library never imports this package.

    python -m deblursr_ros.bag_dataset BAG OUT_DIR [--frames 14] [--image-topic T] [--event-topic T]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from deblursr_core.data.real import samples_from_stream
from deblursr_core.data.shards import write_meta, write_shard
from deblursr_core.errors import InputError
from deblursr_core.events import EVENT_DTYPE
from deblursr_ros.bagio import open_bag
from deblursr_ros.decoders import EventDecoder
from deblursr_ros.decoders.cdr import read_event_message
from deblursr_ros.images import image_to_luminance
from deblursr_ros.msgdefs import EVENT_MESSAGE_TYPES

__all__ = ['EVENT_TYPES', 'IMAGE_TYPE', 'convert_bag', 'main', 'read_bag_stream']

IMAGE_TYPE = 'sensor_msgs/msg/Image'
EVENT_TYPES = EVENT_MESSAGE_TYPES


def _pick(topics: dict[str, str], wanted: str | None, types: tuple[str, ...], what: str) -> str:
    if wanted is not None:
        if wanted not in topics:
            raise InputError(
                f'{what} topic {wanted!r} not in the bag; its topics are {sorted(topics)}'
            )
        return wanted
    found = sorted(t for t, ty in topics.items() if ty in types)
    if len(found) != 1:
        raise InputError(
            f'expected exactly one {what} topic of type {types}, found {found or "none"}: '
            'pass it by name'
        )
    return found[0]


def read_bag_stream(
    path: str | Path, image_topic: str | None = None, event_topic: str | None = None
) -> tuple[NDArray[np.float32], NDArray[np.int64], NDArray]:
    """Frames (F, H, W) in [0, 1], their stamps (ns) and all events (EVENT_DTYPE, sorted) of a
    bag."""
    frames, stamps, chunks = [], [], []
    decoder = EventDecoder()
    with open_bag(path) as bag:
        topics = bag.topics()
        image_topic = _pick(topics, image_topic, (IMAGE_TYPE,), 'image')
        event_topic = _pick(topics, event_topic, EVENT_TYPES, 'event')
        for topic, msgtype, _, raw in bag.messages([image_topic, event_topic]):
            if topic == event_topic:  # read in place: no message objects (decoders.cdr)
                chunks.append(decoder.decode(read_event_message(raw, msgtype)))
                continue
            msg = bag.deserialize(raw, msgtype)
            if topic == image_topic:
                frames.append(image_to_luminance(msg))
                stamps.append(
                    int(msg.header.stamp.sec) * 1_000_000_000 + int(msg.header.stamp.nanosec)
                )
    if not frames:
        raise InputError(f'{path}: no frames on {image_topic}')
    events = np.concatenate(chunks) if chunks else np.zeros(0, dtype=EVENT_DTYPE)
    events = events[np.argsort(events['t'], kind='stable')]
    order = np.argsort(stamps, kind='stable')
    return np.stack(frames)[order], np.asarray(stamps, dtype=np.int64)[order], events


def convert_bag(
    path: str | Path,
    out_dir: str | Path,
    n_frames: int = 14,
    image_topic: str | None = None,
    event_topic: str | None = None,
) -> Path:
    """A bag -> shards in ``out_dir`` (blocks of ``n_frames`` frames, blurry = their mean)."""
    frames, stamps, events = read_bag_stream(path, image_topic, event_topic)
    samples = list(samples_from_stream(frames, stamps, events, n_frames, source=Path(path).name))
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    write_shard(out / 'shard_00000.npz', samples)
    write_meta(
        out,
        {
            'split': 'real',
            'n_samples': len(samples),
            'sources': [{'name': str(path)}],
            'sample_config': {
                'height': int(frames.shape[1]),
                'width': int(frames.shape[2]),
                'n_frames': n_frames,
                'protocol': 'HQF blocks from a bag',
            },
        },
    )
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog='python -m deblursr_ros.bag_dataset',
        description='a bag with frames and events -> training/evaluation shards (HQF protocol: '
        'blocks of --frames frames, blurry = their mean)',
    )
    parser.add_argument('bag')
    parser.add_argument('out')
    parser.add_argument('--frames', type=int, default=14)
    parser.add_argument('--image-topic', default=None)
    parser.add_argument('--event-topic', default=None)
    args = parser.parse_args(argv)
    try:
        out = convert_bag(args.bag, args.out, args.frames, args.image_topic, args.event_topic)
    except (ValueError, OSError) as error:  # InputError, BagError, DecodeError: all ValueError
        print(f'error: {error}', file=sys.stderr)
        return 2
    print(f'{args.bag} -> {out}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
