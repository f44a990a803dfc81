"""What the node's own Python costs on the threads that hold the GIL, per message, two ways each.

The spin loop: one ``spin_once`` a callback with ``context.ok()`` before and after it, against
``spinning.spin_for_unless_shutdown`` (every callback of 0.1 s from the EventsExecutor's C++
loop), measured as the spinning thread's CPU time per message while another process publishes
``--rate`` raw messages a second of ``--size`` bytes to an empty callback. Publishing a window's
14 sharp images at 346 x 260: rclpy's Image messages against the bytes of
``ros_msgs.serialize_image``, wall time of the publish calls with a subscriber in another
process. Medians over ``--repeat`` runs, alternating, and the ratio new / old. Prints a table,
writes bench/results/node_gil.json.

    tools/run.sh .venv/bin/python bench/bench_node_gil.py [--repeat 3]
"""

from __future__ import annotations

# isort: off
import deblursr_core  # noqa: F401 - before torch loads: the library's OpenMP policy (openmp.py)

# isort: on

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
from common import machine_info

ROOT = Path(__file__).resolve().parents[1]
TOPIC = '/bench_node_gil'


def _qos():
    from rclpy.qos import QoSProfile, ReliabilityPolicy

    return QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)


def publisher(kind: str, rate: float, size: int, seconds: float) -> None:
    """The other process: raw messages at ``rate`` a second, or a subscriber to the images."""
    import rclpy
    from sensor_msgs.msg import Image
    from std_msgs.msg import UInt8MultiArray

    rclpy.init()
    node = rclpy.create_node('bench_node_gil_peer')
    if kind == 'images':
        node.create_subscription(Image, TOPIC, lambda _raw: None, _qos(), raw=True)
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            rclpy.spin_once(node, timeout_sec=0.1)
        return
    pub = node.create_publisher(UInt8MultiArray, TOPIC, _qos())
    msg = UInt8MultiArray()
    msg.data = bytes(size)
    deadline = time.monotonic() + 10.0
    while pub.get_subscription_count() == 0 and time.monotonic() < deadline:
        time.sleep(0.01)
    start = time.monotonic()
    sent = 0
    while time.monotonic() - start < seconds:
        pub.publish(msg)
        sent += 1
        time.sleep(max(0.0, start + sent / rate - time.monotonic()))


def spin_cost(mode: str, rate: float, size: int, seconds: float) -> float:
    """us of this thread's CPU a message, spinning ``mode`` ('once' or 'turns')."""
    import rclpy
    from rclpy.experimental import EventsExecutor
    from std_msgs.msg import UInt8MultiArray

    from deblursr_ros.spinning import spin_for_unless_shutdown

    context = rclpy.Context()
    context.init()
    node = rclpy.create_node('bench_node_gil', context=context)
    got = [0]

    def count(_raw: bytes) -> None:
        got[0] += 1

    node.create_subscription(UInt8MultiArray, TOPIC, count, _qos(), raw=True)
    executor = EventsExecutor(context=context)
    executor.add_node(node)
    peer = subprocess.Popen(
        [sys.executable, __file__, '--peer', 'events', '--rate', str(rate), '--size', str(size),
         '--seconds', str(seconds + 1.0)],
    )  # fmt: skip
    try:
        deadline = time.monotonic() + 15.0
        while got[0] == 0 and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.1)
        cpu0, got0, end = time.thread_time(), got[0], time.monotonic() + seconds
        while time.monotonic() < end:
            if mode == 'once':  # the loop before: a turn a callback, the context checked around it
                if context.ok():
                    executor.spin_once(timeout_sec=0.1)
                    context.ok()
            else:
                spin_for_unless_shutdown(executor, context, 0.1)
        cpu, messages = time.thread_time() - cpu0, got[0] - got0
    finally:
        peer.wait(30)
        executor.shutdown()
        node.destroy_node()
        context.shutdown()
    return cpu / max(messages, 1) * 1e6


def publish_cost(mode: str) -> float:
    """ms of wall time to publish a window's 14 images at 346 x 260 mono8 (median of 30)."""
    import rclpy
    from sensor_msgs.msg import Image

    from deblursr_ros.images import luminance_stack_to_fields
    from deblursr_ros.ros_msgs import make_image, serialize_image

    context = rclpy.Context()
    context.init()
    node = rclpy.create_node('bench_node_gil', context=context)
    pub = node.create_publisher(Image, TOPIC, _qos())
    peer = subprocess.Popen([sys.executable, __file__, '--peer', 'images', '--seconds', '60'])
    try:
        deadline = time.monotonic() + 15.0
        while pub.get_subscription_count() == 0 and time.monotonic() < deadline:
            time.sleep(0.01)
        frames = np.random.default_rng(0).random((14, 260, 346), dtype=np.float32)
        fields = luminance_stack_to_fields(frames, 'mono8')
        times = []
        for _ in range(30 + 5):
            start = time.perf_counter()
            if mode == 'message':
                for i, f in enumerate(fields):
                    pub.publish(make_image(f, 1000 + i, 'davis'))
            else:
                for i, f in enumerate(fields):
                    pub.publish(serialize_image(f, 1000 + i, 'davis'))
            times.append(time.perf_counter() - start)
            time.sleep(0.04)  # a window's period at 25 Hz: the subscriber keeps up
    finally:
        peer.kill()
        peer.wait(10)
        node.destroy_node()
        context.shutdown()
    return float(np.median(times[5:]) * 1e3)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--repeat', type=int, default=3)
    parser.add_argument('--rate', type=float, default=1000.0, help='messages/s to the spin loop')
    parser.add_argument('--size', type=int, default=400, help='bytes a message (a DAVIS packet)')
    parser.add_argument('--seconds', type=float, default=4.0)
    parser.add_argument('--peer', choices=['events', 'images'], help=argparse.SUPPRESS)
    parser.add_argument('--out', type=Path, default=ROOT / 'bench' / 'results' / 'node_gil.json')
    args = parser.parse_args()
    if args.peer:
        publisher(args.peer, args.rate, args.size, args.seconds)
        return
    import rclpy

    rclpy.init()
    spins: dict[str, list[float]] = {'once': [], 'turns': []}
    publishes: dict[str, list[float]] = {'message': [], 'serialized': []}
    for _ in range(args.repeat):  # alternating, so that a phase of the machine hits both
        for mode in spins:
            spins[mode].append(spin_cost(mode, args.rate, args.size, args.seconds))
        for mode in publishes:
            publishes[mode].append(publish_cost(mode))
    rows = [
        {
            'case': f'spin loop, us of CPU a message ({args.rate:g}/s, {args.size} B)',
            'old': 'spin_once a callback',
            'old_value': float(np.median(spins['once'])),
            'new': 'spin_for_unless_shutdown (0.1 s turns)',
            'new_value': float(np.median(spins['turns'])),
            'runs': spins,
        },
        {
            'case': "publish a window's 14 images 346 x 260 mono8, ms",
            'old': 'rclpy Image messages',
            'old_value': float(np.median(publishes['message'])),
            'new': 'serialize_image bytes',
            'new_value': float(np.median(publishes['serialized'])),
            'runs': publishes,
        },
    ]
    print(f'{"case":58s} {"old":>8s} {"new":>8s} {"new/old":>8s}')
    for row in rows:
        row['ratio'] = row['new_value'] / row['old_value']
        print(
            f'{row["case"]:58s} {row["old_value"]:8.2f} {row["new_value"]:8.2f} {row["ratio"]:8.2f}'
        )
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps({'machine': machine_info(), 'rows': rows}, indent=2) + '\n')
    print(f'wrote {args.out}')
    rclpy.shutdown()


if __name__ == '__main__':
    main()
