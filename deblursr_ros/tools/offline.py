"""deblur_bag: processes a recording offline, without a running ROS graph.

It reads a bag with frames and events, feeds them through the node's own window logic
(deblursr_ros.window) and model (deblursr_core), and writes a rosbag2 (MCAP) with the sharp image
topic, an MP4 video and a PNG contact sheet (input frame, event image, sharp frames, and ground
truth where the bag has it).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from deblursr_core.metrics import psnr
from deblursr_ros.model_loading import load_model, load_model_for, prepare_scale
from deblursr_ros.msgdefs import EVENT_MESSAGE_TYPES

__all__ = [
    'BagTopics',
    'GroundTruthScore',
    'OfflineResult',
    'OfflineRun',
    'choose_topics',
    'load_model',
    'main',
    'parse_param',
    'run_offline',
]

IMAGE = 'sensor_msgs/msg/Image'
EVENT_TYPES = EVENT_MESSAGE_TYPES
EXPOSURE_TYPE = 'std_msgs/msg/Int32'
SHARP_TOPIC = '/deblur_node/sharp/image_raw'
NO_FRAMES = (
    'this recording has no frames: deblurring turns each blurry frame into sharp ones with the '
    "events of its exposure, and the bag's topics {topics} hold no sensor_msgs/Image. An "
    'events-only camera (Prophesee, or a DAVIS with aps_enabled off) needs a frame camera beside '
    'it: record both (a hybrid rig), then run with -p event_to_frame_homography:=[...] (the '
    'frame camera at another place or resolution) and, where that camera is wired to the '
    'trigger input, -p exposure_source:=trigger; event_clock auto pairs frames stamped in ROS '
    'time with sensor-time events (docs/NODE.md, "Hybrid rigs")'
)


@dataclass(frozen=True)
class BagTopics:
    """Which topic of a bag carries what."""

    events: str
    frames: str
    exposure: str | None = None  # std_msgs/Int32, exposure in us
    ground_truth: str | None = None  # sharp reference frames stamped at their instants


def choose_topics(
    topics: dict[str, str],
    events: str | None = None,
    frames: str | None = None,
    exposure: str | None = None,
    ground_truth: str | None = None,
) -> BagTopics:
    """The bag's topics by type: the one event topic, the one Image topic that is not ground truth,
    an Int32 topic named *exposure*, and an Image topic named *ground_truth*; a named topic must
    exist."""
    for name in (events, frames, exposure, ground_truth):
        if name is not None and name not in topics:
            raise ValueError(f'topic {name} is not in the bag; its topics are {sorted(topics)}')

    def only(kind: str, candidates: list[str], option: str) -> str:
        if len(candidates) != 1:
            raise ValueError(
                f'the bag has {len(candidates)} {kind} topics {sorted(candidates)}, expected one: '
                f'name it with {option} (topics: {sorted(topics)})'
            )
        return candidates[0]

    truth = ground_truth or next(
        (t for t, m in topics.items() if m == IMAGE and 'ground_truth' in t), None
    )
    events = events or only(
        'event', [t for t, m in topics.items() if m in EVENT_TYPES], '--events-topic'
    )
    candidates = [
        t for t, m in topics.items() if m == IMAGE and t != truth and 'ground_truth' not in t
    ]
    if frames is None and not candidates:
        raise ValueError(NO_FRAMES.format(topics=sorted(topics)))
    frames = frames or only('frame', candidates, '--frames-topic')
    exposure = exposure or next(
        (t for t, m in topics.items() if m == EXPOSURE_TYPE and 'exposure' in t), None
    )
    return BagTopics(events, frames, exposure, truth)


@dataclass
class OfflineResult:
    frames_in: int = 0
    windows: int = 0
    static_windows: int = 0  # of them, without events: the frame itself (pipeline.static_frames)
    sharp_frames: int = 0
    dropped: dict[str, int] = field(default_factory=dict)
    seconds: float = 0.0
    model_seconds: float = 0.0
    # Mean PSNR over the sharp frames that have a ground-truth frame at their stamp, and of the
    # blurry input against the same ground truth (None where the bag has none).
    psnr_sharp_db: float | None = None
    psnr_blurry_db: float | None = None
    outputs: dict[str, str] = field(default_factory=dict)


def _stamp_ns(msg: Any) -> int:
    return int(msg.header.stamp.sec) * 1_000_000_000 + int(msg.header.stamp.nanosec)


class GroundTruthScore:
    """PSNR of each sharp frame, and of its blurry input, against the ground truth at its stamp
    (deblursr_core.metrics.psnr: the evaluation tables' protocol, on uint8 frames).

    The truth of a stamp is the truth frame stamped within ``tolerance_ns`` of it (the nearest):
    a node whose event clock is estimated (event_clock header) stamps its outputs that much off
    the recording's exact instants. A bag may record a window's ground truth after the window is
    ready, so windows wait here until the truth of all their stamps has come (or the bag has
    ended)."""

    def __init__(self, tolerance_ns: int = 500_000) -> None:
        self.truth: dict[int, NDArray[np.float32]] = {}
        self.tolerance_ns = int(tolerance_ns)
        self.sharp_db: list[float] = []
        self.blurry_db: list[float] = []
        self._waiting: list[tuple[Any, NDArray[np.float32]]] = []
        self._stamps: list[int] = []  # sorted keys of truth

    def add_truth(self, stamp_ns: int, image: NDArray[np.float32]) -> None:
        import bisect

        if stamp_ns not in self.truth:
            bisect.insort(self._stamps, int(stamp_ns))
        self.truth[int(stamp_ns)] = image

    def at(self, stamp_ns: int) -> NDArray[np.float32] | None:
        """The truth frame nearest to ``stamp_ns`` within the tolerance, or None."""
        import bisect

        exact = self.truth.get(stamp_ns)
        if exact is not None or not self.tolerance_ns:
            return exact
        i = bisect.bisect_left(self._stamps, stamp_ns)
        near = [self._stamps[j] for j in (i - 1, i) if 0 <= j < len(self._stamps)]
        best = min(near, key=lambda t: abs(t - stamp_ns), default=None)
        if best is None or abs(best - stamp_ns) > self.tolerance_ns:
            return None
        return self.truth[best]

    def add(self, window: Any, sharp: NDArray[np.float32]) -> None:
        self._waiting.append((window, sharp))
        self.flush(final=False)

    def flush(self, final: bool) -> None:
        waiting = []
        for window, sharp in self._waiting:
            stamps = [int(t) for t in window.output_stamps_ns]
            if not final and not all(self.at(t) is not None for t in stamps):
                waiting.append((window, sharp))
                continue
            for image, t in zip(sharp, stamps, strict=True):
                reference = self.at(t)
                if reference is not None and reference.shape == image.shape:
                    self.sharp_db.append(psnr(reference, image))
                    self.blurry_db.append(psnr(reference, window.frame.image))
        self._waiting = waiting

    def references(self, window: Any) -> NDArray[np.float32] | None:
        """The truth at every stamp of `window`, or None where one is missing."""
        found = [self.at(int(t)) for t in window.output_stamps_ns]
        return np.stack(found) if found and all(r is not None for r in found) else None


class OfflineRun:
    """deblur_node's input callbacks and inference, driven by a bag instead of subscriptions: the
    same InputPipeline (event clock, exposures, triggers, the Windower with its wall clock frozen
    at 0, so no window times out before the bag ends, the size check, the frame grid) and the
    same model."""

    def __init__(
        self, params: Any, topics: BagTopics, sheet_indices: set[int], sinks: Any
    ) -> None:
        from deblursr_ros.pipeline import InputPipeline

        self.params = params
        self.topics = topics
        self.model = load_model_for(params)
        prepare_scale(self.model, params.scale)  # no model for the scale: stop now, with why
        self.inputs = InputPipeline(params)
        self.result = OfflineResult()
        self.score = GroundTruthScore()
        self.sheet_indices = sheet_indices
        # the contact sheet's rows: index, window, its events in the frame grid, sharp frames
        self.kept: list[tuple[int, Any, NDArray, NDArray[np.float32]]] = []
        self.writer, self.video, self.bar = sinks

    @property
    def windower(self) -> Any:
        return self.inputs.windower

    def _report(self, reports: Sequence[Any]) -> None:
        for report in reports:
            self.bar.write(f'deblur_bag: {report.kind}: {report.message}')

    def on_event_bytes(self, raw: Any, msgtype: str) -> None:
        """An event message of the bag as its CDR bytes, read in place as the node reads its
        subscription's (a corrupt one is reported and dropped, as live)."""
        self._report(self.inputs.on_event_bytes(raw, msgtype, 0.0))

    def on_message(self, topic: str, msg: Any) -> None:
        """A deserialized message of the bag's other topics (exposure, frames, ground truth)."""
        from deblursr_ros.images import image_to_luminance

        if topic == self.topics.exposure:
            self._report(self.inputs.on_exposure(int(msg.data)))
        elif topic == self.topics.ground_truth:
            self.score.add_truth(_stamp_ns(msg), image_to_luminance(msg))
        elif topic == self.topics.frames:
            self.result.frames_in += 1
            image = image_to_luminance(msg)
            self._report(
                self.inputs.on_frame(image, _stamp_ns(msg), str(msg.header.frame_id), 0.0)
            )

    def serve(self, now_s: float) -> None:
        """Deblur the windows that are ready at `now_s` (inf: all of them, the bag has ended)."""
        windows, reports = self.inputs.poll(now_s)
        self._report(reports)
        for window in windows:
            self._deblur(window)

    def _deblur(self, window: Any) -> None:
        from deblursr_ros.images import luminance_to_fields
        from deblursr_ros.pipeline import deblur_window

        frame, params = window.frame, self.params
        started = time.monotonic()
        events = self.inputs.prepare(window)  # in the frame's grid
        sharp, static = deblur_window(self.model, window, events, params.scale)
        self.result.static_windows += static
        self.result.model_seconds += time.monotonic() - started
        for image, t_ns in zip(sharp, window.output_stamps_ns, strict=True):
            fields = luminance_to_fields(image, params.output_encoding)
            message = self.writer.image(int(t_ns), frame.frame_id, fields)
            self.writer.write(SHARP_TOPIC, IMAGE, int(t_ns), message)
            self.video.write(image)
        if self.result.windows in self.sheet_indices:
            self.kept.append((self.result.windows, window, events, sharp))
        self.result.windows += 1
        self.result.sharp_frames += len(sharp)
        if self.topics.ground_truth is not None:
            self.score.add(window, sharp)

    def sheet_rows(self) -> list[Any]:
        from deblursr_ros.tools.contact_sheet import SheetRow, render_events

        rows = []
        for index, window, window_events, sharp in self.kept:
            image = window.frame.image
            events = render_events(window_events, *image.shape)
            rows.append(SheetRow(f'#{index}', image, events, sharp, self.score.references(window)))
        return rows


def run_offline(
    bag_path: str | Path,
    out_dir: str | Path,
    params: Any = None,
    topics: BagTopics | None = None,
    fps: float = 30.0,
    sheet_rows: int = 4,
    progress: bool = True,
) -> OfflineResult:
    """Deblurs every frame of a bag as deblur_node would (same Windower, same model choice) and
    writes out_dir/{sharp.mcap, sharp.mp4, contact_sheet.png, metrics.json}."""
    import shutil

    from tqdm import tqdm

    from deblursr_ros.bagio import BagWriter, open_bag
    from deblursr_ros.params import NodeParams
    from deblursr_ros.tools.contact_sheet import pick_evenly, write_contact_sheet
    from deblursr_ros.tools.video import VideoWriter

    params = params if params is not None else NodeParams()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    started = time.monotonic()
    mcap = out / 'sharp.mcap'
    if mcap.exists():
        shutil.rmtree(mcap)
    with open_bag(bag_path) as bag:
        topics = topics or choose_topics(bag.topics())
        infos = bag.topic_infos()
        wanted = [
            t
            for t in (topics.events, topics.frames, topics.exposure, topics.ground_truth)
            if t is not None
        ]
        sheet = set(pick_evenly(infos[topics.frames].count, sheet_rows))
        with (
            BagWriter(mcap) as writer,
            VideoWriter(out / 'sharp.mp4', fps) as video,
            tqdm(
                total=sum(infos[t].count for t in wanted),
                unit='msg',
                disable=not progress,
                desc='deblur_bag',
            ) as bar,
        ):
            run = OfflineRun(params, topics, sheet, (writer, video, bar))
            for topic, msgtype, _t_ns, raw in bag.messages(wanted):
                bar.update(1)
                if topic == topics.events:
                    run.on_event_bytes(raw, msgtype)
                else:
                    run.on_message(topic, bag.deserialize(raw, msgtype))
                run.serve(0.0)
            # The bag has ended: nothing more can arrive, so every waiting frame times out now.
            run.serve(float('inf'))
    result = run.result
    result.dropped = dict(run.windower.dropped + run.inputs.dropped)
    run.score.flush(final=True)
    result.psnr_sharp_db = float(np.mean(run.score.sharp_db)) if run.score.sharp_db else None
    result.psnr_blurry_db = float(np.mean(run.score.blurry_db)) if run.score.blurry_db else None
    result.outputs = {'bag': str(mcap), 'video': str(out / 'sharp.mp4')}
    rows = run.sheet_rows()
    if rows:
        write_contact_sheet(out / 'contact_sheet.png', rows)
        result.outputs['contact_sheet'] = str(out / 'contact_sheet.png')
    result.seconds = time.monotonic() - started
    (out / 'metrics.json').write_text(json.dumps(result.__dict__, indent=2) + '\n')
    return result


def _parse_args(argv: Sequence[str]) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog='deblur_bag', description=__doc__.split('\n\n')[0])
    parser.add_argument(
        'bag', help='rosbag2 folder, .mcap, .db3 or ROS 1 .bag with frames and events'
    )
    parser.add_argument('--out', default='out', help='output folder (default out/)')
    parser.add_argument(
        '--model', default=None, help='fast | default | edi | checkpoint path (node default)'
    )
    parser.add_argument(
        '--device', default=None, help='torch device: cpu, cuda, cuda:N (node default)'
    )
    parser.add_argument(
        '--precision',
        default=None,
        choices=('fp32', 'bf16'),
        help='the network under bfloat16 autocast or not (node default: fp32)',
    )
    parser.add_argument(
        '--frame-noise',
        type=float,
        default=None,
        help="the frames' read-noise std for the normalization target (node default: -1, the "
        "model's record; 0 = off)",
    )
    parser.add_argument('--frames-per-exposure', type=int, default=None)
    parser.add_argument(
        '--exposure-us',
        type=int,
        default=None,
        help='exposure when the bag has no exposure topic (node default)',
    )
    parser.add_argument('--stamp-position', default=None, choices=('mid', 'start', 'end'))
    parser.add_argument('--output-encoding', default=None, choices=('mono8', 'mono16', '32FC1'))
    parser.add_argument('--scale', type=int, default=None)
    parser.add_argument('--events-topic')
    parser.add_argument('--frames-topic')
    parser.add_argument('--exposure-topic')
    parser.add_argument('--ground-truth-topic')
    parser.add_argument(
        '--fps', type=float, default=30.0, help='frame rate of sharp.mp4 (default 30)'
    )
    parser.add_argument('--no-progress', action='store_true', help='no progress bar')
    parser.add_argument(
        '-p',
        '--param',
        action='append',
        default=[],
        metavar='NAME:=VALUE',
        help="any deblur_node parameter, written as for the node's -p (repeatable): e.g. "
        '-p event_clock:=header -p "event_to_frame_homography:=[0.5, 0, 0, 0, 0.5, 0, 0, 0, 1]"',
    )
    return parser.parse_args(argv)


def parse_param(spec: str) -> tuple[str, Any]:
    """'name:=value' -> (name, value), the value read as YAML like ROS does (1 -> int, 1.0 ->
    float, [1, 2] -> list, text -> str)."""
    import yaml

    name, sep, text = spec.partition(':=')
    if not sep or not name:
        raise ValueError(f'a parameter is written NAME:=VALUE, got {spec!r}: e.g. model:=fast')
    try:
        value = yaml.safe_load(text)
    except yaml.YAMLError:
        value = text
    return name.strip(), text if value is None else value


def main(argv: Sequence[str] | None = None) -> int:
    args = _parse_args(sys.argv[1:] if argv is None else argv)
    from deblursr_core.allocator import tune_allocator

    tune_allocator()  # each window's tensors reused, not faulted in again (allocator.py)
    try:
        from deblursr_ros.bagio import open_bag
        from deblursr_ros.params import NodeParams

        overrides = {
            name: getattr(args, name)
            for name in (
                'model',
                'device',
                'precision',
                'frame_noise',
                'frames_per_exposure',
                'exposure_us',
                'stamp_position',
                'output_encoding',
                'scale',
            )
            if getattr(args, name) is not None
        }
        overrides.update(parse_param(spec) for spec in args.param)
        params = NodeParams.from_mapping(overrides)
        with open_bag(args.bag) as bag:
            topics = choose_topics(
                bag.topics(),
                args.events_topic,
                args.frames_topic,
                args.exposure_topic,
                args.ground_truth_topic,
            )
        result = run_offline(
            args.bag, args.out, params, topics, fps=args.fps, progress=not args.no_progress
        )
    except KeyboardInterrupt:
        print('deblur_bag: interrupted', file=sys.stderr)
        return 130
    except Exception as error:  # noqa: BLE001 - a bad bag, model or option ends here, with why
        from deblursr_ros.tools.bag_replay import describe_error

        print(f'deblur_bag: error: {args.bag}: {describe_error(error)}', file=sys.stderr)
        return 2
    print(
        f'deblur_bag: {result.frames_in} frames -> {result.windows} windows '
        f'({result.static_windows} static), '
        f'{result.sharp_frames} sharp frames in {result.seconds:.1f} s '
        f'(model {result.model_seconds:.1f} s); dropped {result.dropped}'
    )
    if result.psnr_sharp_db is not None:
        print(
            f'deblur_bag: PSNR against the ground truth: sharp {result.psnr_sharp_db:.2f} dB, '
            f'blurry input {result.psnr_blurry_db:.2f} dB'
        )
    for kind, path in result.outputs.items():
        print(f'deblur_bag: {kind}: {path}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
