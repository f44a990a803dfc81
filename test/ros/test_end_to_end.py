"""The whole live path, as a user runs it: bag_replay (step mode) and deblur_node in their own
processes, and a recorder subscribed to the node. Every frame of the synthetic bag must come back
as its N sharp frames with the right stamps, closer to the bag's ground truth than the blurry input
is."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip('rclpy')
pytest.importorskip('event_camera_msgs.msg')

from deblursr_core.metrics import psnr
from deblursr_ros.bagio import open_bag
from deblursr_ros.images import image_to_luminance
from deblursr_ros.tools.demo import run_pipeline, write_outputs
from deblursr_ros.window import exposure_window, render_timestamps

pytestmark = pytest.mark.ros

REPO = Path(__file__).resolve().parents[2]
BAG = REPO / 'bags' / 'synthetic'
N = 14  # the bag's ground-truth frames per exposure, so every sharp frame has its reference


def _model() -> str:
    """$DEBLURSR_E2E_MODEL (a checkpoint to try), else the shipped fast model; EDI (no weights) until it
    ships."""
    if os.environ.get('DEBLURSR_E2E_MODEL'):
        return os.environ['DEBLURSR_E2E_MODEL']
    return 'fast' if (REPO / 'deblursr_core' / 'models' / 'fast.pt').is_file() else 'edi'


def _stamp(msg) -> int:
    return msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec


def test_replayed_bag_comes_back_sharp_with_every_frame_and_stamp(ros_env, tmp_path: Path) -> None:
    recorded = run_pipeline(
        BAG, tmp_path, model=_model(), frames_per_exposure=N, step_timeout_s=60.0
    )

    with open_bag(BAG) as reader:
        store = reader.typestore
        source = [(topic, reader.deserialize(raw, m)) for topic, m, _t, raw in reader.messages()]
    exposure_ns = next(m.data for t, m in source if t == '/event_camera/exposure') * 1000
    frames = [m for t, m in source if t == '/event_camera/image_raw']
    truth = {
        _stamp(m): image_to_luminance(m)
        for t, m in source
        if t == '/event_camera/ground_truth/image_raw'
    }
    sharp = [store.deserialize_cdr(raw, 'sensor_msgs/msg/Image') for raw in recorded]

    expected = []
    for frame in frames:
        t0, t1 = exposure_window(_stamp(frame), exposure_ns, 'mid')
        expected += render_timestamps(t0, t1, N).tolist()
    assert sorted(_stamp(m) for m in sharp) == expected  # every frame, N each, no extra, no repeat

    blurry = {}
    for frame in frames:
        t0, t1 = exposure_window(_stamp(frame), exposure_ns, 'mid')
        blurry.update({int(t): image_to_luminance(frame) for t in render_timestamps(t0, t1, N)})
    sharp_db = np.mean([psnr(truth[_stamp(m)], image_to_luminance(m)) for m in sharp])
    blurry_db = np.mean([psnr(truth[_stamp(m)], blurry[_stamp(m)]) for m in sharp])
    assert sharp_db > blurry_db, (
        f'sharp {sharp_db:.2f} dB vs blurry {blurry_db:.2f} dB ({_model()})'
    )

    summary = write_outputs(BAG, tmp_path, recorded)
    assert summary['frames_answered'] == len(frames)
    assert summary['psnr_sharp_db'] == pytest.approx(sharp_db, abs=1e-6)
    for name in ('sharp.mp4', 'contact_sheet.png', 'sharp.mcap'):
        assert (tmp_path / name).exists()

    # What the demo writes for a shipped model: the same sheet with an x2 panel under each row
    # (the sharp frame upsampled bicubically, the shipped x2 model's frame).
    import cv2

    plain = cv2.imread(str(tmp_path / 'contact_sheet.png'))
    with_panel = write_outputs(BAG, tmp_path / 'sr', recorded, sr_model='fast')
    assert with_panel['super_resolution_panel'] == 'x2 model next to bicubic'
    sheet = cv2.imread(str(tmp_path / 'sr' / 'contact_sheet.png'))
    rows = min(4, len(frames))
    assert sheet.shape[0] == plain.shape[0] + rows * (4 + 2 * 160 + 18)
