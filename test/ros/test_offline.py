"""deblur_bag: offline processing of a bag with the node's window logic and model; its outputs."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from deblursr_core import Deblurrer, DeblurSRNet, ModelConfig, save_checkpoint
from deblursr_core.metrics import psnr
from deblursr_ros.bagio import BagWriter, open_bag
from deblursr_ros.decoders import EventDecoder
from deblursr_ros.images import image_to_luminance, luminance_to_fields
from deblursr_ros.params import NodeParams
from deblursr_ros.tools import offline
from deblursr_ros.tools.offline import SHARP_TOPIC, choose_topics, run_offline
from deblursr_ros.tools.synth_to_bag import SynthConfig, write_synthetic_bag
from deblursr_ros.window import exposure_window, render_timestamps

REPO = Path(__file__).resolve().parents[2]
CONFIG = SynthConfig(
    height=32, width=40, frames=3, ground_truth_per_frame=5, sim_step_us=500, blur_samples=16
)
N = 5


@pytest.fixture(scope='module')
def synthetic_bag(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp('bags') / 'synthetic'
    write_synthetic_bag(path, CONFIG)
    return path


@pytest.fixture(scope='module')
def checkpoint(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """An untrained 'fast' network: the tools must run any checkpoint the same way."""
    torch.manual_seed(0)
    cfg = ModelConfig.preset('fast')
    return save_checkpoint(
        tmp_path_factory.mktemp('models') / 'fast_untrained.pt', DeblurSRNet(cfg), cfg
    )


def _messages(bag: Path) -> dict[str, list]:
    out: dict[str, list] = {}
    with open_bag(bag) as reader:
        for topic, msgtype, t_ns, raw in reader.messages():
            out.setdefault(topic, []).append((t_ns, reader.deserialize(raw, msgtype)))
    return out


def _stamp(msg) -> int:
    return msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec


def test_every_frame_gives_its_sharp_frames_equal_to_the_model_called_on_its_window(
    synthetic_bag: Path, checkpoint: Path, tmp_path: Path
) -> None:
    params = NodeParams(model=str(checkpoint), frames_per_exposure=N, output_encoding='mono16')
    result = run_offline(synthetic_bag, tmp_path, params, progress=False)
    assert (result.frames_in, result.windows, result.sharp_frames) == (3, 3, 3 * N)
    assert result.dropped == {}

    # Reference, written independently of the Windower: all events decoded, the closed window
    # [stamp - exposure / 2, stamp + exposure / 2], N instants over it, the model called directly.
    source = _messages(synthetic_bag)
    decoder = EventDecoder()
    events = np.concatenate([decoder.decode(m) for _t, m in source['/event_camera/events']])
    model = Deblurrer.load(checkpoint)
    expected = []
    for _t, frame in source['/event_camera/image_raw']:
        t0, t1 = exposure_window(_stamp(frame), CONFIG.exposure_us * 1000, 'mid')
        inside = events[(events['t'] >= t0) & (events['t'] <= t1)]
        stamps = render_timestamps(t0, t1, N)
        sharp = model.deblur(image_to_luminance(frame), inside, (t0, t1), stamps)
        expected += [
            (int(s), luminance_to_fields(img, 'mono16').data)
            for s, img in zip(stamps, sharp, strict=True)
        ]

    written = _messages(tmp_path / 'sharp.mcap')[SHARP_TOPIC]
    assert [(_stamp(m), m.data.tobytes()) for _t, m in written] == expected
    assert [t for t, _m in written] == [s for s, _d in expected]  # recorded at their stamps

    capture = cv2.VideoCapture(str(tmp_path / 'sharp.mp4'))
    assert int(capture.get(cv2.CAP_PROP_FRAME_COUNT)) == 3 * N
    sheet = cv2.imread(str(tmp_path / 'contact_sheet.png'))
    assert (
        sheet is not None and sheet.shape[0] > 3 * 2 * 100
    )  # 3 rows, each with a ground-truth line
    metrics = json.loads((tmp_path / 'metrics.json').read_text())
    assert metrics['sharp_frames'] == 3 * N


def test_psnr_compares_each_sharp_frame_with_the_truth_at_its_stamp(
    synthetic_bag: Path, checkpoint: Path, tmp_path: Path
) -> None:
    params = NodeParams(model=str(checkpoint), frames_per_exposure=N, output_encoding='32FC1')
    result = run_offline(synthetic_bag, tmp_path, params, progress=False)
    source = _messages(synthetic_bag)
    truth = {
        _stamp(m): image_to_luminance(m)
        for _t, m in source['/event_camera/ground_truth/image_raw']
    }
    frames = [image_to_luminance(m) for _t, m in source['/event_camera/image_raw']]
    sharp = _messages(tmp_path / 'sharp.mcap')[SHARP_TOPIC]
    scores = [psnr(truth[_stamp(m)], image_to_luminance(m)) for _t, m in sharp]
    blurry = [psnr(truth[_stamp(m)], frames[i // N]) for i, (_t, m) in enumerate(sharp)]
    assert result.psnr_sharp_db == pytest.approx(np.mean(scores), abs=1e-6)
    assert result.psnr_blurry_db == pytest.approx(np.mean(blurry), abs=1e-6)


def test_topics_are_found_by_type_and_name() -> None:
    topics = {
        '/cam/events': 'event_camera_msgs/msg/EventPacket',
        '/cam/image_raw': 'sensor_msgs/msg/Image',
        '/cam/exposure': 'std_msgs/msg/Int32',
        '/cam/ground_truth/image_raw': 'sensor_msgs/msg/Image',
    }
    assert choose_topics(topics) == offline.BagTopics(
        '/cam/events', '/cam/image_raw', '/cam/exposure', '/cam/ground_truth/image_raw'
    )
    legacy = {**topics, '/cam/events': 'event_array_msgs/msg/EventArray'}
    assert choose_topics(legacy).events == '/cam/events'
    with pytest.raises(ValueError, match=r'this recording has no frames: .*\(a hybrid rig\)'):
        choose_topics({'/cam/events': 'event_camera_msgs/msg/EventPacket'})


def test_deblur_bag_fails_with_a_clear_message(tmp_path: Path, capsys, checkpoint: Path) -> None:
    events_only = REPO / 'bags' / 'test_events_2'
    assert (
        offline.main([str(events_only), '--out', str(tmp_path), '--model', str(checkpoint)]) == 2
    )
    err = capsys.readouterr().err
    assert 'this recording has no frames: ' in err and 'event_to_frame_homography' in err

    truncated = tmp_path / 'truncated'
    shutil.copytree(events_only, truncated)
    data = truncated / 'test_events_2_0.mcap'
    data.write_bytes(data.read_bytes()[:100_000])
    assert offline.main([str(truncated), '--out', str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert f'deblur_bag: error: {truncated}: the bag looks truncated or corrupt' in err


def test_deblur_bag_refuses_a_model_that_does_not_load(
    synthetic_bag: Path, tmp_path: Path, capsys
) -> None:
    assert (
        offline.main(
            [str(synthetic_bag), '--out', str(tmp_path), '--model', str(tmp_path / 'missing.pt')]
        )
        == 2
    )
    assert 'cannot load model' in capsys.readouterr().err


def test_a_scale_no_shipped_model_renders_ends_deblur_bag_naming_the_shipped_scales(
    synthetic_bag: Path, tmp_path: Path, capsys
) -> None:
    argv = [str(synthetic_bag), '--out', str(tmp_path), '--model', 'fast', '--scale', '3']
    assert offline.main(argv) == 2
    err = capsys.readouterr().err
    assert 'no shipped model renders scale 3: the shipped scales are 1, 2, 4' in err


def test_a_bag_corrupt_in_the_middle_ends_deblur_bag_with_a_clear_error(
    synthetic_bag: Path, checkpoint: Path, tmp_path: Path, capsys
) -> None:
    corrupt = tmp_path / 'corrupt'
    shutil.copytree(synthetic_bag, corrupt)
    data_file = next(corrupt.glob('*.mcap'))
    data = bytearray(data_file.read_bytes())
    third = len(data) // 3
    data[third : 2 * third] = b'\xff' * (
        2 * third - third
    )  # records of the middle, summary intact
    data_file.write_bytes(bytes(data))
    code = offline.main(
        [str(corrupt), '--out', str(tmp_path / 'out'), '--model', str(checkpoint), '--no-progress']
    )
    assert code == 2
    assert (
        f'deblur_bag: error: {corrupt}: the bag looks truncated or corrupt'
        in capsys.readouterr().err
    )


def test_the_precision_parameter_reaches_the_model(
    synthetic_bag: Path, checkpoint: Path, tmp_path: Path
) -> None:
    # deblur_bag --precision bf16: the node's loader gives the Deblurrer that precision, and the
    # frames come out (bfloat16 network, float32 rendering)
    assert offline.load_model(str(checkpoint), 'cpu', 'bf16').precision == 'bf16'
    assert offline.load_model(str(checkpoint)).precision == 'fp32'
    # frame_noise: < 0 is the checkpoint's record (none here: 0), else the value given
    assert offline.load_model(str(checkpoint)).frame_noise == 0.0
    assert offline.load_model(str(checkpoint), 'cpu', 'fp32', 0.02).frame_noise == 0.02
    argv = [str(synthetic_bag), '--out', str(tmp_path), '--model', str(checkpoint)]
    assert offline.main([*argv, '--precision', 'bf16', '--no-progress']) == 0
    metrics = json.loads((tmp_path / 'metrics.json').read_text())
    assert metrics['sharp_frames'] > 0
    with pytest.raises(SystemExit):
        offline.main([*argv, '--precision', 'fp16'])


def _as_legacy(bag: Path, out: Path) -> Path:
    """The bag with its EventPacket topic recorded as the legacy event_array_msgs/EventArray:
    the same bytes (the same fields) under the old type name."""
    with open_bag(bag) as reader, BagWriter(out) as writer:
        for topic, msgtype, t_ns, raw in reader.messages():
            legacy = msgtype == 'event_camera_msgs/msg/EventPacket'
            writer.write(
                topic, 'event_array_msgs/msg/EventArray' if legacy else msgtype, t_ns, raw
            )
    return out


def test_a_legacy_event_array_bag_gives_the_same_frames_as_event_packets(
    synthetic_bag: Path, checkpoint: Path, tmp_path: Path
) -> None:
    legacy = _as_legacy(synthetic_bag, tmp_path / 'legacy')
    with open_bag(legacy) as reader:
        assert reader.topics()['/event_camera/events'] == 'event_array_msgs/msg/EventArray'
    params = NodeParams(model=str(checkpoint), frames_per_exposure=N, output_encoding='32FC1')
    first = run_offline(synthetic_bag, tmp_path / 'a', params, progress=False)
    again = run_offline(legacy, tmp_path / 'b', params, progress=False)
    assert again.windows == first.windows == CONFIG.frames
    a, b = (_messages(tmp_path / d / 'sharp.mcap')[SHARP_TOPIC] for d in 'ab')
    assert [(t, bytes(m.data)) for t, m in a] == [(t, bytes(m.data)) for t, m in b]


def test_deblur_bag_takes_any_node_parameter_with_p(synthetic_bag: Path, tmp_path: Path) -> None:
    assert offline.parse_param('event_to_frame_homography:=[2, 0, 0, 0, 2, 0, 0, 0, 1]') == (
        'event_to_frame_homography',
        [2, 0, 0, 0, 2, 0, 0, 0, 1],
    )
    assert offline.parse_param('model:=fast') == ('model', 'fast')
    code = offline.main(
        [
            str(synthetic_bag),
            '--out',
            str(tmp_path),
            '--model',
            'edi',
            '--no-progress',
            '-p',
            'frames_per_exposure:=2',
            '-p',
            'stamp_position:=start',
        ]
    )
    assert code == 0
    sharp = _messages(tmp_path / 'sharp.mcap')[SHARP_TOPIC]
    assert len(sharp) == 2 * CONFIG.frames
    with pytest.raises(ValueError, match='a parameter is written NAME:=VALUE'):
        offline.parse_param('model=fast')


def test_a_misspelled_parameter_ends_deblur_bag_naming_the_closest_one(
    synthetic_bag: Path, tmp_path: Path, capsys
) -> None:
    assert offline.main([str(synthetic_bag), '--out', str(tmp_path), '-p', 'modle:=edi']) == 2
    assert "unknown parameter 'modle' (did you mean 'model'?)" in capsys.readouterr().err


_BLOCK_RCLPY = """
import sys
class NoRclpy:
    def find_spec(self, name, path=None, target=None):
        if name == 'rclpy' or name.startswith('rclpy.'):
            raise ImportError('rclpy is blocked in this test')
        return None
sys.meta_path.insert(0, NoRclpy())
from deblursr_ros.tools import offline
code = offline.main(sys.argv[1:])
assert not any(m == 'rclpy' or m.startswith('rclpy.') for m in sys.modules), 'rclpy imported'
sys.exit(code)
"""


def test_deblur_bag_runs_without_rclpy(synthetic_bag: Path, tmp_path: Path) -> None:
    import subprocess
    import sys

    result = subprocess.run(
        [
            sys.executable,
            '-c',
            _BLOCK_RCLPY,
            str(synthetic_bag),
            '--out',
            str(tmp_path),
            '--model',
            'edi',
            '--no-progress',
            '--frames-per-exposure',
            '2',
        ],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert result.returncode == 0, result.stdout + result.stderr
    assert f'{CONFIG.frames} frames -> {CONFIG.frames} windows' in result.stdout
