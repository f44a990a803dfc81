"""synth_to_bag: a rosbag2 from the project's simulator, laid out like a DAVIS driver's recording,
with the ground truth on its own topic.

One continuous synthetic scene (deblursr_core.data.scene, photographs that scikit-image ships) is
filmed by a simulated DAVIS: an ESIM-style event stream (deblursr_core.sim) over the whole
recording, and blurry frames that average the sharp scene over each exposure (the physics of a
global-shutter exposure). The bag has:

    /event_camera/events        event_camera_msgs/EventPacket (libcaer_cmp), one per packet_us
    /event_camera/image_raw     sensor_msgs/Image mono16, stamped mid-exposure (sensor time)
    /event_camera/exposure      std_msgs/Int32, exposure in us, recorded when each exposure starts
    /event_camera/ground_truth/image_raw
                                sensor_msgs/Image mono16: `ground_truth_per_frame` sharp frames per
                                exposure, stamped at their instants (window.render_timestamps)

Record times follow a driver: packets when they close, a frame 1 ms after its exposure ends. The
exposure is recorded when the exposure starts, well before its frame: a subscriber then has it
whatever order the middleware delivers the two topics in (deblur_node takes the latest ~/exposure
value for each frame).

    python -m deblursr_ros.tools.synth_to_bag bags/synthetic [--frames 6] [--seed 5]

"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

__all__ = ['SynthConfig', 'SynthRecording', 'main', 'simulate_recording', 'write_synthetic_bag']

FRAME_TOPIC = '/event_camera/image_raw'
EVENTS_TOPIC = '/event_camera/events'
EXPOSURE_TOPIC = '/event_camera/exposure'
GROUND_TRUTH_TOPIC = '/event_camera/ground_truth/image_raw'
FRAME_ID = 'camera'
_READOUT_NS = 1_000_000  # a frame is published 1 ms after its exposure ends


@dataclass(frozen=True)
class SynthConfig:
    height: int = 128
    width: int = 160
    frames: int = 6
    exposure_us: int = 20_000  # blur window of each frame
    period_us: int = 25_000  # frame to frame (40 fps)
    ground_truth_per_frame: int = 14  # sharp frames per exposure, as in the paper's GoPro protocol
    sim_step_us: int = 250  # sharp frames fed to the event simulator
    blur_samples: int = 48  # sharp frames averaged into each blurry frame
    packet_us: int = 1000  # events per EventPacket, as libcaer_driver's default
    margin_us: int = 3000  # events before the first and after the last exposure
    start_ns: int = 1_700_000_000_000_000_000  # sensor time of the first exposure start
    seed: int = 5
    background: str = 'coffee.png'  # test-split photographs: the shipped models never saw them
    objects: tuple[str, ...] = ('rocket.jpg', 'brick.png')
    encoding: str = 'libcaer_cmp'

    def __post_init__(self) -> None:
        if self.period_us < self.exposure_us:
            raise ValueError(
                f'period_us {self.period_us} < exposure_us {self.exposure_us}: '
                'exposures would overlap'
            )
        if self.frames < 1 or self.ground_truth_per_frame < 1:
            raise ValueError(
                f'frames and ground_truth_per_frame must be >= 1, got {self.frames} and '
                f'{self.ground_truth_per_frame}'
            )


@dataclass(frozen=True)
class SynthRecording:
    blurry: NDArray[np.float32]  # (F, H, W)
    windows_ns: NDArray[np.int64]  # (F, 2): exposure [t0, t1] of each frame
    ground_truth: NDArray[np.float32]  # (F, G, H, W)
    ground_truth_ns: NDArray[np.int64]  # (F, G)
    events: NDArray[np.void]  # EVENT_DTYPE, sorted, over the whole recording


def simulate_recording(config: SynthConfig) -> SynthRecording:
    """Renders the scene, blurs each exposure and simulates the events of the whole recording."""
    from deblursr_core.data.scene import random_scene
    from deblursr_core.sim import SimConfig, simulate_events

    rng = np.random.default_rng(config.seed)
    scene = random_scene(
        rng,
        config.height,
        config.width,
        config.background,
        config.objects,
        max_objects=2,
        camera_speed=(4.0, 8.0),
        object_speed=(10.0, 16.0),
    )
    # The scene's motion is quadratic in its time u (one unit = one exposure); over a recording
    # many
    # exposures long, acceleration would carry objects out of view: keep the velocities only.
    scene = dataclasses.replace(
        scene,
        objects=tuple(dataclasses.replace(o, accel=(0.0, 0.0)) for o in scene.objects),
        background=dataclasses.replace(scene.background, accel=(0.0, 0.0)),
    )
    exposure_ns, period_ns = config.exposure_us * 1000, config.period_us * 1000

    def render(t_ns: int) -> NDArray[np.float32]:
        return scene.render((t_ns - config.start_ns) / exposure_ns)

    t0s = config.start_ns + period_ns * np.arange(config.frames, dtype=np.int64)
    windows, blurry, truth, truth_ns, sim_ns = render_exposures(render, t0s, exposure_ns, config)
    events = simulate_events(np.stack([render(int(t)) for t in sim_ns]), sim_ns, SimConfig(), rng)
    # A DAVIS clock counts microseconds (and libcaer_cmp carries them): put the events on that
    # grid.
    events['t'] = events['t'] // 1000 * 1000
    return SynthRecording(blurry, windows, truth, truth_ns, events)


def render_exposures(
    render: Callable[[int], NDArray[np.float32]],
    t0s: NDArray[np.int64],
    exposure_ns: int,
    config: Any,
) -> tuple[NDArray, NDArray[np.float32], NDArray[np.float32], NDArray[np.int64], NDArray]:
    """The frames of exposures starting at ``t0s``, from a sharp-frame renderer (t_ns -> frame):
    (windows (F, 2), blurry (F, H, W), ground truth (F, N, H, W) and its stamps (F, N), the
    simulator's instants). ``config`` gives blur_samples, ground_truth_per_frame, margin_us and
    sim_step_us (SynthConfig, HybridConfig)."""
    from deblursr_ros.window import render_timestamps

    windows = np.stack([t0s, t0s + exposure_ns], axis=1)
    blurry, truth, truth_ns = [], [], []
    for t0, t1 in windows:
        # Midpoint rule over the exposure: the mean of the sharp frames the shutter integrates.
        instants = t0 + ((2 * np.arange(config.blur_samples) + 1) * exposure_ns) // (
            2 * config.blur_samples
        )
        blurry.append(np.mean([render(int(t)) for t in instants], axis=0))
        stamps = render_timestamps(int(t0), int(t1), config.ground_truth_per_frame)
        truth.append(np.stack([render(int(t)) for t in stamps]))
        truth_ns.append(stamps)
    margin_ns, step_ns = config.margin_us * 1000, config.sim_step_us * 1000
    sim_ns = np.arange(
        int(windows[0, 0]) - margin_ns, int(windows[-1, 1]) + margin_ns + 1, step_ns
    )
    sim_ns = np.union1d(sim_ns, np.concatenate(truth_ns))  # the truth instants are on the path
    return (
        windows,
        np.stack(blurry).astype(np.float32),
        np.stack(truth).astype(np.float32),
        np.stack(truth_ns),
        sim_ns,
    )


def write_synthetic_bag(
    path: str | Path, config: SynthConfig, storage: str = 'mcap'
) -> dict[str, int]:
    """Simulates a recording and writes it as a rosbag2; returns the message count per topic."""
    from deblursr_ros.bagio import BagWriter
    from deblursr_ros.images import luminance_to_fields
    from deblursr_ros.tools.aedat_to_bag import write_event_packets

    recording = simulate_recording(config)
    with BagWriter(path, storage=storage) as bag:
        records: list[tuple[int, int, str, object]] = []  # (record time, order, topic, message)
        for k, (t0, t1) in enumerate(recording.windows_ns):
            stamp = (int(t0) + int(t1)) // 2
            sent = int(t1) + _READOUT_NS
            records.append((int(t0), 0, EXPOSURE_TOPIC, bag.int32(config.exposure_us)))
            records.append(
                (
                    sent,
                    1,
                    FRAME_TOPIC,
                    bag.image(stamp, FRAME_ID, luminance_to_fields(recording.blurry[k], 'mono16')),
                )
            )
            for image, t_ns in zip(
                recording.ground_truth[k], recording.ground_truth_ns[k], strict=True
            ):
                records.append(
                    (
                        sent,
                        2,
                        GROUND_TRUTH_TOPIC,
                        bag.image(int(t_ns), FRAME_ID, luminance_to_fields(image, 'mono16')),
                    )
                )
        records.sort(key=lambda r: (r[0], r[1]))
        types = {
            EXPOSURE_TOPIC: 'std_msgs/msg/Int32',
            FRAME_TOPIC: 'sensor_msgs/msg/Image',
            GROUND_TRUTH_TOPIC: 'sensor_msgs/msg/Image',
        }
        write_event_packets(
            bag,
            EVENTS_TOPIC,
            recording.events,
            config.height,
            config.width,
            config.packet_us * 1000,
            config.encoding,
            FRAME_ID,
            others=[(t, types[topic], topic, msg) for t, _, topic, msg in records],
        )
        return dict(bag.counts)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog='synth_to_bag', description=__doc__.split('\n\n')[0])
    parser.add_argument('output', help='rosbag2 folder to create')
    parser.add_argument('--frames', type=int, default=SynthConfig.frames)
    parser.add_argument('--height', type=int, default=SynthConfig.height)
    parser.add_argument('--width', type=int, default=SynthConfig.width)
    parser.add_argument('--seed', type=int, default=SynthConfig.seed)
    parser.add_argument(
        '--encoding', default=SynthConfig.encoding, choices=('libcaer_cmp', 'mono')
    )
    parser.add_argument('--storage', default='mcap', choices=('mcap', 'sqlite3'))
    args = parser.parse_args(sys.argv[1:] if argv is None else argv)
    try:
        config = SynthConfig(
            height=args.height,
            width=args.width,
            frames=args.frames,
            seed=args.seed,
            encoding=args.encoding,
        )
        counts = write_synthetic_bag(args.output, config, storage=args.storage)
    except (ValueError, OSError) as error:
        print(f'synth_to_bag: error: {error}', file=sys.stderr)
        return 2
    for topic, count in sorted(counts.items()):
        print(f'{topic}: {count}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
