"""How many events a second deblur_node takes on ~/events: a node process (``model:=edi``, no
frames: only the subscription, the decoder and the event buffer run) fed serialized event
messages by a publisher in this process at set rates, ``--seconds`` each. Per rate: the events
published and those the node decoded (its ``events_total`` once the input stops), the node's CPU
(% of one core while the messages were published, psutil) and how long after the last message
it took to catch up (to the node's diagnostics period, 0.2 s). A rate is kept up with when every
event was decoded and the node caught up within 0.5 s; the highest such rate is printed. Writes
bench/results/event_input.json.

    tools/run.sh .venv/bin/python bench/bench_event_input.py --msg-type dvs --rates 0.25 0.5 1 2 4
    tools/run.sh .venv/bin/python bench/bench_event_input.py --msg-type event_packet --rates 2 8

Rates are in M events/s, ``--events`` a message (dvs EventArray, or EventPacket in
``--encoding`` mono or evt3; a 346 x 260 sensor). The messages repeat every 20: the node sees time
step back and resets its stream then (``fault_decoder_reset``), as for a looped bag.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import threading
import time
from pathlib import Path

import numpy as np
import psutil
from common import machine_info, serialized_dvs_array

from deblursr_core.events import make_events
from deblursr_ros.decoders.encode import encode_evt3, encode_mono
from deblursr_ros.msgdefs import typestore
from deblursr_ros.tools.bag_replay import message_class

ROOT = Path(__file__).resolve().parents[1]
BIN = ROOT / '.venv' / 'bin'
TOPIC = '/deblur_node/events'
MSGTYPES = {'dvs': 'dvs_msgs/msg/EventArray', 'event_packet': 'event_camera_msgs/msg/EventPacket'}
W, H = 346, 260


def messages(kind: str, per_message: int, count: int, encoding: str = 'mono') -> list[bytes]:
    """``count`` serialized messages of ``per_message`` events each, 1 us apart across them
    (EventPacket: in ``encoding``, mono or evt3)."""
    store = typestore()
    Time, Header = store.types['builtin_interfaces/msg/Time'], store.types['std_msgs/msg/Header']
    rng = np.random.default_rng(0)
    out = []
    for m in range(count):
        t_ns = (10**6 + m * per_message + np.arange(per_message)) * 1000
        x, y = rng.integers(0, W, per_message), rng.integers(0, H, per_message)
        on = rng.integers(0, 2, per_message)
        stamp = Time(int(t_ns[0] // 10**9), int(t_ns[0] % 10**9))
        if kind == 'dvs':
            out.append(serialized_dvs_array(store, t_ns, x, y, on, int(t_ns[0]), H, W))
            continue
        events = make_events(t_ns, x, y, on * 2 - 1)
        base = int(t_ns[0]) if encoding == 'mono' else 0
        data = encode_mono(events, base) if encoding == 'mono' else encode_evt3(events)
        msg = store.types[MSGTYPES[kind]](
            Header(stamp, 'cam'), H, W, m, base, encoding, False, np.frombuffer(data, np.uint8)
        )
        out.append(bytes(store.serialize_cdr(msg, MSGTYPES[kind])))
    return out


class Peer:
    """The publisher and a /diagnostics listener, spun in a thread."""

    def __init__(self, kind: str) -> None:
        import rclpy
        from diagnostic_msgs.msg import DiagnosticArray
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.qos import QoSProfile, ReliabilityPolicy

        cls = message_class(MSGTYPES[kind])
        rclpy.init()
        self.node = rclpy.create_node('event_input_bench')
        reliable = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
        self.pub = self.node.create_publisher(cls, TOPIC, reliable)
        self.values: dict[str, str] = {}
        self.lock = threading.Lock()
        self.node.create_subscription(DiagnosticArray, '/diagnostics', self._on_diag, 10)
        self.executor = SingleThreadedExecutor()
        self.executor.add_node(self.node)
        threading.Thread(target=self.executor.spin, daemon=True).start()

    def _on_diag(self, msg) -> None:
        with self.lock:
            for status in msg.status:
                if status.name.startswith('deblur_node'):
                    self.values.update({kv.key: kv.value for kv in status.values})

    def events_total(self) -> int:
        with self.lock:
            return int(self.values.get('events_total', '0') or 0)

    def close(self) -> None:
        import rclpy

        self.executor.shutdown()
        self.node.destroy_node()
        rclpy.try_shutdown()


def run_rate(peer: Peer, node: psutil.Process, raws: list[bytes], rate_mev: float, seconds: float,
             per_message: int) -> dict:  # fmt: skip
    period = per_message / (rate_mev * 1e6)
    count = int(seconds / period)
    before = peer.events_total()
    node.cpu_percent(None)
    start = time.monotonic()
    for i in range(count):
        delay = start + i * period - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        peer.pub.publish(raws[i % len(raws)])
    sent_s = time.monotonic() - start
    cpu = node.cpu_percent(None)  # over the publishing
    published = count * per_message
    deadline, caught = time.monotonic() + 20.0, None
    while time.monotonic() < deadline:
        if peer.events_total() - before >= published:
            caught = time.monotonic()
            break
        time.sleep(0.05)
    time.sleep(1.0)  # what was still queued is decoded (or was lost)
    decoded = peer.events_total() - before
    return dict(
        rate_mev_s=rate_mev,
        published=published,
        decoded=decoded,
        publish_seconds=sent_s,
        catch_up_s=None if caught is None else caught - start - sent_s,
        node_cpu_percent=cpu,
        kept_up=decoded >= published and caught is not None and caught - start - sent_s <= 0.5,
    )


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--msg-type', choices=list(MSGTYPES), default='dvs')
    parser.add_argument('--rates', type=float, nargs='+', default=[0.25, 0.5, 1.0, 2.0, 4.0])
    parser.add_argument('--events', type=int, default=10_000, help='events a message')
    parser.add_argument(
        '--encoding', choices=('mono', 'evt3'), default='mono', help='EventPacket encoding'
    )
    parser.add_argument('--seconds', type=float, default=5.0, help='publishing time a rate')
    parser.add_argument(
        '--out', type=Path, default=ROOT / 'bench' / 'results' / 'event_input.json'
    )
    args = parser.parse_args(argv)
    raws = messages(args.msg_type, args.events, 20, args.encoding)
    node_proc = subprocess.Popen(
        [
            str(BIN / 'deblur_node'), '--ros-args',
            '-p', 'model:=edi', '-p', f'event_msg_type:={args.msg_type}',
            '-p', 'event_qos:=reliable', '-p', 'diagnostics_period_s:=0.2',
            '-p', 'log_throttle_s:=30.0', '-p', 'max_buffer_events:=20000000',
        ],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
    )  # fmt: skip
    peer = Peer(args.msg_type)
    rows = []
    try:
        deadline = time.monotonic() + 60
        while not peer.values or peer.pub.get_subscription_count() == 0:
            if node_proc.poll() is not None or time.monotonic() > deadline:
                raise RuntimeError('deblur_node did not come up')
            time.sleep(0.1)
        node = psutil.Process(node_proc.pid)
        kind = args.msg_type if args.msg_type == 'dvs' else f'EventPacket {args.encoding}'
        print(f'{kind}, {args.events:,} events a message; node: model edi, no frames')
        print(f'{"M ev/s":>7} {"published":>10} {"decoded":>10} {"catch-up s":>10} {"cpu %":>6}')
        for rate in args.rates:
            row = run_rate(peer, node, raws, rate, args.seconds, args.events)
            rows.append(row)
            catch = '-' if row['catch_up_s'] is None else f'{row["catch_up_s"]:.2f}'
            print(
                f'{rate:>7.2f} {row["published"]:>10,} {row["decoded"]:>10,} {catch:>10} '
                f'{row["node_cpu_percent"]:>6.0f}'
            )
    finally:
        peer.close()
        node_proc.terminate()
        node_proc.wait(10)
    kept = [r['rate_mev_s'] for r in rows if r['kept_up']]
    print(f'highest rate kept up with: {max(kept) if kept else "none"} M events/s')
    args.out.parent.mkdir(parents=True, exist_ok=True)
    result = dict(
        machine=machine_info(),
        msg_type=args.msg_type,
        encoding=None if args.msg_type == 'dvs' else args.encoding,
        events_per_message=args.events,
        seconds=args.seconds,
        rows=rows,
        highest_kept_up_mev_s=max(kept, default=None),
    )
    args.out.write_text(json.dumps(result, indent=2) + '\n')
    print(f'wrote {args.out}')


if __name__ == '__main__':
    main()
