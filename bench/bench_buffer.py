"""The node's input side per event packet, in steady state: ``EventBuffer.add`` with the buffer
holding its 2 s (the node's ``max_buffer_duration_s``) of packets of a given size and rate, and
the whole ``InputPipeline.on_event_bytes`` (read in place, decode, buffer) on bags/davis346_cars
looped 40 times (time-shifted). CPU time a packet over the last two thirds of the packets, best
of ``--repeat``. Prints a table, writes bench/results/buffer.json.

    tools/run.sh .venv/bin/python bench/bench_buffer.py [--repeat 3]
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
from common import machine_info

from deblursr_core.events import EVENT_DTYPE
from deblursr_ros.bagio import open_bag
from deblursr_ros.msgdefs import typestore
from deblursr_ros.params import NodeParams
from deblursr_ros.pipeline import InputPipeline
from deblursr_ros.window import EventBuffer

ROOT = Path(__file__).resolve().parents[1]
# (events a packet, packets a second): a DAVIS346 (bags/davis346_cars), busier sensors
CASES = ((39, 1170), (1000, 2000), (5000, 1000))


def packets(count: int, size: int, rate: int, seed: int = 0) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    out = []
    for i in range(count):
        events = np.empty(size, EVENT_DTYPE)
        events['t'] = np.sort(rng.integers(0, 10**9 // rate, size)) + i * 10**9 // rate
        events['x'], events['y'] = rng.integers(0, 346, size), rng.integers(0, 260, size)
        events['p'] = 1
        out.append(events)
    return out


def buffer_us(chunks: list[np.ndarray], repeat: int) -> tuple[float, int]:
    params = NodeParams()
    best, held = float('inf'), 0
    for _ in range(repeat):
        buffer = EventBuffer(params.max_buffer_events, round(params.max_buffer_duration_s * 1e9))
        start = len(chunks) // 3
        for events in chunks[:start]:  # fill: the bounds reached
            buffer.add(events)
        c0 = time.process_time()
        for events in chunks[start:]:
            buffer.add(events)
        best = min(best, (time.process_time() - c0) / (len(chunks) - start))
        held = buffer.chunk_count
    return best * 1e6, held


def looped_bag(loops: int) -> tuple[str, list[bytes]]:
    """The davis346_cars event messages ``loops`` times, each loop's times, stamps and sequence
    numbers after the last's, serialized."""
    store = typestore()
    Header, Time = store.types['std_msgs/msg/Header'], store.types['builtin_interfaces/msg/Time']
    with open_bag(ROOT / 'bags' / 'davis346_cars') as bag:
        records = [
            (mt, store.deserialize_cdr(raw, mt))
            for topic, mt, _, raw in bag.messages()
            if topic.endswith('events')
        ]
    msgtype = records[0][0]
    span = records[-1][1].time_base - records[0][1].time_base + 10**6
    raws = []
    for loop in range(loops):
        for _, msg in records:
            stamp = msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec + loop * span
            shifted = type(msg)(
                Header(Time(stamp // 10**9, stamp % 10**9), msg.header.frame_id),
                msg.height, msg.width, len(raws), msg.time_base + loop * span,
                msg.encoding, msg.is_bigendian, msg.events,
            )  # fmt: skip
            raws.append(bytes(store.serialize_cdr(shifted, msgtype)))
    return msgtype, raws


def pipeline_us(msgtype: str, raws: list[bytes], repeat: int) -> float:
    best = float('inf')
    for _ in range(repeat):
        pipe = InputPipeline(NodeParams())
        start = len(raws) // 3
        for i, raw in enumerate(raws[:start]):
            pipe.on_event_bytes(raw, msgtype, 0.001 * i)
        c0 = time.process_time()
        for i, raw in enumerate(raws[start:], start):
            pipe.on_event_bytes(raw, msgtype, 0.001 * i)
        best = min(best, (time.process_time() - c0) / (len(raws) - start))
        assert not pipe.faults and not pipe.dropped, (pipe.faults, pipe.dropped)
    return best * 1e6


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--repeat', type=int, default=3, help='best of this many passes')
    parser.add_argument('--out', type=Path, default=ROOT / 'bench' / 'results' / 'buffer.json')
    args = parser.parse_args(argv)
    rows = []
    print(f'{"case":<52} {"us/packet":>9} {"chunks":>7}')
    for size, rate in CASES:
        seconds = max(6.0, 3 * NodeParams().max_buffer_duration_s)
        us, chunks = buffer_us(packets(int(seconds * rate), size, rate), args.repeat)
        label = f'EventBuffer.add, {size:,} events a packet, {rate:,}/s'
        rows.append(dict(case=label, us_per_packet=us, chunks_held=chunks))
        print(f'{label:<52} {us:>9.1f} {chunks:>7}')
    msgtype, raws = looped_bag(40)
    us = pipeline_us(msgtype, raws, args.repeat)
    label = f'InputPipeline.on_event_bytes, davis346_cars x 40 ({len(raws):,})'
    rows.append(dict(case=label, us_per_packet=us))
    print(f'{label:<52} {us:>9.1f}')
    args.out.parent.mkdir(parents=True, exist_ok=True)
    result = dict(machine=machine_info(), repeat=args.repeat, rows=rows)
    args.out.write_text(json.dumps(result, indent=2) + '\n')
    print(f'wrote {args.out}')


if __name__ == '__main__':
    main()
