"""Converters to rosbag2: the real DAVIS346 AEDAT4 recording, and the project's simulator; and the
sample bags committed in bags/."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from recordings import needs, real

from deblursr_core.data.aedat import read_aedat
from deblursr_ros.bagio import open_bag
from deblursr_ros.decoders import EventDecoder
from deblursr_ros.images import image_to_luminance
from deblursr_ros.tools import aedat_to_bag, synth_to_bag
from deblursr_ros.tools.synth_to_bag import SynthConfig, simulate_recording, write_synthetic_bag
from deblursr_ros.window import render_timestamps

REPO = Path(__file__).resolve().parents[2]
AEDAT = real('davis346_aedat4', 'davis346_cars_sample.aedat4')
BAGS = REPO / 'bags'


def _stamp(msg) -> int:
    return msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec


def _read(bag: Path) -> dict[str, list]:
    """topic -> [(record time, message)], events decoded into one array under 'events'."""
    out: dict[str, list] = {}
    decoder = EventDecoder()
    chunks = []
    with open_bag(bag) as reader:
        for topic, msgtype, t_ns, raw in reader.messages():
            msg = reader.deserialize(raw, msgtype)
            out.setdefault(topic, []).append((t_ns, msg))
            if msgtype == 'event_camera_msgs/msg/EventPacket':
                events = decoder.decode(msg)
                chunks.append(events)
                # A packet is recorded when its time slice closes: after its last event.
                assert len(events) == 0 or t_ns >= int(events['t'][-1])
    out['events'] = [np.concatenate(chunks)] if chunks else []
    return out


needs_aedat = needs(AEDAT)


@needs_aedat
@pytest.mark.parametrize('encoding', ['libcaer_cmp', 'mono'])
def test_davis_recording_keeps_every_event_frame_and_exposure(
    tmp_path: Path, encoding: str
) -> None:
    recording = read_aedat(AEDAT)
    assert aedat_to_bag.main([str(AEDAT), str(tmp_path / 'bag'), '--encoding', encoding]) == 0
    bag = _read(tmp_path / 'bag')
    events = bag['events'][0]
    assert len(events) == 6676  # the count the recording's source documents
    for name in ('t', 'x', 'y', 'p'):
        np.testing.assert_array_equal(events[name], recording.events[name])
    frames = bag['/event_camera/image_raw']
    exposures = bag['/event_camera/exposure']
    assert len(frames) == len(exposures) == len(recording.frames) == 4
    for (t_frame, image), (t_exposure, exposure), source in zip(
        frames, exposures, recording.frames, strict=True
    ):
        # Stamped mid-exposure in sensor time, like libcaer_driver; exposure in us, recorded first.
        assert _stamp(image) == (source.exposure_begin_ns + source.exposure_end_ns) // 2
        assert exposure.data == 500
        assert t_exposure < t_frame == source.readout_end_ns
        assert image.encoding == 'mono16'
        np.testing.assert_array_equal(image_to_luminance(image), source.pixels / np.float32(255))


def test_aedat_errors_name_the_file_and_leave_no_bag(tmp_path: Path, capsys) -> None:
    assert aedat_to_bag.main([str(tmp_path / 'none.aedat4'), str(tmp_path / 'bag')]) == 2
    assert 'no AEDAT4 file at' in capsys.readouterr().err
    if AEDAT.exists():
        truncated = tmp_path / 'truncated.aedat4'
        truncated.write_bytes(AEDAT.read_bytes()[:200_000])
        assert aedat_to_bag.main([str(truncated), str(tmp_path / 'bag')]) == 2
        assert f'cannot decode {truncated} as AEDAT4' in capsys.readouterr().err
    assert not (tmp_path / 'bag').exists()


SMALL = SynthConfig(
    height=32, width=40, frames=2, ground_truth_per_frame=5, sim_step_us=500, blur_samples=24
)


def test_synthetic_bag_is_laid_out_like_a_davis_recording_with_its_ground_truth(
    tmp_path: Path,
) -> None:
    counts = write_synthetic_bag(tmp_path / 'bag', SMALL)
    recording = simulate_recording(SMALL)  # deterministic for a seed
    assert counts['/event_camera/image_raw'] == counts['/event_camera/exposure'] == 2
    assert counts['/event_camera/ground_truth/image_raw'] == 2 * 5
    bag = _read(tmp_path / 'bag')
    events = bag['events'][0]
    for name in ('t', 'x', 'y', 'p'):
        np.testing.assert_array_equal(events[name], recording.events[name])
    truth = bag['/event_camera/ground_truth/image_raw']
    for k, (t_frame, frame) in enumerate(bag['/event_camera/image_raw']):
        t0, t1 = (int(v) for v in recording.windows_ns[k])
        assert t1 - t0 == SMALL.exposure_us * 1000
        assert _stamp(frame) == (t0 + t1) // 2
        assert t_frame > t1  # published after the exposure
        assert events['t'][0] < t0 and events['t'][-1] > t1  # events beyond both ends
        gt = truth[5 * k : 5 * k + 5]
        assert [_stamp(m) for _t, m in gt] == render_timestamps(t0, t1, 5).tolist()
        # A global-shutter exposure integrates the sharp scene: the blurry frame is the mean of the
        # truth
        # (5 samples against the writer's 24, hence the tolerance).
        mean_truth = np.mean([image_to_luminance(m) for _t, m in gt], axis=0)
        assert np.abs(image_to_luminance(frame) - mean_truth).mean() < 0.02
        assert np.abs(image_to_luminance(frame) - image_to_luminance(gt[0][1])).mean() > 0.01


def test_synthetic_converter_refuses_overlapping_exposures() -> None:
    with pytest.raises(
        ValueError, match='period_us 10000 < exposure_us 20000: exposures would overlap'
    ):
        SynthConfig(period_us=10_000)
    assert synth_to_bag.main(['/nonexistent-dir/x', '--frames', '0']) == 2


# The committed sample bags: golden counts, sizes, and provenance.
GOLDEN = {
    'synthetic': {
        '/event_camera/events': 151,
        '/event_camera/image_raw': 6,
        '/event_camera/exposure': 6,
        '/event_camera/ground_truth/image_raw': 84,
    },
    'davis346_cars': {
        '/event_camera/events': 170,
        '/event_camera/image_raw': 4,
        '/event_camera/exposure': 4,
    },
    'test_events_2': {'/event_camera/events': 100},
    'hybrid': {
        '/prophesee/events': 151,
        '/frame_camera/image_raw': 6,
        '/frame_camera/exposure': 6,
        '/frame_camera/ground_truth/image_raw': 84,
    },
}


@pytest.mark.parametrize('name', sorted(GOLDEN))
def test_sample_bags_have_their_golden_counts_and_stay_under_10_mb(name: str) -> None:
    folder = BAGS / name
    assert sum(f.stat().st_size for f in folder.iterdir()) <= 10 * 1024 * 1024
    with open_bag(folder) as reader:
        assert {t: i.count for t, i in reader.topic_infos().items()} == GOLDEN[name]
    assert name in (BAGS / 'README.md').read_text()


def test_the_event_only_bag_decodes_to_the_upstream_counts() -> None:
    events = _read(BAGS / 'test_events_2')['events'][0]
    assert (len(events), int((events['p'] > 0).sum())) == (571_266, 211_043)


# What a regenerated synthetic bag may differ by from the committed one. The scene is rendered
# with OpenCV (warps, resizes, blurs), whose float kernels are chosen at run time for the CPU
# (SSE, AVX2, AVX-512, with or without fused multiply-adds), and the simulator takes numpy's
# vectorized log, dispatched the same way; so another machine can round a pixel's last bit the
# other way: frames then move by an LSB of mono16, and an event whose
# log-intensity crossing sits within that rounding of a threshold moves or vanishes. Everything
# that does not pass through a float kernel (topics, counts, record times, stamps, exposures) must
# be equal.
MAX_PIXEL_LSB = 2  # mono16 steps, per pixel
MAX_PIXELS_CHANGED = 0.01  # share of all frame pixels
MAX_EVENTS_CHANGED = 0.01  # share of the committed events with no identical (t, x, y, p) twin


def _content(bag: Path) -> tuple[list, dict[str, list], np.ndarray]:
    """(every message's (topic, type, record time, stamp)), topic -> decoded payloads, events."""
    index: list = []
    payloads: dict[str, list] = {}
    decoder = EventDecoder()
    events = []
    with open_bag(bag) as reader:
        for topic, msgtype, t_ns, raw in reader.messages():
            msg = reader.deserialize(raw, msgtype)
            header = getattr(msg, 'header', None)
            index.append((topic, msgtype, t_ns, _stamp(msg) if header else None))
            if msgtype == 'event_camera_msgs/msg/EventPacket':
                events.append(decoder.decode(msg))
            elif msgtype == 'sensor_msgs/msg/Image':
                dtype = '<u2' if msg.encoding.endswith('16') else 'u1'
                pixels = np.frombuffer(bytes(msg.data), dtype).reshape(msg.height, -1)
                payloads.setdefault(topic, []).append((msg.encoding, pixels.astype(np.int64)))
            else:
                payloads.setdefault(topic, []).append(getattr(msg, 'data', None))
    return index, payloads, np.concatenate(events)


def _event_tuples(events: np.ndarray) -> set[tuple[int, int, int, int]]:
    columns = np.stack([events[k].astype(np.int64) for k in ('t', 'x', 'y', 'p')], axis=1)
    return set(map(tuple, columns.tolist()))


def test_the_committed_synthetic_bag_is_what_synth_to_bag_writes(tmp_path: Path) -> None:
    write_synthetic_bag(tmp_path / 'bag', SynthConfig())
    _assert_same_content(
        tmp_path / 'bag',
        BAGS / 'synthetic',
        ('/event_camera/image_raw', '/event_camera/ground_truth/image_raw'),
        ('/event_camera/exposure',),
    )


def _assert_same_content(
    fresh_bag: Path,
    committed_bag: Path,
    image_topics: tuple[str, ...],
    exact: tuple[str, ...] = (),
) -> None:
    """Everything outside a float kernel equal; frames and events within the tolerances."""
    fresh_index, fresh, fresh_events = _content(fresh_bag)
    committed_index, committed, committed_events = _content(committed_bag)
    assert fresh_index == committed_index
    for topic in exact:
        assert fresh[topic] == committed[topic]
    changed = total = 0
    for topic in image_topics:
        for (encoding, a), (committed_encoding, b) in zip(
            fresh[topic], committed[topic], strict=True
        ):
            assert encoding == committed_encoding
            assert np.abs(a - b).max() <= MAX_PIXEL_LSB, topic
            changed += int((a != b).sum())
            total += a.size
    assert changed <= MAX_PIXELS_CHANGED * total, f'{changed} of {total} pixels changed'
    n = len(committed_events)
    assert abs(len(fresh_events) - n) <= MAX_EVENTS_CHANGED * n
    missing = len(_event_tuples(committed_events) - _event_tuples(fresh_events))
    assert missing <= MAX_EVENTS_CHANGED * n, f'{missing} of {n} events moved'


def test_the_committed_hybrid_bag_is_what_synth_hybrid_to_bag_writes(tmp_path: Path) -> None:
    from deblursr_ros.tools.synth_hybrid_to_bag import HybridConfig, write_hybrid_bag

    write_hybrid_bag(tmp_path / 'bag', HybridConfig())
    _assert_same_content(tmp_path / 'bag', BAGS / 'hybrid', ('/frame_camera/image_raw',))


def test_the_hybrid_bag_has_sensor_time_events_ros_time_frames_and_a_pulse_per_frame() -> None:
    from deblursr_ros.decoders import EventDecoder
    from deblursr_ros.tools.synth_hybrid_to_bag import HybridConfig

    config, decoder = HybridConfig(), EventDecoder()
    triggers, delays, frames = [], [], []
    with open_bag(BAGS / 'hybrid') as reader:
        for topic, msgtype, _t, raw in reader.messages():
            msg = reader.deserialize(raw, msgtype)
            if topic not in ('/prophesee/events', '/frame_camera/image_raw'):
                continue
            stamp = msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec
            if topic == '/prophesee/events':
                assert (msg.encoding, msg.time_base, msg.width, msg.height) == (
                    'evt3',
                    0,
                    144,
                    112,
                )
                events = decoder.decode(msg)
                triggers.append(decoder.last_triggers)
                if len(events):
                    delays.append(stamp - int(events['t'][0]))
            elif topic == '/frame_camera/image_raw':
                assert (msg.width, msg.height, msg.header.frame_id) == (160, 120, 'frame_camera')
                frames.append(stamp)
    latency = np.array(delays) - config.clock_offset_ns
    assert latency.min() >= 200_000 and latency.max() < 1_200_000
    edges = np.concatenate(triggers)
    assert edges['edge'].tolist() == [1, 0] * config.frames and set(edges['id']) == {0}
    mids = (edges['t'][0::2] + edges['t'][1::2]) // 2 + config.clock_offset_ns
    assert mids.tolist() == frames  # each frame stamped at its pulse's middle, in ROS time
