"""deblur_node while bags are replayed at 1x, 2x, 4x: latency, sustained frame rate, CPU, memory.

Each run starts the installed ``deblur_node`` and ``bag_replay --loop`` as separate processes
(the node's private topics remapped onto the bag's ``/event_camera/*``) and listens in this
process to the replayed frames and event packets and to the node's sharp frames and
/diagnostics. Prints a table, writes bench/results/node.json.

    tools/run.sh .venv/bin/python bench/bench_node.py                  # both bags, 1x 2x 4x, 8 s
    tools/run.sh .venv/bin/python bench/bench_node.py --rates 1 2 4 8 16 --seconds 15
    tools/run.sh .venv/bin/python bench/bench_node.py --soak           # + 2 min at 10x: RSS

What is measured, per run:
- latency: the node's own figure (frame arrival -> last sharp frame published, from
  /diagnostics: the real-time target's), and from a frame's arrival here to its first sharp frame
  received here; p50 / p99 over every frame of every loop of the bag. With ``--listen-events``
  the window [t0, t1] closes instead (in wall time) when both its frame and the first event
  packet whose slice ends after t1 have been received here (the node needs an event past t1 or
  its timeout). Off by default: on 2 cores the listener's 1,000 packets/s took 45 % of a core
  (rclpy's Python executor wakes once per message) beside the node it measures;
- input frames/s (frames received here), input events/s (the node's ``events_total``), output
  sharp frames/s, windows the node dropped as
  ``overload`` (the model slower than the frames) and in all; inputs lost in the node's
  subscription queues before any callback runs: frames (published after the node's first report
  here, minus its ``frames_accepted``) and event packets (gaps in EventPacket.seq, the node's
  ``fault_lost_packets``); the sustained input frame rate is the highest one of the runs with no
  overload drop and no input lost;
- CPU use of the node and of the replay (psutil, % of one core), the node's by thread (its main
  thread, which spins the executor and runs every callback; its other Python threads, the inference
  workers and the compiled passes' pool, busiest first; DDS's threads together), and the node's RSS
  (max, and the slope over the run; ``--soak``: 2 minutes at ``--soak-rate`` x the recorded event
  rate);
- the machine's speed then: ResNet-18 on one thread in this process just before and after each
  run (``resnet18.Yardstick``), and the node's inference p50 / p99 as ratios to it;
- with ``--watchdog DIR``: the node's stalls, every time a thread in it that sleeps 2 ms at a time
  woke more than 15 ms late (kept off a CPU or the GIL), with what its other threads were doing
  (``bench/watchdog/sitecustomize.py``, loaded into the node's process only).
The model: ``--model`` (default: the shipped ``fast`` if present, else a ``fast``-preset
checkpoint with random weights written to a temporary folder: the same cost, so the same timing).
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import statistics
import struct
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import psutil
from common import machine_info
from resnet18 import Yardstick

from deblursr_ros.params import NodeParams

ROOT = Path(__file__).resolve().parents[1]
BIN = Path(sys.prefix) / 'lib' / 'deblursr_ros'
BAGS = {'davis346_cars': ROOT / 'bags' / 'davis346_cars', 'synthetic': ROOT / 'bags' / 'synthetic'}
# each bag's frame size, the node's warm_up_size (as a user sets it for the camera)
FRAME_SIZES = {'davis346_cars': '260x346', 'synthetic': '128x160'}
CAMERA = '/event_camera'
SHARP = '/deblur_node/sharp/image_raw'


@dataclass
class Traffic:
    """What this process received, with wall-clock receive times (time.monotonic())."""

    frames: list[tuple[float, int]] = field(default_factory=list)  # (rx, stamp ns)
    packets: list[tuple[float, int]] = field(default_factory=list)  # (rx, slice end ns)
    sharp: list[tuple[float, int]] = field(default_factory=list)  # (rx, stamp ns)
    exposure_us: list[tuple[float, int]] = field(default_factory=list)
    diagnostics: dict[str, str] = field(default_factory=dict)
    diagnostics_rx: float = 0.0  # when the latest /diagnostics arrived
    overloads: list[tuple[float, int]] = field(default_factory=list)  # (rx, new overload drops)
    listened_events: bool = False  # packets recorded (--listen-events)
    lock: threading.Lock = field(default_factory=threading.Lock)


def make_model(choice: str | None, folder: Path) -> tuple[str, str]:
    """(the node's model parameter, a description)."""
    from deblursr_core.deblurrer import MODELS_DIR, SHIPPED_MODELS

    if choice:
        return choice, choice
    if (MODELS_DIR / SHIPPED_MODELS['fast']).is_file():
        return 'fast', 'fast (shipped weights)'
    import torch

    from deblursr_core.checkpoint import save_checkpoint
    from deblursr_core.network import DeblurSRNet, ModelConfig

    torch.manual_seed(0)
    cfg = ModelConfig.preset('fast')
    net = DeblurSRNet(cfg)
    with torch.no_grad():  # non-zero output weights: keypoints and slopes are not all trivial
        net.head.out.weight.normal_(0.0, 0.05)
    path = save_checkpoint(folder / 'fast_random.pt', net, cfg, note='random weights, timing only')
    return str(path), 'fast preset, random weights (no shipped fast.pt yet; same cost)'


def percentile(values: list[float], q: float) -> float:
    if not values:
        return float('nan')
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, round(q / 100 * (len(ordered) - 1)))]


def loops(items: list[tuple[float, int]], jump_ns: int = 10**9) -> list[int]:
    """Loop index of every (rx, sensor time) item: a new loop when the time steps back."""
    index, out, last = 0, [], None
    for _, t in items:
        if last is not None and t < last - jump_ns // 10:
            index += 1
        out.append(index)
        last = t
    return out


def latencies_ms(traffic: Traffic, exposure_default_us: int, per_window: int) -> list[float]:
    """Window closing -> first sharp frame of that window, per deblurred frame.

    The node publishes the ``per_window`` sharp frames of a window one after another, so the
    received sharp frames fall into groups of ``per_window``; a group belongs to the latest
    frame received before it whose exposure holds its stamps and whose window had closed (the bag
    loops, so stamps recur).
    """
    frames, packets, sharp = traffic.frames, traffic.packets, traffic.sharp
    frame_loop, packet_loop = loops(frames), loops(packets)
    windows = []  # (rx, t0, t1, closed) per input frame
    for (rx, stamp), loop in zip(frames, frame_loop, strict=True):
        exposure_ns = 1000 * next(
            (e for r, e in reversed(traffic.exposure_us) if r <= rx), exposure_default_us
        )
        t0, t1 = stamp - exposure_ns // 2, stamp + exposure_ns // 2  # stamp_position mid
        closing = next(
            (
                r
                for (r, end), lp in zip(packets, packet_loop, strict=True)
                if lp == loop and end > t1
            ),
            None,
        )
        if not traffic.listened_events:
            closing = rx
        windows.append((rx, t0, t1, None if closing is None else max(rx, closing)))
    out, used = [], set()
    for g in range(0, len(sharp) - per_window + 1, per_window):
        first_rx, first = sharp[g]
        last = sharp[g + per_window - 1][1]
        match = None
        for i, (rx, t0, t1, closed) in enumerate(windows):
            if rx > first_rx:
                break
            # the node answers a window once it closed (or after window_timeout_s, 0.5 s)
            closed_before = closed is not None and closed <= first_rx
            if t0 <= first and last <= t1 and closed_before and i not in used:
                match = i  # the latest one wins
        if match is not None:
            used.add(match)
            out.append((first_rx - windows[match][3]) * 1e3)
    return out


def cdr_stamp_ns(data: bytes) -> int:
    """header.stamp of a serialized message that starts with a std_msgs/Header (Image,
    EventPacket): after the 4-byte CDR encapsulation, int32 sec and uint32 nanosec, in the byte
    order the encapsulation names (0x0001: little-endian)."""
    order = '<' if data[1] == 1 else '>'
    sec, nanosec = struct.unpack_from(order + 'iI', data, 4)
    return sec * 1_000_000_000 + nanosec


class Listener:
    """A rclpy node in this process: records the bag's traffic and the node's answers."""

    def __init__(self, listen_events: bool = False) -> None:
        import rclpy
        from diagnostic_msgs.msg import DiagnosticArray
        from event_camera_msgs.msg import EventPacket
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.qos import QoSProfile, ReliabilityPolicy
        from sensor_msgs.msg import Image
        from std_msgs.msg import Int32

        self.traffic = Traffic(listened_events=listen_events)
        self.context = rclpy.context.Context()
        rclpy.init(context=self.context)
        self.node = rclpy.create_node('bench_node_listener', context=self.context)
        qos = QoSProfile(depth=1000, reliability=ReliabilityPolicy.BEST_EFFORT)
        reliable = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)

        def add(kind: str, value) -> None:
            with self.traffic.lock:
                getattr(self.traffic, kind).append((time.monotonic(), value))

        # Frames, event packets and sharp frames arrive serialized (raw=True): only the header
        # stamp is read, so this process does not spend a core deserializing 350 images/s on the
        # 2 cores the node is measured on.
        def raw(kind: str):
            return lambda data: add(kind, cdr_stamp_ns(data))

        self.node.create_subscription(Image, f'{CAMERA}/image_raw', raw('frames'), qos, raw=True)
        if listen_events:
            self.node.create_subscription(
                EventPacket, f'{CAMERA}/events', raw('packets'), qos, raw=True
            )
        self.node.create_subscription(
            Int32, f'{CAMERA}/exposure', lambda m: add('exposure_us', int(m.data)), reliable
        )
        self.node.create_subscription(Image, SHARP, raw('sharp'), reliable, raw=True)
        self.node.create_subscription(DiagnosticArray, '/diagnostics', self._on_diagnostics, 10)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        threading.Thread(target=self.executor.spin, daemon=True).start()

    def _on_diagnostics(self, msg) -> None:
        values = {kv.key: kv.value for s in msg.status if s.hardware_id for kv in s.values}
        if any(s.name.startswith('deblur_node') for s in msg.status):
            with self.traffic.lock:
                before = float(self.traffic.diagnostics.get('dropped_overload', 0) or 0)
                now = float(values.get('dropped_overload', 0) or 0)
                if now > before:
                    self.traffic.overloads.append((time.monotonic(), int(now - before)))
                self.traffic.diagnostics = values
                self.traffic.diagnostics_rx = time.monotonic()

    def reset(self) -> Traffic:
        with self.traffic.lock:
            old, self.traffic = self.traffic, Traffic()
        return old

    def close(self) -> None:
        import rclpy

        self.executor.shutdown(timeout_sec=1)
        rclpy.try_shutdown(context=self.context)


def cpu_seconds(proc: psutil.Process) -> float:
    try:
        t = proc.cpu_times()
        return t.user + t.system
    except psutil.Error:
        return float('nan')


def thread_cpu_seconds(proc: psutil.Process) -> dict[int, tuple[str, float]]:
    """{thread id: (its name, user + system CPU seconds)} of a running process ({} once it
    has gone). Linux names a thread in /proc/PID/task/TID/comm: Python's threads keep the
    process's name there, DDS's threads their own."""
    out = {}
    try:
        threads = proc.threads()
    except psutil.Error:
        return out
    for t in threads:
        try:
            name = Path(f'/proc/{proc.pid}/task/{t.id}/comm').read_text().strip()
        except OSError:
            name = '?'
        out[t.id] = (name, t.user_time + t.system_time)
    return out


def thread_cpu_percent(
    pid: int,
    before: dict[int, tuple[str, float]],
    after: dict[int, tuple[str, float]],
    wall: float,
) -> dict:
    """The node's CPU between two ``thread_cpu_seconds`` samples, % of one core: its main
    thread (the executor and every callback), its other threads (inference workers, the
    compiled passes' pool) busiest first where over 1 %, and DDS's together."""
    used = {
        tid: (name, cpu - before.get(tid, (name, 0.0))[1]) for tid, (name, cpu) in after.items()
    }
    main = 100 * used.get(pid, ('', 0.0))[1] / wall
    dds = 100 * sum(cpu for name, cpu in used.values() if name.startswith('dds.')) / wall
    others = sorted(
        (
            100 * cpu / wall
            for tid, (name, cpu) in used.items()
            if tid != pid and not name.startswith('dds.')
        ),
        reverse=True,
    )
    return {
        'main': round(main, 1),
        'other_threads': [round(c, 1) for c in others if c > 1.0],
        'dds': round(dds, 1),
    }


def stop(child: subprocess.Popen, timeout: float = 10.0) -> None:
    if child.poll() is None:
        child.send_signal(signal.SIGINT)
        try:
            child.wait(timeout)
        except subprocess.TimeoutExpired:
            child.kill()
            child.wait()


def run_one(
    listener: Listener, bag: Path, rate: float, seconds: float, model: str, args, env
) -> dict:
    node_env = dict(env)
    watchdog = None
    if args.watchdog is not None:  # bench/watchdog/sitecustomize.py, in the node's process only
        args.watchdog.mkdir(parents=True, exist_ok=True)
        watchdog = args.watchdog / f'watchdog_{bag.name}_{rate:g}x.json'
        watchdog.unlink(missing_ok=True)
        node_env['DEBLURSR_WATCHDOG_OUT'] = str(watchdog)
        node_env['PYTHONPATH'] = os.pathsep.join(
            p for p in (str(ROOT / 'bench' / 'watchdog'), env.get('PYTHONPATH')) if p
        )
    node = subprocess.Popen(
        [
            str(BIN / 'deblur_node'),
            '--ros-args',
            '-r',
            f'~/events:={CAMERA}/events',
            '-r',
            f'~/image_raw:={CAMERA}/image_raw',
            '-r',
            f'~/exposure:={CAMERA}/exposure',
            '-p',
            f'model:={model}',
            '-p',
            f'num_threads:={args.threads}',
            '-p',
            f'executor:={args.executor}',
            '-p',
            f'frames_per_exposure:={args.frames_per_exposure}',
            '-p',
            f'threshold_interval:={args.threshold_interval}',
            '-p',
            f'inference_workers:={args.workers}',
            '-p',
            f'warm_up_size:={FRAME_SIZES.get(bag.name, "")}',
            '-p',
            'diagnostics_period_s:=0.5',
            '-p',
            'log_throttle_s:=5.0',
        ],
        env=node_env,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    log: list[str] = []
    reader = threading.Thread(target=lambda: log.extend(node.stdout), daemon=True)
    reader.start()
    replay = None
    try:
        deadline = time.monotonic() + 90
        while not listener.traffic.diagnostics:  # the node is up once it reports
            if node.poll() is not None or time.monotonic() > deadline:
                raise RuntimeError(f'deblur_node did not come up: {"".join(log[-20:])}')
            time.sleep(0.1)
        node_proc = psutil.Process(node.pid)
        listener.reset()
        replay = subprocess.Popen(
            [
                str(BIN / 'bag_replay'),
                str(bag),
                '--rate',
                str(rate),
                '--loop',
                '--topics',
                f'{CAMERA}/events',
                f'{CAMERA}/image_raw',
                f'{CAMERA}/exposure',
                '--wait-for-subscribers',
                '10',
            ],
            env=env,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
            text=True,
        )
        replay_proc = psutil.Process(replay.pid)
        while not listener.traffic.frames and not listener.traffic.packets:
            if replay.poll() is not None or time.monotonic() > deadline:
                raise RuntimeError(f'bag_replay published nothing: {replay.stderr.read()}')
            time.sleep(0.05)
        start = time.monotonic()
        node_cpu0, replay_cpu0 = cpu_seconds(node_proc), cpu_seconds(replay_proc)
        threads0 = thread_cpu_seconds(node_proc)
        with listener.traffic.lock:
            diag0, diag0_rx = dict(listener.traffic.diagnostics), listener.traffic.diagnostics_rx
        rss: list[tuple[float, float]] = []
        while (elapsed := time.monotonic() - start) < seconds:
            rss.append((elapsed, node_proc.memory_info().rss / 2**20))
            time.sleep(min(1.0, seconds / 20))
        node_cpu = cpu_seconds(node_proc) - node_cpu0
        replay_cpu = cpu_seconds(replay_proc) - replay_cpu0
        threads1 = thread_cpu_seconds(node_proc)
        wall = time.monotonic() - start
        stop(replay)
        time.sleep(1.5)  # the last windows drain, the node reports once more
        traffic = listener.reset()
        stream_start_wall = time.time() - (time.monotonic() - start)
    finally:
        if replay is not None:
            stop(replay)
        stop(node)
        if args.node_log is not None:  # the node's own log of the run, for its warnings' times
            reader.join(5)
            args.node_log.mkdir(parents=True, exist_ok=True)
            (args.node_log / f'node_{bag.name}_{rate:g}x.log').write_text(''.join(log))
    diag = traffic.diagnostics

    def count(key: str, values: dict) -> int:
        return int(float(values.get(key, 0) or 0))

    frames_in = sum(1 for rx, _ in traffic.frames if rx - start <= wall)
    # Losses before any callback of the node runs (its subscription queues overflowing): the
    # frames published after the first report against the node's own count of frames it took,
    # and the event packets missing from the node's EventPacket.seq sequence.
    frames_sent = sum(1 for rx, _ in traffic.frames if rx > diag0_rx)
    frames_taken = count('frames_accepted', diag) - count('frames_accepted', diag0)
    lat = latencies_ms(traffic, args.exposure_us, args.frames_per_exposure)
    half = len(rss) // 2
    settled = rss[len(rss) // 4 :]  # leave out the warm-up (first allocations, first windows)
    slope = (
        statistics.linear_regression([e for e, _ in settled], [m for _, m in settled]).slope * 60
        if len(settled) > 2
        else float('nan')
    )
    return dict(
        bag=bag.name,
        rate=rate,
        seconds=wall,
        input_frames=frames_in,
        input_fps=frames_in / wall,
        output_frames=len(traffic.sharp),
        output_fps=len(traffic.sharp) / wall,
        windows_per_s=len(traffic.sharp) / args.frames_per_exposure / wall,
        latency_samples=len(lat),
        latency_p50_ms=percentile(lat, 50),
        latency_p99_ms=percentile(lat, 99),
        node_latency_p50_ms=float(diag.get('latency_p50_ms', 'nan') or 'nan'),
        node_latency_p99_ms=float(diag.get('latency_p99_ms', 'nan') or 'nan'),
        inference_p50_ms=float(diag.get('inference_p50_ms', 'nan') or 'nan'),
        inference_p99_ms=float(diag.get('inference_p99_ms', 'nan') or 'nan'),
        events_per_s=(count('events_total', diag) - count('events_total', diag0)) / wall,
        windows_processed=count('windows_processed', diag) - count('windows_processed', diag0),
        dropped_overload=count('dropped_overload', diag) - count('dropped_overload', diag0),
        windows_dropped=count('windows_dropped', diag) - count('windows_dropped', diag0),
        dropped={k[8:]: count(k, diag) for k in diag if k.startswith('dropped_')},
        frames_lost_in_queue=max(0, frames_sent - frames_taken),
        event_packets_lost=count('fault_lost_packets', diag) - count('fault_lost_packets', diag0),
        node_cpu_percent=100 * node_cpu / wall,
        replay_cpu_percent=100 * replay_cpu / wall,
        node_thread_cpu_percent=thread_cpu_percent(node.pid, threads0, threads1, wall),
        node_rss_max_mb=max((m for _, m in rss), default=float('nan')),
        node_rss_first_half_max_mb=max((m for _, m in rss[:half]), default=float('nan')),
        node_rss_second_half_max_mb=max((m for _, m in rss[half:]), default=float('nan')),
        node_rss_slope_mb_per_min=slope,
        rss_samples=rss if args.keep_samples else None,
        # when the overload drops came (s after the replay's first message; the node reports
        # every 0.5 s): at the start, a warm-up; spread over the run, the machine's hiccups
        overload_drops_at_s=[
            [round(rx - start, 1), n] for rx, n in traffic.overloads if rx - start <= wall + 2
        ],
        # with --watchdog: the node's stalls of its Python threads (s after the replay's first
        # message, ms late; the stacks are in the watchdog's file)
        node_stalls=_stalls(watchdog, stream_start_wall) if watchdog is not None else None,
    )


def _stalls(path: Path, start_wall: float) -> list[list[float]]:
    """[s after the stream's start, ms late] of each late wake-up the watchdog saw then."""
    if not path.is_file():
        return []
    events = json.loads(path.read_text())
    return [
        [round(e['t'] - start_wall, 2), round(e['late_ms'])]
        for e in events
        if e['t'] >= start_wall
    ]


def keeps_up(r: dict) -> bool:
    """No window dropped for overload and no input lost in a queue (a frame or two of slack:
    the two counts are read at slightly different moments)."""
    return (
        r['dropped_overload'] == 0
        and r['frames_lost_in_queue'] <= 2
        and r['event_packets_lost'] == 0
    )


def measure_machine(row: dict, before_ms: float, after_ms: float) -> None:
    """The run's yardstick: ResNet-18 on one thread in this process just before and after it
    (the mean), and the node's inference p50 / p99 as ratios to it: the same windows on a
    machine or a VM phase twice as slow take twice the milliseconds, not twice the ratio."""
    yard = (before_ms + after_ms) / 2.0
    row['yardstick_resnet18_ms'] = {'before': before_ms, 'after': after_ms}
    row['inference_p50_ratio'] = row['inference_p50_ms'] / yard
    if row.get('inference_p99_ms') is not None:
        row['inference_p99_ratio'] = row['inference_p99_ms'] / yard


def print_row(r: dict) -> None:
    print(
        f'{r["bag"]:<14} {r["rate"]:>5g}x {r["seconds"]:>5.1f} {r["input_fps"]:>7.1f} '
        f'{r["output_fps"]:>7.1f} {r["windows_per_s"]:>6.1f} {r["latency_p50_ms"]:>7.1f} '
        f'{r["latency_p99_ms"]:>7.1f} '
        f'{r["node_latency_p50_ms"]:>7.1f} {r["node_latency_p99_ms"]:>7.1f} '
        f'{r["inference_p50_ms"]:>7.1f} {r.get("inference_p99_ms", float("nan")):>7.1f} '
        f'{r["dropped_overload"]:>5} {r["windows_dropped"]:>5} '
        f'{r["frames_lost_in_queue"]:>5} {r["event_packets_lost"]:>5} '
        f'{r["node_cpu_percent"]:>5.0f} {r["replay_cpu_percent"]:>5.0f} '
        f'{r["node_rss_max_mb"]:>7.1f} {r["node_rss_slope_mb_per_min"]:>+7.2f}',
        flush=True,
    )
    if 'yardstick_resnet18_ms' in r:
        yard = r['yardstick_resnet18_ms']
        print(
            f'    ResNet-18, 1 thread, before / after: {yard["before"]:.1f} / {yard["after"]:.1f} ms;'
            f' inference p50 {r["inference_p50_ratio"]:.2f}x, p99 '
            f'{r.get("inference_p99_ratio", float("nan")):.2f}x of it',
            flush=True,
        )
    threads = r.get('node_thread_cpu_percent')
    if threads:
        others = ' '.join(f'{c:.0f}' for c in threads['other_threads']) or '-'
        print(
            f'    node threads, % of a core: main (executor, callbacks) {threads["main"]:.0f}, '
            f'others {others}, DDS {threads["dds"]:.0f}',
            flush=True,
        )
    if r['overload_drops_at_s']:
        at = ', '.join(f'{n} at {t:g} s' for t, n in r['overload_drops_at_s'])
        print(f'    overload drops: {at}', flush=True)
    if r.get('node_stalls') is not None:
        stalls = ', '.join(f'{ms:g} ms at {t:g} s' for t, ms in r['node_stalls']) or 'none'
        print(f'    node stalls over 15 ms (watchdog): {stalls}', flush=True)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        description=__doc__.splitlines()[0], formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument('--bags', nargs='+', default=list(BAGS), choices=list(BAGS))
    parser.add_argument('--rates', type=float, nargs='+', default=[1.0, 2.0, 4.0])
    parser.add_argument('--seconds', type=float, default=8.0, help='wall time of each run')
    parser.add_argument('--model', default=None, help="node's model (default: see the text)")
    # 1 by default: on a loaded 2-core machine 2 torch threads are several times slower
    parser.add_argument('--threads', type=int, default=1, help="node's num_threads")
    parser.add_argument(
        '--workers',
        type=int,
        default=NodeParams().inference_workers,
        help="node's inference_workers (windows deblurred at once)",
    )
    parser.add_argument(
        '--executor', default='events', choices=('events', 'single'), help="node's executor"
    )
    parser.add_argument('--frames-per-exposure', type=int, default=14)
    parser.add_argument(
        '--threshold-interval',
        type=int,
        default=NodeParams().threshold_interval,
        help="node's threshold_interval (1: the automatic threshold estimated on every window)",
    )
    parser.add_argument(
        '--exposure-us', type=int, default=5000, help='exposure before ~/exposure arrives'
    )
    parser.add_argument(
        '--listen-events',
        action='store_true',
        help='latency from the window closing (needs every event packet here: costs CPU)',
    )
    parser.add_argument('--soak', action='store_true', help='add the 2-minute RSS run')
    parser.add_argument('--soak-seconds', type=float, default=120.0)
    parser.add_argument('--soak-rate', type=float, default=10.0, help='replay rate of the soak')
    parser.add_argument('--keep-samples', action='store_true', help='RSS samples in the JSON')
    parser.add_argument(
        '--node-log', type=Path, default=None, help="a folder for each run's node log"
    )
    parser.add_argument(
        '--watchdog',
        type=Path,
        default=None,
        help="a folder for the node's stall log: a thread in the node that records every wake-up "
        'more than 15 ms late and what the other threads were doing (bench/watchdog)',
    )
    parser.add_argument('--out', type=Path, default=ROOT / 'bench' / 'results' / 'node.json')
    args = parser.parse_args(argv)
    if not (BIN / 'deblur_node').is_file():
        print(f'no deblur_node in {BIN}: run tools/install_package.sh first', file=sys.stderr)
        return 2
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST', OMP_NUM_THREADS='2')
    env.pop('ROS_LOCALHOST_ONLY', None)
    rows, soak = [], None
    with tempfile.TemporaryDirectory() as folder:
        model, model_text = make_model(args.model, Path(folder))
        print(
            f'model: {model_text}; load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores'
        )
        print(
            f'{"bag":<14} {"rate":>6} {"s":>5} {"in fps":>7} {"out fps":>7} {"win/s":>6} '
            f'{"lat p50":>7} {"lat p99":>7} {"node50":>7} {"node99":>7} {"inf p50":>7} {"inf p99":>7} '
            f'{"overl":>5} {"drop":>5} {"fLost":>5} {"pLost":>5} {"cpu%":>5} {"rcpu%":>5} {"rss MB":>7} {"MB/min":>7}'
        )
        listener = Listener(listen_events=args.listen_events)
        yardstick = Yardstick()
        try:
            for name in args.bags:
                for rate in args.rates:
                    before = yardstick.ms()
                    row = run_one(listener, BAGS[name], rate, args.seconds, model, args, env)
                    measure_machine(row, before, yardstick.ms())
                    rows.append(row)
                    print_row(row)
            if args.soak:
                soak = run_one(
                    listener,
                    BAGS['davis346_cars'],
                    args.soak_rate,
                    args.soak_seconds,
                    model,
                    args,
                    env,
                )
                soak['soak'] = True
                print_row(soak)
        finally:
            listener.close()
    sustained = {
        name: max((r['input_fps'] for r in rows if r['bag'] == name and keeps_up(r)), default=0.0)
        for name in args.bags
    }
    print(
        'sustained input frames/s (no overload drop, no frame or event packet lost in a queue): '
        + ', '.join(f'{k} {v:.1f}' for k, v in sustained.items())
    )
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(
        json.dumps(
            dict(
                machine=machine_info(),
                model=model_text,
                node_threads=args.threads,
                node_executor=args.executor,
                node_threshold_interval=args.threshold_interval,
                node_inference_workers=args.workers,
                frames_per_exposure=args.frames_per_exposure,
                rows=rows,
                soak=soak,
                sustained_input_fps_without_overload=sustained,
            ),
            indent=2,
        )
        + '\n'
    )
    print(f'wrote {args.out}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
