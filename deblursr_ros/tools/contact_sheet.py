"""The contact sheet: one PNG that shows, per input frame, the blurry frame, its events, the sharp
frames the model rendered, and the ground truth where the recording has it. Every tile is labelled.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
from numpy.typing import NDArray

from deblursr_ros.tools.video import to_bgr8

__all__ = ['SheetRow', 'make_contact_sheet', 'pick_evenly', 'render_events', 'write_contact_sheet']

_LABEL_HEIGHT = 18
_GAP = 4
_BACKGROUND = 40  # dark grey between tiles
_ON_BGR = (40, 40, 230)  # red: brightness increased
_OFF_BGR = (230, 110, 30)  # blue: brightness decreased


@dataclass(frozen=True)
class SheetRow:
    """One input frame. Images are (H, W) float in [0, 1]; `sharp` and `ground_truth` are (N, H',
    W')."""

    title: str
    blurry: NDArray[np.floating]
    event_image: NDArray[np.uint8]
    sharp: NDArray[np.floating]
    ground_truth: NDArray[np.floating] | None = None
    # (label, image) pairs shown beneath the row at twice the tile height: e.g. one sharp frame
    # upsampled bicubically next to a super-resolution model's frame at the same time
    zoomed: tuple[tuple[str, NDArray[np.floating]], ...] = ()


def render_events(events: NDArray[np.void], height: int, width: int) -> NDArray[np.uint8]:
    """(H, W, 3) BGR image of an event slice on white: red where the net polarity is ON, blue where
    OFF.

    Net polarity per pixel (ON count minus OFF count) decides the colour; pixels with no events or
    a net of zero stay white. Events outside the sensor are ignored.
    """
    image = np.full((height, width, 3), 255, np.uint8)
    if len(events) == 0:
        return image
    x = events['x'].astype(np.int64)
    y = events['y'].astype(np.int64)
    inside = (x < width) & (y < height)
    net = np.zeros(height * width, np.int64)
    np.add.at(net, y[inside] * width + x[inside], np.where(events['p'][inside] > 0, 1, -1))
    net = net.reshape(height, width)
    image[net > 0] = _ON_BGR
    image[net < 0] = _OFF_BGR
    return image


def pick_evenly(count: int, most: int) -> list[int]:
    """Indices of at most `most` items spread evenly over `count`, first and last included."""
    if count <= most:
        return list(range(count))
    if most == 1:
        return [count // 2]
    return sorted({round(i * (count - 1) / (most - 1)) for i in range(most)})


def _tile(image: NDArray[np.generic], label: str, tile_height: int) -> NDArray[np.uint8]:
    bgr = to_bgr8(image)
    width = max(1, round(bgr.shape[1] * tile_height / bgr.shape[0]))
    # Nearest-neighbour keeps the pixels a viewer judges sharpness by; area averaging when
    # shrinking.
    shrink = tile_height < bgr.shape[0]
    interpolation = cv2.INTER_AREA if shrink else cv2.INTER_NEAREST
    bgr = cv2.resize(bgr, (width, tile_height), interpolation=interpolation)
    strip = np.full((_LABEL_HEIGHT, width, 3), _BACKGROUND, np.uint8)
    cv2.putText(
        strip,
        label,
        (3, _LABEL_HEIGHT - 5),
        cv2.FONT_HERSHEY_SIMPLEX,
        0.42,
        (255, 255, 255),
        1,
        cv2.LINE_AA,
    )
    return np.vstack([strip, bgr])


def _hstack(tiles: Sequence[NDArray[np.uint8]], width: int) -> NDArray[np.uint8]:
    height = tiles[0].shape[0]
    line = np.full((height, width, 3), _BACKGROUND, np.uint8)
    x = 0
    for tile in tiles:
        line[:, x : x + tile.shape[1]] = tile
        x += tile.shape[1] + _GAP
    return line


def make_contact_sheet(
    rows: Sequence[SheetRow], tile_height: int = 160, max_sharp: int = 5
) -> NDArray[np.uint8]:
    """(H, W, 3) uint8 BGR sheet. Per row: input, events, up to `max_sharp` sharp frames spread
    over the exposure, beneath them the ground truth at the same indices where the row has it, and
    the row's `zoomed` tiles at twice the height.
    """
    if not rows:
        raise ValueError(
            'a contact sheet needs at least one row: the run produced no sharp frames'
        )
    lines: list[list[NDArray[np.uint8]]] = []
    for row in rows:
        picks = pick_evenly(len(row.sharp), max_sharp)
        top = [
            _tile(row.blurry, f'{row.title} input', tile_height),
            _tile(row.event_image, 'events', tile_height),
        ]
        top += [_tile(row.sharp[i], f'sharp {i + 1}/{len(row.sharp)}', tile_height) for i in picks]
        lines.append(top)
        if row.ground_truth is not None and len(row.ground_truth) > 0:
            gt_picks = [
                min(
                    round(i * (len(row.ground_truth) - 1) / max(1, len(row.sharp) - 1)),
                    len(row.ground_truth) - 1,
                )
                for i in picks
            ]
            blank = np.full_like(top[0], _BACKGROUND)
            bottom = [blank, np.full_like(top[1], _BACKGROUND)]
            bottom += [
                _tile(row.ground_truth[j], f'truth {j + 1}/{len(row.ground_truth)}', tile_height)
                for j in gt_picks
            ]
            lines.append(bottom)
        if row.zoomed:
            lines.append([_tile(image, label, 2 * tile_height) for label, image in row.zoomed])
    width = max(sum(t.shape[1] for t in line) + _GAP * (len(line) - 1) for line in lines)
    stacked = []
    for line in lines:
        stacked.append(_hstack(line, width))
        stacked.append(np.full((_GAP, width, 3), _BACKGROUND, np.uint8))
    return np.vstack(stacked[:-1])


def write_contact_sheet(path: str | Path, rows: Sequence[SheetRow], **options: int) -> Path:
    """Writes the sheet of `rows` as PNG; returns the path."""
    sheet = make_contact_sheet(rows, **options)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(path), sheet):
        raise OSError(
            f'OpenCV could not write the contact sheet to {path}: check the folder is writable'
        )
    return path
