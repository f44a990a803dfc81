"""deblur_node under overload: an event flood plus frames faster than the model.

Starts the installed deblur_node as a child process and feeds it, paced in wall time,
``--rate-mev`` M events/s (mono packets of ``--packet-ms`` each) and ``--frame-hz`` 346x260 frames
for ``--seconds``. Samples the child's memory (RSS) and reads its /diagnostics; prints a table and
writes bench/results/node_overload.json. What must hold: RSS stays bounded (no growth with time),
latency p99 stays bounded, drops are counted.

    tools/run.sh .venv/bin/python bench/bench_node_overload.py                 # the flood: 20 M/s, 10 s
    tools/run.sh .venv/bin/python bench/bench_node_overload.py --rate-mev 2 --seconds 4   # a quick look
    tools/run.sh .venv/bin/python bench/bench_node_overload.py --model fast --frames-per-exposure 14 \
        --rate-mev 0.4 --frame-hz 25 --seconds 120 --out bench/results/node_soak_10x.json
                                         # the soak: 10x the DAVIS346 cars recording's event rate
"""

from __future__ import annotations

import argparse
import itertools
import json
import os
import platform
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import psutil

ROOT = Path(__file__).resolve().parents[1]
NODE_EXE = Path(sys.prefix) / 'lib' / 'deblursr_ros' / 'deblur_node'
W, H = 346, 260


def packet_template(n: int, span_ns: int, seed: int = 0) -> bytes:
    """mono bytes of n random events over [0, span), reused with a new time_base per packet."""
    from deblursr_core.events import EVENT_DTYPE
    from deblursr_ros.decoders.encode import encode_mono

    rng = np.random.default_rng(seed)
    events = np.empty(n, EVENT_DTYPE)
    events['t'] = np.sort(rng.integers(0, span_ns, n))
    events['x'], events['y'] = rng.integers(0, W, n), rng.integers(0, H, n)
    events['p'] = rng.choice(np.array([-1, 1], np.int8), n)
    return encode_mono(events, 0)


def main() -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument(
        '--rate-mev', type=float, default=20.0, help='event rate, M events/s (default 20)'
    )
    parser.add_argument('--seconds', type=float, default=10.0, help='flood duration (default 10)')
    parser.add_argument('--frame-hz', type=float, default=50.0, help='frame rate (default 50)')
    parser.add_argument(
        '--packet-ms', type=float, default=5.0, help='sensor time per packet (default 5)'
    )
    parser.add_argument('--model', default='edi', help="the node's model parameter (default edi)")
    parser.add_argument('--frames-per-exposure', type=int, default=4)
    parser.add_argument(
        '--out', type=Path, default=ROOT / 'bench' / 'results' / 'node_overload.json'
    )
    args = parser.parse_args()

    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from event_camera_msgs.msg import EventPacket
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import Image

    from deblursr_ros.ros_msgs import ns_to_time

    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST')
    env.pop('ROS_LOCALHOST_ONLY', None)
    child = subprocess.Popen(
        [
            str(NODE_EXE),
            '--ros-args',
            '-p',
            f'model:={args.model}',
            '-p',
            'event_qos:=best_effort',
            '-p',
            f'frames_per_exposure:={args.frames_per_exposure}',
            '-p',
            'log_throttle_s:=2.0',
        ],
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    log_lines: list[str] = []
    threading.Thread(target=lambda: log_lines.extend(child.stdout), daemon=True).start()
    context = rclpy.context.Context()
    rclpy.init(context=context)
    node = rclpy.create_node('overload_feeder', context=context)
    qos = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
    events_pub = node.create_publisher(EventPacket, '/deblur_node/events', qos)
    image_pub = node.create_publisher(Image, '/deblur_node/image_raw', qos)
    diagnostics: list[dict[str, str]] = []
    images = [0]
    node.create_subscription(
        DiagnosticArray,
        '/diagnostics',
        lambda m: diagnostics.append({kv.key: kv.value for s in m.status for kv in s.values}),
        10,
    )
    node.create_subscription(
        Image, '/deblur_node/sharp/image_raw', lambda m: images.__setitem__(0, images[0] + 1), qos
    )
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    threading.Thread(target=executor.spin, daemon=True).start()
    proc = psutil.Process(child.pid)
    try:
        deadline = time.monotonic() + 60
        while not (
            diagnostics
            and events_pub.get_subscription_count()
            and image_pub.get_subscription_count()
        ):
            if time.monotonic() > deadline or child.poll() is not None:
                raise SystemExit(f'the node did not come up: {"".join(log_lines)}')
            time.sleep(0.05)
        rss_idle = proc.memory_info().rss
        span_ns = int(args.packet_ms * 1e6)
        per_packet = max(1, int(args.rate_mev * 1e6 * args.packet_ms / 1e3))
        template = packet_template(per_packet, span_ns)
        pixels = np.random.default_rng(1).integers(0, 256, (H, W), dtype=np.uint8).tobytes()
        frame_period_ns = int(1e9 / args.frame_hz)
        rss: list[tuple[float, int]] = []
        sent_events = sent_packets = sent_frames = 0
        late_s = 0.0
        start = time.monotonic()
        sensor0 = 10**12  # sensor time of the start: 1000 s
        next_frame_ns = frame_period_ns
        seq = 0
        while (elapsed := time.monotonic() - start) < args.seconds:
            now_ns = int(elapsed * 1e9)
            while seq * span_ns <= now_ns:  # the packets whose sensor time has passed
                packet = EventPacket(
                    width=W, height=H, encoding='mono', seq=seq, time_base=sensor0 + seq * span_ns
                )
                packet.header.stamp = ns_to_time(packet.time_base)
                packet.events = template
                events_pub.publish(packet)
                seq += 1
                sent_events += per_packet
                sent_packets += 1
            while (
                next_frame_ns + 3_000_000 <= now_ns
            ):  # mid-exposure stamp; its window is complete
                image = Image(height=H, width=W, encoding='mono8', step=W)
                image.header.stamp, image.header.frame_id = (
                    ns_to_time(sensor0 + next_frame_ns),
                    'davis',
                )
                image.data = pixels
                image_pub.publish(image)
                next_frame_ns += frame_period_ns
                sent_frames += 1
            if not rss or elapsed - rss[-1][0] >= 0.5:
                rss.append((elapsed, proc.memory_info().rss))
            late_s = max(late_s, (time.monotonic() - start) - (seq * span_ns) / 1e9)
            time.sleep(0.001)
        time.sleep(2.5)  # let the node drain and report
        final = diagnostics[-1]
        rss.append((time.monotonic() - start, proc.memory_info().rss))
        stop_start = time.monotonic()
        child.send_signal(signal.SIGTERM)
        child.wait(10)
        stop_s = time.monotonic() - stop_start
    finally:
        if child.poll() is None:
            child.kill()
        executor.shutdown(timeout_sec=1)
        rclpy.try_shutdown(context=context)

    rss_mb = [r / 2**20 for _, r in rss]
    half = len(rss_mb) // 2
    # Growth after the warm-up (the first quarter: model load, first windows, allocator pools):
    # a least-squares slope, and the mean RSS of five equal intervals of the run.
    times = np.array([t for t, _ in rss])
    values = np.array(rss_mb)
    settled = times >= 0.25 * times[-1]
    slope = (
        float(np.polyfit(times[settled], values[settled], 1)[0] * 60.0)
        if settled.sum() >= 3
        else float('nan')
    )
    edges = np.linspace(0.0, times[-1], 6)
    intervals = [
        float(values[(times >= a) & (times <= b)].mean())
        for a, b in itertools.pairwise(edges)
        if ((times >= a) & (times <= b)).any()
    ]
    result = {
        'rate_mev_s_offered': args.rate_mev,
        'rate_mev_s_sent': sent_events / args.seconds / 1e6,
        'seconds': args.seconds,
        'frame_hz': args.frame_hz,
        'model': args.model,
        'events_sent': sent_events,
        'packets_sent': sent_packets,
        'frames_sent': sent_frames,
        'events_decoded': int(final.get('events_total', 0)),
        'lost_packets': int(final.get('fault_lost_packets', 0)),
        'windows_processed': int(final.get('windows_processed', 0)),
        'windows_dropped': int(final.get('windows_dropped', 0)),
        'dropped': {
            k[len('dropped_') :]: int(v) for k, v in final.items() if k.startswith('dropped_')
        },
        'latency_p50_ms': float(final.get('latency_p50_ms', 'nan')),
        'latency_p99_ms': float(final.get('latency_p99_ms', 'nan')),
        'inference_p50_ms': float(final.get('inference_p50_ms', 'nan')),
        'sharp_frames_received': images[0],
        'rss_idle_mb': rss_idle / 2**20,
        'rss_max_mb': max(rss_mb),
        'rss_first_half_max_mb': max(rss_mb[:half] or rss_mb),
        'rss_second_half_max_mb': max(rss_mb[half:]),
        'rss_slope_mb_per_min_after_first_quarter': slope,
        'rss_mean_mb_of_five_intervals': intervals,
        'feeder_max_lag_s': late_s,
        'sigterm_exit_s': stop_s,
        'exit_code': child.returncode,
        'machine': f'{platform.processor() or platform.machine()}, {os.cpu_count()} cores',
    }
    width = max(len(k) for k in result)
    for key, value in result.items():
        print(
            f'{key:<{width}}  {value:.3f}'
            if isinstance(value, float)
            else f'{key:<{width}}  {value}'
        )
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=2) + '\n')
    print(f'wrote {args.out}')
    if child.returncode != 0:
        print('node output (tail):\n' + ''.join(log_lines[-20:]))
    return 0 if child.returncode == 0 else 1


if __name__ == '__main__':
    sys.exit(main())
