"""Events of one camera resampled into the pixel grid of another: the spatial half of a hybrid
rig (an events-only sensor beside a frame camera). Plain numpy, no ROS.

``event_to_frame_homography`` H (3x3, row-major) maps an event pixel ``(x, y, 1)`` to frame pixel
coordinates. The events are resampled to the frame grid by nearest neighbour, pulled from the
frame side: each frame pixel takes the events of the event pixel nearest to where its centre
falls under H^-1. So every frame pixel sees the brightness changes at its own place at the rate
of one event pixel: a frame camera of higher resolution gets each event on every frame pixel it
covers, one of lower resolution the events of one event pixel per frame pixel (the contrast
threshold per event is unchanged; the events of the other event pixels are not used). The
identity (the default) means co-located pixels, as on a DAVIS: nothing is resampled.

Calibration: H is exact for a scene plane (a checkerboard seen by both cameras, then
``cv2.findHomography(event_points, frame_points)``), for distant scenes, and for rigs that share
the optics (a beam splitter); side by side cameras see parallax off that plane.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

__all__ = [
    'IDENTITY',
    'EventToFrameMap',
    'HomographyError',
    'MappedEvents',
    'check_homography',
]

IDENTITY: tuple[float, ...] = (1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0)


class HomographyError(ValueError):
    """A homography that is not 9 finite numbers of an invertible 3x3 matrix."""


def check_homography(values: Sequence[float]) -> NDArray[np.float64]:
    """The 3x3 matrix of 9 row-major numbers, or HomographyError naming what is wrong."""
    values = list(values)
    if len(values) != 9 or not all(math.isfinite(float(v)) for v in values):
        raise HomographyError(
            f'expected 9 finite numbers (a row-major 3x3 matrix), got {values!r}'
        )
    matrix = np.array(values, np.float64).reshape(3, 3)
    scale = float(np.abs(matrix).max())
    if scale == 0 or abs(np.linalg.det(matrix / scale)) < 1e-12:
        raise HomographyError(
            f'the matrix {values!r} is singular: a homography must be invertible (identity '
            '[1, 0, 0, 0, 1, 0, 0, 0, 1] for co-located pixels)'
        )
    return matrix


@dataclass(frozen=True)
class MappedEvents:
    """Events in the frame grid, and what did not make it there."""

    events: NDArray  # EVENT_DTYPE, time-sorted, x < frame width, y < frame height
    n_outside: int  # events whose pixel maps outside the frame
    n_unsampled: int  # events inside the frame of event pixels no frame pixel samples


class _Table:
    """For one (frame size, sensor size): which frame pixels sample each event pixel (CSR)."""

    def __init__(
        self,
        inverse: NDArray,
        forward: NDArray,
        frame: tuple[int, int],
        sensor: tuple[int, int] | None,
    ) -> None:
        height, width = frame
        v, u = np.mgrid[0:height, 0:width]
        points = inverse @ np.stack([u.ravel(), v.ravel(), np.ones(u.size)]).astype(np.float64)
        with np.errstate(divide='ignore', invalid='ignore'):
            x = np.rint(points[0] / points[2])
            y = np.rint(points[1] / points[2])
        valid = (points[2] > 0) & np.isfinite(x) & np.isfinite(y) & (x >= 0) & (y >= 0)
        if sensor is not None:
            valid &= (x < sensor[1]) & (y < sensor[0])
            self.sensor = sensor
        else:  # unknown sensor size: as far as any frame pixel reaches
            reach_x = int(x[valid].max()) + 1 if valid.any() else 1
            reach_y = int(y[valid].max()) + 1 if valid.any() else 1
            self.sensor = (reach_y, reach_x)
        source = (y[valid] * self.sensor[1] + x[valid]).astype(np.int64)
        target = np.flatnonzero(valid)
        order = np.argsort(source, kind='stable')
        self.targets = target[order]
        self.counts = np.bincount(source, minlength=self.sensor[0] * self.sensor[1])
        self.starts = np.cumsum(self.counts) - self.counts
        self.frame = frame
        self.forward = forward


class EventToFrameMap:
    """Resamples events into the frame grid of ``event_to_frame_homography`` (see the module)."""

    def __init__(self, homography: Sequence[float] = IDENTITY) -> None:
        self.matrix = check_homography(homography)
        self.is_identity = bool(np.array_equal(self.matrix, np.eye(3)))
        self._inverse = np.linalg.inv(self.matrix)
        self._tables: dict[tuple[tuple[int, int], tuple[int, int] | None], _Table] = {}

    def map(
        self,
        events: NDArray,
        frame_shape: tuple[int, int],
        sensor_shape: tuple[int, int] | None = None,
    ) -> MappedEvents:
        """``events`` (EVENT_DTYPE, sorted) into the grid of a ``frame_shape`` (H, W) frame;
        ``sensor_shape`` (H, W) of the event camera where known."""
        if self.is_identity:
            return self._identity(events, frame_shape)
        table = self._table(tuple(frame_shape), sensor_shape)
        width_e = table.sensor[1]
        x = events['x'].astype(np.int64)
        y = events['y'].astype(np.int64)
        inside_sensor = (x < width_e) & (y < table.sensor[0])
        source = np.where(inside_sensor, y * width_e + x, 0)
        counts = np.where(inside_sensor, table.counts[source], 0)
        total = int(counts.sum())
        out = np.repeat(events, counts)
        if total:
            first = np.repeat(table.starts[source], counts)
            ends = np.cumsum(counts)
            within = np.arange(total, dtype=np.int64) - np.repeat(ends - counts, counts)
            target = table.targets[first + within]
            out['x'] = target % frame_shape[1]
            out['y'] = target // frame_shape[1]
        unused = counts == 0
        n_outside = self._count_outside(x[unused], y[unused], frame_shape)
        return MappedEvents(out, n_outside, int(unused.sum()) - n_outside)

    def _identity(self, events: NDArray, frame_shape: tuple[int, int]) -> MappedEvents:
        height, width = frame_shape
        if events.size == 0 or (events['x'].max() < width and events['y'].max() < height):
            return MappedEvents(events, 0, 0)
        inside = (events['x'] < width) & (events['y'] < height)
        return MappedEvents(events[inside], int(events.size - inside.sum()), 0)

    def _count_outside(self, x: NDArray, y: NDArray, frame_shape: tuple[int, int]) -> int:
        if x.size == 0:
            return 0
        points = self.matrix @ np.stack([x, y, np.ones(x.size)]).astype(np.float64)
        with np.errstate(divide='ignore', invalid='ignore'):
            u = points[0] / points[2]
            v = points[1] / points[2]
        height, width = frame_shape
        inside = (
            (points[2] > 0) & (u >= -0.5) & (u < width - 0.5) & (v >= -0.5) & (v < height - 0.5)
        )
        return int(x.size - np.count_nonzero(inside))

    def _table(self, frame: tuple[int, int], sensor: tuple[int, int] | None) -> _Table:
        key = (frame, None if sensor is None else tuple(sensor))
        table = self._tables.get(key)
        if table is None:
            if len(self._tables) > 8:  # frame sizes change rarely: a small cache is enough
                self._tables.clear()
            table = _Table(self._inverse, self.matrix, frame, key[1])
            self._tables[key] = table
        return table
