"""From an event message's serialized bytes to its decoded events: rclpy's message conversion
(what a typed subscription hands a callback) or rosbags' deserialization, then the decoder,
against the bytes read in place (``deblursr_ros.decoders.cdr``, what the node and the bag tools
do) then the decoder. Per message and per event, CPU time of this process, best of ``--repeat``;
the ratio is in place / rclpy (in place / rosbags where rclpy or the message package is
missing). Prints a table, writes bench/results/message_read.json.

    tools/run.sh .venv/bin/python bench/bench_message_read.py [--repeat 5]
"""

from __future__ import annotations

import argparse
import json
import os
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
from common import machine_info, serialized_dvs_array

from deblursr_ros import EventDecoder
from deblursr_ros.bagio import open_bag
from deblursr_ros.decoders.cdr import read_event_message
from deblursr_ros.msgdefs import typestore
from deblursr_ros.tools.bag_replay import message_class

ROOT = Path(__file__).resolve().parents[1]
REAL = Path(os.environ.get('DEBLURSR_REAL_DATA') or ROOT.parent / 'shared' / 'data' / 'real')
DVS = 'dvs_msgs/msg/EventArray'


def bag_case(label: str, path: Path) -> tuple[str, str, list[bytes]] | None:
    if not path.exists():
        return None
    with open_bag(path) as bag:
        records = [(mt, bytes(raw)) for _, mt, _, raw in bag.messages() if 'Event' in mt]
    return label, records[0][0], [raw for _, raw in records]


def dvs_case(per_message: int, messages: int) -> tuple[str, str, list[bytes]]:
    """dvs_msgs/EventArray messages of a DAVIS346 (346 x 260), 1 us apart."""
    store = typestore()
    rng = np.random.default_rng(0)
    raws = []
    for m in range(messages):
        t_ns = (m * per_message + np.arange(per_message)) * 1000
        x, y = rng.integers(0, 346, per_message), rng.integers(0, 260, per_message)
        raws.append(serialized_dvs_array(store, t_ns, x, y, rng.integers(0, 2, per_message)))
    return f'dvs EventArray, {per_message:,} events a message', DVS, raws


def rclpy_reader(msgtype: str) -> Callable[[bytes], object] | None:
    """rclpy's deserialization of ``msgtype``; None where rclpy or the message package is
    missing."""
    try:
        from rclpy.serialization import deserialize_message

        cls = message_class(msgtype)
    except (ImportError, ValueError):
        return None
    return lambda raw: deserialize_message(raw, cls)


def cpu_per_message(read: Callable[[bytes], object], raws: list[bytes], repeat: int) -> tuple:
    """(CPU seconds a message, events) of reading then decoding every message, best of
    ``repeat`` passes with a fresh decoder."""
    EventDecoder().decode(read(raws[0]))  # compiled decoders load
    best, n = float('inf'), 0
    for _ in range(repeat):
        decoder = EventDecoder()
        c0 = time.process_time()
        n = sum(decoder.decode(read(raw)).size for raw in raws)
        best = min(best, time.process_time() - c0)
    return best / len(raws), n


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--repeat', type=int, default=5, help='best of this many passes')
    parser.add_argument(
        '--out', type=Path, default=ROOT / 'bench' / 'results' / 'message_read.json'
    )
    args = parser.parse_args(argv)
    store = typestore()
    cases = [
        bag_case('DAVIS346 libcaer_cmp (bags/davis346_cars)', ROOT / 'bags' / 'davis346_cars'),
        bag_case('evt3 (real test_events_1)', REAL / 'ros_event_camera_py' / 'test_events_1'),
        bag_case('evt3 (real test_events_2)', REAL / 'ros_event_camera_py' / 'test_events_2'),
        dvs_case(1_000, 40),
        dvs_case(10_000, 8),
    ]
    rows = []
    print(
        f'{"case":<44} {"msgs":>5} {"ev/msg":>7} {"rclpy us":>9} {"rosbags us":>10} '
        f'{"in place us":>11} {"ns/ev":>6} {"ratio":>6}'
    )
    for case in cases:
        if case is None:
            continue
        label, msgtype, raws = case
        place, n = cpu_per_message(
            lambda r, t=msgtype: read_event_message(r, t), raws, args.repeat
        )
        bags, _ = cpu_per_message(
            lambda r, t=msgtype: store.deserialize_cdr(r, t), raws, args.repeat
        )
        rclpy_read = rclpy_reader(msgtype)
        typed = cpu_per_message(rclpy_read, raws, args.repeat)[0] if rclpy_read else None
        ratio = place / (typed if typed is not None else bags)
        rows.append(
            dict(
                case=label,
                msgtype=msgtype,
                messages=len(raws),
                events=n,
                rclpy_us=None if typed is None else typed * 1e6,
                rosbags_us=bags * 1e6,
                in_place_us=place * 1e6,
                in_place_ns_per_event=place * len(raws) / max(n, 1) * 1e9,
                ratio=ratio,
            )
        )
        typed_text = '-' if typed is None else f'{typed * 1e6:.1f}'
        print(
            f'{label:<44} {len(raws):>5} {n // len(raws):>7,} {typed_text:>9} '
            f'{bags * 1e6:>10.1f} {place * 1e6:>11.1f} '
            f'{rows[-1]["in_place_ns_per_event"]:>6.1f} {ratio:>6.3f}'
        )
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(
        json.dumps(dict(machine=machine_info(), repeat=args.repeat, rows=rows), indent=2) + '\n'
    )
    print(f'wrote {args.out}')


if __name__ == '__main__':
    main()
