"""synth_hybrid_to_bag: a rosbag2 of a hybrid rig from the project's simulator: an events-only
camera (Prophesee-like: evt3, sensor clock, trigger input) beside a frame camera of another
resolution (ROS clock), with the ground truth on its own topic.

One continuous synthetic scene (deblursr_core.data.scene) is seen by both cameras. The frame
camera sees it in its own pixel grid; the event camera's pixel (x, y) sees the scene at frame
coordinates ``H (x, y, 1)`` for a known homography ``H`` (the node's
``event_to_frame_homography``), and the events are simulated (deblursr_core.sim) on that view.
The event camera's field of view holds the frame camera's, with a margin whose events fall
outside the frame. The bag has:

    /prophesee/events        event_camera_msgs/EventPacket, evt3, time_base 0: decoded times are
                             sensor time (seconds since the sensor started), as
                             metavision_driver publishes; EXT_TRIGGER edges on channel 0 mark
                             each exposure (rising at its start, falling at its end); the header
                             stamp is the ROS time the packet's first event reached the host
                             (sensor time + the clock offset + a latency of 0.2-1.2 ms)
    /frame_camera/image_raw  sensor_msgs/Image mono16 (another resolution), stamped mid-exposure
                             in ROS time, frame_id 'frame_camera'
    /frame_camera/exposure   std_msgs/Int32, exposure in us, recorded when each exposure starts
    /frame_camera/ground_truth/image_raw
                             sensor_msgs/Image mono16: ``ground_truth_per_frame`` sharp frames per
                             exposure in the frame camera's grid, stamped at their instants (ROS
                             time)

Record times are ROS time: a packet when its 1 ms slice closes (plus its latency), a frame 5 ms
after its exposure ends.

    python -m deblursr_ros.tools.synth_hybrid_to_bag bags/hybrid [--frames 6] [--seed 7]
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

__all__ = [
    'HybridConfig',
    'HybridRecording',
    'main',
    'simulate_hybrid',
    'write_hybrid_bag',
]

EVENTS_TOPIC = '/prophesee/events'
FRAME_TOPIC = '/frame_camera/image_raw'
EXPOSURE_TOPIC = '/frame_camera/exposure'
GROUND_TRUTH_TOPIC = '/frame_camera/ground_truth/image_raw'
EVENT_FRAME_ID = 'prophesee'
FRAME_ID = 'frame_camera'
TRIGGER_CHANNEL = 0
_READOUT_NS = 5_000_000  # a frame is published 5 ms after its exposure ends


@dataclass(frozen=True)
class HybridConfig:
    frame_height: int = 120
    frame_width: int = 160
    event_height: int = 112
    event_width: int = 144
    # event pixel -> frame pixel: scale 1.2, rotated by 2 degrees about the frame centre, so the
    # event camera sees a margin around the frame camera's view
    scale: float = 1.2
    rotation_deg: float = 2.0
    frames: int = 6
    exposure_us: int = 20_000
    period_us: int = 25_000
    ground_truth_per_frame: int = 14
    sim_step_us: int = 250
    blur_samples: int = 48
    packet_us: int = 1000
    margin_us: int = 3000
    sensor_start_ns: int = 3_000_000_000  # sensor time of the first exposure start: 3 s
    clock_offset_ns: int = 1_700_000_000_000_000_000 - 3_000_000_000  # ROS time - sensor time
    latency_ns: tuple[int, int] = (200_000, 1_200_000)  # event packet reaching the host
    seed: int = 7
    background: str = 'coffee.png'
    objects: tuple[str, ...] = ('rocket.jpg', 'brick.png')

    def __post_init__(self) -> None:
        if self.period_us < self.exposure_us:
            raise ValueError(
                f'period_us {self.period_us} < exposure_us {self.exposure_us}: '
                'exposures would overlap'
            )

    def homography(self) -> tuple[float, ...]:
        """Event pixel (x, y, 1) -> frame pixel: the event grid's centre on the frame's."""
        angle = np.deg2rad(self.rotation_deg)
        rotation = self.scale * np.array(
            [[np.cos(angle), -np.sin(angle)], [np.sin(angle), np.cos(angle)]]
        )
        event_centre = np.array([(self.event_width - 1) / 2, (self.event_height - 1) / 2])
        frame_centre = np.array([(self.frame_width - 1) / 2, (self.frame_height - 1) / 2])
        shift = frame_centre - rotation @ event_centre
        matrix = np.array([[*rotation[0], shift[0]], [*rotation[1], shift[1]], [0.0, 0.0, 1.0]])
        return tuple(float(v) for v in matrix.ravel())


@dataclass(frozen=True)
class HybridRecording:
    blurry: NDArray[np.float32]  # (F, Hf, Wf)
    windows_ns: NDArray[np.int64]  # (F, 2): exposures in SENSOR time
    ground_truth: NDArray[np.float32]  # (F, G, Hf, Wf)
    ground_truth_ns: NDArray[np.int64]  # (F, G), sensor time
    events: NDArray[np.void]  # EVENT_DTYPE in the event camera's grid, sensor time
    triggers: NDArray[np.void]  # TRIGGER_DTYPE, sensor time


def simulate_hybrid(config: HybridConfig) -> HybridRecording:
    """Renders the scene for both cameras, blurs each exposure and simulates the events."""
    import cv2

    from deblursr_core.data.scene import random_scene
    from deblursr_core.sim import SimConfig, simulate_events
    from deblursr_ros.decoders import TRIGGER_DTYPE
    from deblursr_ros.tools.synth_to_bag import render_exposures

    rng = np.random.default_rng(config.seed)
    hf, wf = config.frame_height, config.frame_width
    matrix = np.array(config.homography()).reshape(3, 3)
    # Where the event pixels look, in frame coordinates: the canvas must hold all of it.
    ys, xs = np.mgrid[0 : config.event_height, 0 : config.event_width]
    points = matrix @ np.stack([xs.ravel(), ys.ravel(), np.ones(xs.size)])
    look_x = (points[0] / points[2]).reshape(xs.shape)
    look_y = (points[1] / points[2]).reshape(xs.shape)
    margin = int(np.ceil(max(-look_x.min(), -look_y.min(), look_x.max() - wf, look_y.max() - hf)))
    margin = max(margin, 0) + 2
    scene = random_scene(
        rng,
        hf + 2 * margin,
        wf + 2 * margin,
        config.background,
        config.objects,
        max_objects=2,
        camera_speed=(4.0, 8.0),
        object_speed=(10.0, 16.0),
    )
    # Velocities only (a recording many exposures long); canvas = frame coordinates + margin.
    scene = dataclasses.replace(
        scene,
        objects=tuple(dataclasses.replace(o, accel=(0.0, 0.0)) for o in scene.objects),
        background=dataclasses.replace(scene.background, accel=(0.0, 0.0)),
    )
    exposure_ns, period_ns = config.exposure_us * 1000, config.period_us * 1000
    map_x = (look_x + margin).astype(np.float32)
    map_y = (look_y + margin).astype(np.float32)

    def canvas(t_ns: int) -> NDArray[np.float32]:
        return scene.render((t_ns - config.sensor_start_ns) / exposure_ns)

    def frame_view(t_ns: int) -> NDArray[np.float32]:
        return canvas(t_ns)[margin : margin + hf, margin : margin + wf]

    def event_view(t_ns: int) -> NDArray[np.float32]:
        return cv2.remap(canvas(t_ns), map_x, map_y, cv2.INTER_LINEAR)

    t0s = config.sensor_start_ns + period_ns * np.arange(config.frames, dtype=np.int64)
    windows, blurry, truth, truth_ns, sim_ns = render_exposures(
        frame_view, t0s, exposure_ns, config
    )
    views = np.stack([event_view(int(t)) for t in sim_ns])
    events = simulate_events(views, sim_ns, SimConfig(), rng)
    events['t'] = events['t'] // 1000 * 1000  # the sensor counts microseconds
    triggers = np.zeros(2 * config.frames, TRIGGER_DTYPE)
    triggers['t'] = windows.ravel()
    triggers['id'] = TRIGGER_CHANNEL
    triggers['edge'] = np.tile([1, 0], config.frames)  # active high: rising opens the exposure
    return HybridRecording(blurry, windows, truth, truth_ns, events, triggers)


def write_hybrid_bag(
    path: str | Path, config: HybridConfig, storage: str = 'mcap'
) -> dict[str, int]:
    """Simulates a hybrid recording and writes it as a rosbag2; returns the count per topic."""
    from deblursr_ros.bagio import BagWriter
    from deblursr_ros.decoders.encode import encode_evt3
    from deblursr_ros.images import luminance_to_fields

    recording = simulate_hybrid(config)
    offset = config.clock_offset_ns
    rng = np.random.default_rng(config.seed + 1)
    records: list[tuple[int, int, str, str, object]] = []  # (record time, order, topic, type, msg)
    with BagWriter(path, storage=storage) as bag:
        for k, (t0, t1) in enumerate(recording.windows_ns):
            stamp = (int(t0) + int(t1)) // 2 + offset
            records.append(
                (
                    int(t0) + offset,
                    0,
                    EXPOSURE_TOPIC,
                    'std_msgs/msg/Int32',
                    bag.int32(config.exposure_us),
                )
            )
            sent = int(t1) + offset + _READOUT_NS
            fields = luminance_to_fields(recording.blurry[k], 'mono16')
            records.append(
                (sent, 1, FRAME_TOPIC, 'sensor_msgs/msg/Image', bag.image(stamp, FRAME_ID, fields))
            )
            for image, t_ns in zip(
                recording.ground_truth[k], recording.ground_truth_ns[k], strict=True
            ):
                truth = bag.image(
                    int(t_ns) + offset, FRAME_ID, luminance_to_fields(image, 'mono16')
                )
                records.append((sent, 2, GROUND_TRUTH_TOPIC, 'sensor_msgs/msg/Image', truth))
        events, triggers = recording.events, recording.triggers
        packet_ns = config.packet_us * 1000
        start = int(min(events['t'][0], triggers['t'][0]))
        end = int(max(events['t'][-1], triggers['t'][-1]))
        seq = 0
        for begin in range(start, end + 1, packet_ns):
            ev = events[(events['t'] >= begin) & (events['t'] < begin + packet_ns)]
            tr = triggers[(triggers['t'] >= begin) & (triggers['t'] < begin + packet_ns)]
            if ev.size == 0 and tr.size == 0:
                continue
            first = int(min(ev['t'][0] if ev.size else end, tr['t'][0] if tr.size else end))
            stamp = first + offset + int(rng.integers(*config.latency_ns))
            message = bag.event_packet(
                stamp,
                EVENT_FRAME_ID,
                config.event_height,
                config.event_width,
                seq,
                0,
                'evt3',
                encode_evt3(ev, tr),
            )
            records.append(
                (
                    begin + packet_ns + offset + (stamp - first - offset),
                    1,
                    EVENTS_TOPIC,
                    'event_camera_msgs/msg/EventPacket',
                    message,
                )
            )
            seq += 1
        records.sort(key=lambda r: (r[0], r[1]))
        for t_ns, _order, topic, msgtype, message in records:
            bag.write(topic, msgtype, t_ns, message)
        return dict(bag.counts)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog='synth_hybrid_to_bag', description=__doc__.split('\n\n')[0]
    )
    parser.add_argument('output', help='rosbag2 folder to create')
    parser.add_argument('--frames', type=int, default=HybridConfig.frames)
    parser.add_argument('--seed', type=int, default=HybridConfig.seed)
    parser.add_argument('--storage', default='mcap', choices=('mcap', 'sqlite3'))
    args = parser.parse_args(sys.argv[1:] if argv is None else argv)
    try:
        config = HybridConfig(frames=args.frames, seed=args.seed)
        counts = write_hybrid_bag(args.output, config, storage=args.storage)
    except (ValueError, OSError) as error:
        print(f'synth_hybrid_to_bag: error: {error}', file=sys.stderr)
        return 2
    for topic, count in sorted(counts.items()):
        print(f'{topic}: {count}')
    print(
        'event_to_frame_homography: [' + ', '.join(f'{v:.6g}' for v in config.homography()) + ']'
    )
    return 0


if __name__ == '__main__':
    sys.exit(main())
