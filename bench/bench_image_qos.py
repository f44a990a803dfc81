"""How many large frames deblur_node receives with each image_qos: a camera-like publisher
(reliable, KeepLast 10, as camera drivers and image_transport publish) sends 1280x720 mono8 frames
at 20 Hz into the node (its own process, no events: only the frame callback runs), and the node's
/diagnostics say how many arrived (frames_received). Writes bench/results/image_qos.json.

    tools/run.sh .venv/bin/python bench/bench_image_qos.py [--frames 200] [--rate 20]
"""

from __future__ import annotations

import argparse
import json
import pathlib
import subprocess
import sys
import threading
import time

import numpy as np

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
from common import machine_info

NODE = pathlib.Path(sys.prefix) / 'lib' / 'deblursr_ros' / 'deblur_node'


def measure(qos: str, depth: int, frames: int, rate_hz: float, width: int, height: int) -> dict:
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import Image

    child = subprocess.Popen(
        [
            str(NODE),
            '--ros-args',
            '-p',
            'model:=edi',
            '-p',
            f'image_qos:={qos}',
            '-p',
            f'image_queue_depth:={depth}',
            '-p',
            'diagnostics_period_s:=0.25',
        ],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    context = rclpy.context.Context()
    rclpy.init(context=context)
    node = rclpy.create_node('qos_bench', context=context)
    pub = node.create_publisher(
        Image,
        '/deblur_node/image_raw',
        QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE),
    )
    seen: dict[str, str] = {}

    def on_diag(msg: DiagnosticArray) -> None:
        for status in msg.status:
            for kv in status.values:
                seen[kv.key] = kv.value

    node.create_subscription(DiagnosticArray, '/diagnostics', on_diag, 10)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    spinner = threading.Thread(target=executor.spin, daemon=True)
    spinner.start()
    try:
        deadline = time.monotonic() + 60
        while (pub.get_subscription_count() == 0 or not seen) and time.monotonic() < deadline:
            time.sleep(0.05)
        time.sleep(0.5)
        image = Image(height=height, width=width, encoding='mono8', step=width)
        image.data = np.random.default_rng(0).integers(0, 256, width * height, np.uint8).tobytes()
        start = time.monotonic()
        for k in range(frames):
            image.header.stamp.sec, image.header.stamp.nanosec = (
                100 + k // 20,
                (k % 20) * 50_000_000,
            )
            pub.publish(image)
            time.sleep(max(0.0, start + (k + 1) / rate_hz - time.monotonic()))
        time.sleep(2.0)
        received = int(seen.get('frames_received', '0'))
    finally:
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown(context=context)
        child.terminate()
        child.wait(10)
    return {'image_qos': qos, 'image_queue_depth': depth, 'sent': frames, 'received': received}


def main() -> int:
    parser = argparse.ArgumentParser()
    parser.add_argument('--frames', type=int, default=200)
    parser.add_argument('--rate', type=float, default=20.0)
    parser.add_argument('--width', type=int, default=1280)
    parser.add_argument('--height', type=int, default=720)
    args = parser.parse_args()
    rows = [
        measure(qos, depth, args.frames, args.rate, args.width, args.height)
        for qos, depth in (('best_effort', 10), ('reliable', 10), ('best_effort', 100))
    ]
    for row in rows:
        print(
            f'{row["image_qos"]:>12} depth {row["image_queue_depth"]:>3}: '
            f'{row["received"]}/{row["sent"]} frames'
        )
    out = pathlib.Path(__file__).resolve().parent / 'results' / 'image_qos.json'
    out.write_text(
        json.dumps(
            {
                'machine': machine_info(),
                'frames': f'{args.width}x{args.height} mono8 at {args.rate} Hz',
                'rows': rows,
            },
            indent=2,
        )
        + '\n'
    )
    return 0


if __name__ == '__main__':
    sys.exit(main())
