"""The files a user judges a run by: the MP4 video and the PNG contact sheet."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from deblursr_core.events import EVENT_DTYPE
from deblursr_ros.tools.contact_sheet import (
    SheetRow,
    make_contact_sheet,
    pick_evenly,
    render_events,
    write_contact_sheet,
)
from deblursr_ros.tools.video import VideoWriter, to_bgr8, write_video


def _events(rows: list[tuple[int, int, int, int]]) -> np.ndarray:
    return np.array(rows, dtype=EVENT_DTYPE)


def _read_video(path: Path) -> tuple[list[np.ndarray], float]:
    capture = cv2.VideoCapture(str(path))
    frames = []
    while True:
        ok, frame = capture.read()
        if not ok:
            break
        frames.append(frame)
    fps = capture.get(cv2.CAP_PROP_FPS)
    capture.release()
    return frames, fps


def test_video_keeps_every_frame_its_size_rate_and_brightness(tmp_path: Path) -> None:
    levels = [0.1, 0.5, 0.9]
    frames = [np.full((48, 64), level, np.float32) for level in levels]
    assert write_video(tmp_path / 'v.mp4', frames, fps=12) == 3
    read, fps = _read_video(tmp_path / 'v.mp4')
    assert len(read) == 3
    assert fps == pytest.approx(12)
    assert read[0].shape == (48, 64, 3)
    # mp4v is lossy, but a flat frame keeps its level within a few grey values.
    for frame, level in zip(read, levels, strict=True):
        assert abs(frame.mean() - level * 255) < 6


def test_video_refuses_a_frame_of_another_size(tmp_path: Path) -> None:
    with VideoWriter(tmp_path / 'v.mp4', fps=10) as writer:
        writer.write(np.zeros((16, 16), np.float32))
        with pytest.raises(
            ValueError, match=r'frame size \(8, 16\) differs from the first frame \(16, 16\)'
        ):
            writer.write(np.zeros((16, 8), np.float32))


def test_video_refuses_a_rate_that_is_not_positive(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match='video fps must be > 0, got 0'):
        VideoWriter(tmp_path / 'v.mp4', fps=0)


def test_float_frames_are_clipped_and_rounded_to_8_bit_grey() -> None:
    bgr = to_bgr8(np.array([[-1.0, 0.5, 2.0]], np.float32))
    assert bgr.shape == (1, 3, 3)
    assert bgr[0, :, 0].tolist() == [0, 128, 255]
    assert (bgr[..., 0] == bgr[..., 2]).all()


def test_event_image_colours_pixels_by_net_polarity() -> None:
    events = _events(
        [
            (0, 1, 0, 1),
            (1, 1, 0, 1),
            (2, 1, 0, -1),  # net ON at (x=1, y=0)
            (3, 2, 1, -1),  # OFF at (2, 1)
            (4, 0, 1, 1),
            (5, 0, 1, -1),  # net zero at (0, 1)
            (6, 9, 9, 1),
        ]
    )  # outside a 3x2 sensor: ignored
    image = render_events(events, height=2, width=3)
    assert tuple(image[0, 1]) == (40, 40, 230)
    assert tuple(image[1, 2]) == (230, 110, 30)
    assert tuple(image[1, 0]) == (255, 255, 255)
    assert tuple(image[0, 0]) == (255, 255, 255)


def test_pick_evenly_keeps_the_first_and_last_frame() -> None:
    assert pick_evenly(14, 5) == [0, 3, 6, 10, 13]
    assert pick_evenly(3, 5) == [0, 1, 2]
    assert pick_evenly(7, 1) == [3]


def test_contact_sheet_has_a_ground_truth_line_only_where_the_row_has_truth(
    tmp_path: Path,
) -> None:
    h, w = 20, 30
    blurry = np.full((h, w), 0.5, np.float32)
    sharp = np.stack([np.full((2 * h, 2 * w), i / 6, np.float32) for i in range(7)])  # scale 2
    truth = np.ones((14, h, w), np.float32)
    events = render_events(_events([(0, 3, 4, 1)]), h, w)
    with_truth = make_contact_sheet([SheetRow('f0', blurry, events, sharp, truth)], tile_height=40)
    without = make_contact_sheet([SheetRow('f0', blurry, events, sharp)], tile_height=40)
    line = 40 + 18  # tile plus label strip
    assert without.shape[0] == line
    assert with_truth.shape[0] == 2 * line + 4
    # 2 + 5 tiles of width 60 at tile height 40 (aspect 3:2), 4 px apart.
    assert without.shape[1] == 7 * 60 + 6 * 4
    # The last sharp tile is the brightest frame (1.0): white under its label.
    assert without[18:, -60:].min() == 255
    # The truth line shows all-white frames under the sharp ones.
    assert with_truth[line + 4 + 18 :, 2 * 64 :].min() >= 40
    assert (with_truth[line + 4 + 18 :, 2 * 64 :] == 255).mean() > 0.9
    path = write_contact_sheet(
        tmp_path / 'sheet.png', [SheetRow('f0', blurry, events, sharp, truth)]
    )
    assert cv2.imread(str(path)).shape[2] == 3


def test_contact_sheet_without_rows_says_no_frames_were_produced() -> None:
    with pytest.raises(ValueError, match='the run produced no sharp frames'):
        make_contact_sheet([])


def test_contact_sheet_shows_a_row_s_zoomed_tiles_beneath_it_at_twice_the_height() -> None:
    h, w = 20, 30
    blurry = np.full((h, w), 0.5, np.float32)
    sharp = np.stack([np.full((h, w), i / 2, np.float32) for i in range(3)])
    events = render_events(_events([(0, 3, 4, 1)]), h, w)
    zoomed = (('x2 bicubic', np.zeros((2 * h, 2 * w))), ('x2 model', np.ones((2 * h, 2 * w))))
    plain = make_contact_sheet([SheetRow('f0', blurry, events, sharp)], tile_height=40)
    sheet = make_contact_sheet(
        [SheetRow('f0', blurry, events, sharp, zoomed=zoomed)], tile_height=40
    )
    line = 40 + 18
    assert sheet.shape[0] == plain.shape[0] + 4 + 80 + 18
    # the two zoomed tiles, 120 px wide at 80 px high: black, then white
    assert sheet[line + 4 + 18 :, :120].max() == 0
    assert sheet[line + 4 + 18 :, 124:244].min() == 255
