"""What `make demo` runs: a sample bag from bags/ is replayed through deblur_node, both as real
processes, with the shipped model; a recorder subscribes to the node's sharp frames and writes
out/sharp.mcap, out/sharp.mp4 and out/contact_sheet.png.

    python -m deblursr_ros.tools.demo --out out [--bag bags/synthetic] [--model fast]

The replay runs in step mode (each frame waits for the node's answers), so the demo shows every
frame whatever the machine's speed. The pieces (child processes, the recorder) are the ones the
end-to-end test uses.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import IO, Any

from deblursr_core.allocator import tune_allocator
from deblursr_ros.closing import Closing

__all__ = [
    'ChildProcess',
    'Recorder',
    'executable',
    'main',
    'node_command',
    'replay_command',
    'run_demo',
]

REPO = Path(__file__).resolve().parents[2]
DEFAULT_BAG = REPO / 'bags' / 'synthetic'
NODE_NAME = 'deblur_node'
SHARP_TOPIC = f'/{NODE_NAME}/sharp/image_raw'


def executable(name: str, module: str) -> list[str]:
    """The installed executable `lib/deblursr_ros/<name>` (what `ros2 run deblursr_ros <name>`
    starts), or `python -m <module>` where the package is not installed in an ament prefix."""
    try:
        from ament_index_python.packages import get_package_prefix

        path = Path(get_package_prefix('deblursr_ros')) / 'lib' / 'deblursr_ros' / name
        if os.access(path, os.X_OK):
            return [str(path)]
    except (ImportError, LookupError, ValueError):
        pass
    return [sys.executable, '-m', module]


class ChildProcess(Closing):
    """A child process in its own process group, stopped with SIGTERM (then SIGKILL after
    `grace_s`) so that it can shut rclpy down and release its shared-memory segments. Its output
    goes to `log_path`. `with ChildProcess(...)` stops it on the way out."""

    def __init__(self, command: Sequence[str], log_path: Path, grace_s: float = 5.0) -> None:
        self.command = list(command)
        self.log_path = log_path
        self.grace_s = grace_s
        log_path.parent.mkdir(parents=True, exist_ok=True)
        self._log: IO[bytes] = open(log_path, 'wb')  # closed in stop()
        self.process = subprocess.Popen(
            self.command, stdout=self._log, stderr=subprocess.STDOUT, start_new_session=True
        )

    def poll(self) -> int | None:
        return self.process.poll()

    def wait(self, timeout_s: float) -> int | None:
        try:
            return self.process.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            return None

    def stop(self) -> int:
        if self.process.poll() is None:
            self.process.send_signal(signal.SIGTERM)
            if self.wait(self.grace_s) is None:
                os.killpg(self.process.pid, signal.SIGKILL)
                self.process.wait()
        self._log.close()
        return self.process.returncode

    def output(self) -> str:
        self._log.flush()
        return self.log_path.read_text(errors='replace')

    def close(self) -> None:
        self.stop()


class Recorder(Closing):
    """Subscribes to topics in a private rclpy context and keeps the serialized messages of each in
    arrival order; spins in a background thread until `close()`. `topics` maps a topic to its
    message class; a plain list of topics means sensor_msgs/Image."""

    def __init__(
        self, topics: Sequence[str] | Mapping[str, type], node_name: str = 'deblursr_recorder'
    ) -> None:
        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.qos import QoSProfile
        from rclpy.signals import SignalHandlerOptions
        from sensor_msgs.msg import Image

        self._rclpy = rclpy
        self.context = rclpy.context.Context()
        rclpy.init(context=self.context, signal_handler_options=SignalHandlerOptions.NO)
        self.node = rclpy.create_node(node_name, context=self.context)
        classes = dict(topics) if isinstance(topics, Mapping) else {t: Image for t in topics}
        self.messages: dict[str, list[bytes]] = {t: [] for t in classes}
        self.arrivals_s: dict[str, list[float]] = {t: [] for t in classes}  # monotonic
        self._lock = threading.Lock()
        self.subscriptions = [
            self.node.create_subscription(
                cls, t, self._callback(t), QoSProfile(depth=1000), raw=True
            )
            for t, cls in classes.items()
        ]
        self._executor = SingleThreadedExecutor(context=self.context)
        self._executor.add_node(self.node)
        self._running = True
        self._thread = threading.Thread(target=self._spin, daemon=True)
        self._thread.start()

    def _callback(self, topic: str) -> Any:
        def record(raw: bytes) -> None:
            with self._lock:
                self.messages[topic].append(bytes(raw))
                self.arrivals_s[topic].append(time.monotonic())

        return record

    def _spin(self) -> None:
        from deblursr_ros.spinning import spin_for_unless_shutdown

        while self._running and spin_for_unless_shutdown(self._executor, self.context, 0.05):
            pass

    def count(self, topic: str) -> int:
        with self._lock:
            return len(self.messages[topic])

    def wait_for_publishers(self, timeout_s: float) -> bool:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if all(s.get_publisher_count() > 0 for s in self.subscriptions):
                return True
            time.sleep(0.05)
        return False

    def close(self) -> None:
        self._running = False
        self._thread.join(timeout=2.0)
        self._executor.shutdown(timeout_sec=0.5)
        self.node.destroy_node()
        self._rclpy.try_shutdown(context=self.context)


def node_command(
    model: str, frames_per_exposure: int, device: str = 'cpu', extra_parameters: Sequence[str] = ()
) -> list[str]:
    parameters = [
        f'model:={model}',
        f'frames_per_exposure:={frames_per_exposure}',
        f'device:={device}',
        # On a machine of 2 cores or fewer the replay and the recorder need a core too: one torch
        # thread there is several times faster than two (docs/PERFORMANCE.md).
        *(['num_threads:=1'] if device == 'cpu' and (os.cpu_count() or 1) <= 2 else []),
        *extra_parameters,
    ]
    return [
        *executable('deblur_node', 'deblursr_ros.node'),
        '--ros-args',
        '-r',
        f'__node:={NODE_NAME}',
        *[item for p in parameters for item in ('-p', p)],
    ]


def replay_command(
    bag: Path,
    remap: dict[str, str],
    frames_per_exposure: int,
    step_timeout_s: float = 20.0,
    frame_topic: str | None = None,
) -> list[str]:
    command = [
        *executable('bag_replay', 'deblursr_ros.tools.bag_replay'),
        str(bag),
        '--step',
        '--step-count',
        str(frames_per_exposure),
        '--step-timeout',
        str(step_timeout_s),
        '--step-answer-topic',
        SHARP_TOPIC,
        '--wait-for-subscribers',
        '30',
    ]
    if frame_topic is not None:
        command += ['--step-frame-topic', frame_topic]
    for source, target in remap.items():
        command += ['--remap', f'{source}:={target}']
    return command


def _bag_topics(bag: Path) -> Any:
    from deblursr_ros.bagio import open_bag
    from deblursr_ros.tools.offline import choose_topics

    with open_bag(bag) as reader:
        return choose_topics(reader.topics())


def first_exposure_us(bag: Path, topic: str | None) -> int | None:
    """The bag's first exposure value (us), for the node's exposure_us: the node takes the latest
    ~/exposure value for each frame, and the first frame may be handled before the first exposure
    message."""
    if topic is None:
        return None
    from deblursr_ros.bagio import open_bag

    with open_bag(bag) as reader:
        for _topic, msgtype, _t, raw in reader.messages([topic]):
            value = int(reader.deserialize(raw, msgtype).data)
            if value > 0:
                return value
    return None


def run_pipeline(
    bag: Path,
    out: Path,
    model: str = 'fast',
    frames_per_exposure: int = 14,
    device: str = 'cpu',
    node_parameters: Sequence[str] = (),
    step_timeout_s: float = 20.0,
    log: Any = print,
) -> list[bytes]:
    """Replays `bag` (step mode) through a deblur_node process and records its sharp frames (CDR
    bytes, in arrival order). Children's logs go to out/logs/. Raises RuntimeError when a child
    fails."""
    topics = _bag_topics(bag)
    remap = {topics.events: f'/{NODE_NAME}/events', topics.frames: f'/{NODE_NAME}/image_raw'}
    if topics.exposure is not None:
        remap[topics.exposure] = f'/{NODE_NAME}/exposure'
    exposure_us = first_exposure_us(bag, topics.exposure)
    if exposure_us is not None:
        node_parameters = [f'exposure_us:={exposure_us}', *node_parameters]
    logs = out / 'logs'
    with Recorder([SHARP_TOPIC]) as recorder:
        with ChildProcess(
            node_command(model, frames_per_exposure, device, node_parameters),
            logs / 'deblur_node.log',
        ) as node:
            deadline = time.monotonic() + 60.0
            while not recorder.wait_for_publishers(0.2):
                if node.poll() is not None or time.monotonic() > deadline:
                    raise RuntimeError(
                        f'deblur_node did not start (exit {node.poll()}):\n{node.output()}'
                    )
            log(f'demo: deblur_node is up (model {model!r}); replaying {bag}')
            command = replay_command(
                bag, remap, frames_per_exposure, step_timeout_s, topics.frames
            )
            with ChildProcess(command, logs / 'bag_replay.log') as replay:
                while replay.wait(0.2) is None:
                    if node.poll() is not None:
                        raise RuntimeError(f'deblur_node exited ({node.poll()}):\n{node.output()}')
                if replay.process.returncode != 0:
                    raise RuntimeError(
                        f'bag_replay failed ({replay.process.returncode}):\n{replay.output()}'
                    )
            time.sleep(0.2)  # the last answers are in flight
        return list(recorder.messages[SHARP_TOPIC])


def super_resolution_tiles(
    model: Any, blurry: Any, events: Any, exposure: tuple[int, int], stamp_ns: int, sharp: Any
) -> tuple[tuple[str, Any], ...]:
    """The contact sheet's x2 panel of one frame: the node's sharp frame at ``stamp_ns``
    upsampled bicubically, next to what the model renders at x2 at the same time."""
    import numpy as np
    import torch
    import torch.nn.functional as F

    bicubic = F.interpolate(
        torch.from_numpy(sharp)[None, None], scale_factor=2, mode='bicubic', align_corners=False
    )[0, 0].clamp(0.0, 1.0)
    frame = model.deblur(blurry, events, exposure, np.array([stamp_ns], np.int64), scale=2)[0]
    name = getattr(model.for_scale(2), 'shipped', None) or 'x2 model'
    return (('x2: the sharp frame, bicubic', bicubic.numpy()), (f'x2: {name}', frame))


def write_outputs(
    bag: Path,
    out: Path,
    recorded: Sequence[bytes],
    fps: float = 30.0,
    sheet_rows: int = 4,
    sr_model: str | None = None,
) -> dict[str, Any]:
    """out/sharp.mcap (the recorded messages as they came), out/sharp.mp4 and out/contact_sheet.png
    (each input frame with its events, the sharp frames stamped in its exposure, and the ground
    truth where the bag has it; with ``sr_model``, a shipped model's name, an x2 panel per row:
    the middle sharp frame upsampled bicubically next to what the shipped name renders at x2);
    returns a summary with the PSNR against the bag's ground truth."""
    import numpy as np

    from deblursr_core.metrics import psnr
    from deblursr_ros.bagio import BagWriter, open_bag
    from deblursr_ros.decoders import EventDecoder
    from deblursr_ros.decoders.cdr import read_event_message
    from deblursr_ros.images import image_to_luminance
    from deblursr_ros.params import NodeParams
    from deblursr_ros.tools.contact_sheet import (
        SheetRow,
        pick_evenly,
        render_events,
        write_contact_sheet,
    )
    from deblursr_ros.tools.offline import IMAGE
    from deblursr_ros.tools.video import write_video
    from deblursr_ros.window import exposure_window

    out.mkdir(parents=True, exist_ok=True)
    mcap = out / 'sharp.mcap'
    if mcap.exists():
        import shutil

        shutil.rmtree(mcap)
    sharp: list[tuple[int, Any]] = []
    with BagWriter(mcap) as writer:
        for raw in recorded:
            msg = writer.typestore.deserialize_cdr(raw, IMAGE)
            stamp = int(msg.header.stamp.sec) * 1_000_000_000 + int(msg.header.stamp.nanosec)
            writer.write(SHARP_TOPIC, IMAGE, stamp, raw)
            sharp.append((stamp, image_to_luminance(msg)))
    sharp.sort(key=lambda item: item[0])
    write_video(out / 'sharp.mp4', [image for _, image in sharp], fps)

    topics = _bag_topics(bag)
    exposure_ns = NodeParams().exposure_us * 1000
    frames, events, truth = [], [], {}
    decoder = EventDecoder()
    with open_bag(bag) as reader:
        for topic, msgtype, _t, raw in reader.messages():
            if topic == topics.events:
                events.append(decoder.decode(read_event_message(raw, msgtype)))
                continue
            msg = reader.deserialize(raw, msgtype)
            if topic == topics.exposure and int(msg.data) > 0:
                exposure_ns = int(msg.data) * 1000
            elif topic in (topics.frames, topics.ground_truth):
                stamp = int(msg.header.stamp.sec) * 1_000_000_000 + int(msg.header.stamp.nanosec)
                if topic == topics.frames:
                    frames.append(
                        (exposure_window(stamp, exposure_ns, 'mid'), image_to_luminance(msg))
                    )
                else:
                    truth[stamp] = image_to_luminance(msg)
    all_events = np.concatenate(events) if events else None
    stamps = np.array([s for s, _ in sharp], np.int64)
    rows, answered, scores_sharp, scores_blurry = [], 0, [], []
    windows: list[tuple[tuple[int, int], Any, int]] = []  # per row: exposure, events, mid stamp
    for index, ((t0, t1), blurry) in enumerate(frames):
        inside = [i for i, s in enumerate(stamps) if t0 <= s <= t1]
        if not inside:
            continue
        answered += 1
        images = np.stack([sharp[i][1] for i in inside])
        refs = [truth.get(int(stamps[i])) for i in inside]
        for image, ref in zip(images, refs, strict=True):
            if ref is not None and ref.shape == image.shape:
                scores_sharp.append(psnr(ref, image))
                scores_blurry.append(psnr(ref, blurry))
        window = all_events[(all_events['t'] >= t0) & (all_events['t'] <= t1)]
        gt = np.stack(refs) if all(r is not None for r in refs) else None
        rows.append(
            SheetRow(f'#{index}', blurry, render_events(window, *blurry.shape), images, gt)
        )
        windows.append(((t0, t1), window, int(stamps[inside[len(inside) // 2]])))
    chosen = pick_evenly(len(rows), sheet_rows)
    picked = [rows[i] for i in chosen]
    sr_note = None
    if sr_model is not None and picked:
        from dataclasses import replace

        from deblursr_core import Deblurrer

        try:
            model = Deblurrer.load(sr_model)
            for k, i in enumerate(chosen):
                exposure, window, stamp = windows[i]
                middle = picked[k].sharp[len(picked[k].sharp) // 2]
                tiles = super_resolution_tiles(
                    model, picked[k].blurry, window, exposure, stamp, middle
                )
                picked[k] = replace(picked[k], zoomed=tiles)
        except Exception as error:  # noqa: BLE001 - the panel is extra: the sheet is made anyway
            picked = [rows[i] for i in chosen]
            sr_note = f'no x2 panel: {type(error).__name__}: {error}'
    if picked:
        write_contact_sheet(out / 'contact_sheet.png', picked)
    summary = {
        'frames': len(frames),
        'frames_answered': answered,
        'sharp_frames': len(sharp),
        'psnr_sharp_db': float(np.mean(scores_sharp)) if scores_sharp else None,
        'psnr_blurry_db': float(np.mean(scores_blurry)) if scores_blurry else None,
    }
    if sr_model is not None:
        summary['super_resolution_panel'] = sr_note or 'x2 model next to bicubic'
    return summary


def run_demo(
    bag: Path, out: Path, model: str, frames_per_exposure: int, device: str
) -> dict[str, Any]:
    started = time.monotonic()
    recorded = run_pipeline(bag, out, model, frames_per_exposure, device)
    # the x2 panel for a shipped model: what its name renders at x2 next to bicubic upsampling
    shipped = model in ('fast', 'default')
    summary = write_outputs(bag, out, recorded, sr_model=model if shipped else None)
    summary['seconds'] = round(time.monotonic() - started, 1)
    summary['model'] = model
    summary['bag'] = str(bag)
    (out / 'summary.json').write_text(json.dumps(summary, indent=2) + '\n')
    return summary


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog='demo', description=__doc__.split('\n\n')[0])
    parser.add_argument('--out', default='out', help='output folder (default out/)')
    parser.add_argument(
        '--bag', default=str(DEFAULT_BAG), help=f'bag to replay (default {DEFAULT_BAG})'
    )
    parser.add_argument(
        '--model', default='fast', help='fast (default) | default | edi | checkpoint path'
    )
    parser.add_argument('--frames-per-exposure', type=int, default=14)
    parser.add_argument('--device', default='cpu')
    args = parser.parse_args(sys.argv[1:] if argv is None else argv)
    tune_allocator()  # the x2 panel's deblurs in this process; the node tunes its own
    out = Path(args.out)

    def on_sigterm(_signum: int, _frame: Any) -> None:
        raise KeyboardInterrupt  # unwinds the context managers: the children are stopped too

    signal.signal(signal.SIGTERM, on_sigterm)
    try:
        summary = run_demo(Path(args.bag), out, args.model, args.frames_per_exposure, args.device)
    except KeyboardInterrupt:
        print('demo: interrupted', file=sys.stderr)
        return 130
    except Exception as error:  # noqa: BLE001 - the user sees why, and where the logs are
        print(f'demo: error: {error}\n(logs in {out / "logs"})', file=sys.stderr)
        return 2
    print(
        f'demo: {summary["frames_answered"]}/{summary["frames"]} frames -> '
        f'{summary["sharp_frames"]} sharp '
        f'frames in {summary["seconds"]} s with model {args.model!r}'
    )
    if summary['psnr_sharp_db'] is not None:
        print(
            f'demo: PSNR against the ground truth: sharp {summary["psnr_sharp_db"]:.2f} dB, '
            f'blurry input {summary["psnr_blurry_db"]:.2f} dB'
        )
    for name in ('sharp.mp4', 'contact_sheet.png', 'sharp.mcap'):
        print(f'demo: wrote {out / name}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
