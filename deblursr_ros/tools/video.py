"""MP4 output of the sharp frames (OpenCV VideoWriter, 'mp4v' fourcc): the file a user opens to
judge a run."""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path

import cv2
import numpy as np
from numpy.typing import NDArray

from deblursr_ros.closing import Closing

__all__ = ['VideoWriter', 'to_bgr8', 'write_video']


def to_bgr8(frame: NDArray[np.generic]) -> NDArray[np.uint8]:
    """(H, W) float in [0, 1] (clipped), (H, W) uint8 or (H, W, 3) uint8 BGR -> (H, W, 3) uint8
    BGR."""
    array = np.asarray(frame)
    if array.dtype != np.uint8:
        array = (np.clip(array.astype(np.float32), 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8)
    if array.ndim == 2:
        return cv2.cvtColor(array, cv2.COLOR_GRAY2BGR)
    if array.ndim == 3 and array.shape[2] == 3:
        return np.ascontiguousarray(array)
    raise ValueError(
        f'expected a frame of shape (H, W) or (H, W, 3), got {array.shape}: '
        'pass one frame at a time'
    )


class VideoWriter(Closing):
    """Streams frames into an MP4 file; the size is fixed by the first frame.

    Use as a context manager so the file is finalized even when processing fails half-way.
    """

    def __init__(self, path: str | Path, fps: float) -> None:
        if not fps > 0:
            raise ValueError(f'video fps must be > 0, got {fps}: pass e.g. fps=30')
        self.path = Path(path)
        self.fps = float(fps)
        self.count = 0
        self._size: tuple[int, int] | None = None
        self._writer: cv2.VideoWriter | None = None

    def write(self, frame: NDArray[np.generic]) -> None:
        bgr = to_bgr8(frame)
        size = (bgr.shape[1], bgr.shape[0])
        if self._writer is None:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            fourcc = cv2.VideoWriter_fourcc(*'mp4v')
            self._writer = cv2.VideoWriter(str(self.path), fourcc, self.fps, size, True)
            if not self._writer.isOpened():
                raise OSError(
                    f'OpenCV could not open {self.path} for writing mp4v video: '
                    'check that the folder '
                    'is writable and that opencv-python-headless is installed'
                )
            self._size = size
        elif size != self._size:
            raise ValueError(
                f'video frame size {size} differs from the first frame {self._size}: '
                'resize frames to one size before writing'
            )
        self._writer.write(bgr)
        self.count += 1

    def close(self) -> None:
        if self._writer is not None:
            self._writer.release()
            self._writer = None


def write_video(path: str | Path, frames: Iterable[NDArray[np.generic]], fps: float) -> int:
    """Writes every frame to an MP4 file at `fps`; returns the number of frames written."""
    with VideoWriter(path, fps) as writer:
        for frame in frames:
            writer.write(frame)
        return writer.count
