"""Contrast-threshold calibration on a real recording with frames and events (DAVIS APS + DVS).

Between two consecutive APS frames a pixel's log intensity changes by ``dL``; in the ideal sensor
model its signed event count ``n`` in the same interval satisfies ``|n| C <= |dL| < (|n| + 1) C``
(the reference level sits anywhere below the next crossing). With the residual uniform in [0, C),
``|dL| ~ (|n| + 1/2) C``, so ``C = median(|dL| / (|n| + 1/2))`` over the pixels that fired is a
robust, unbiased estimate (the plain ``|dL| / |n|`` overestimates C by up to 1/(2|n|)). The
frames' exposure midpoints bound the interval.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from deblursr_core.errors import InputError

__all__ = ['ThresholdEstimate', 'estimate_contrast_threshold', 'read_aedat4_frames_events']


@dataclass(frozen=True)
class ThresholdEstimate:
    contrast: float  # median |dL| / (|n| + 1/2) over the used pixels (log units)
    n_pixels: int  # pixels that entered the median
    quartiles: tuple[float, float]  # 25th and 75th percentile of the per-pixel ratios


def estimate_contrast_threshold(
    frames: NDArray[np.floating],
    frame_t_ns: NDArray[np.integer],
    events: NDArray[np.void],
    eps: float = 0.01,
    min_count: int = 2,
    min_log_change: float = 0.1,
) -> ThresholdEstimate:
    """``frames`` (F, H, W) in [0, 1] at mid-exposure times ``frame_t_ns``; ``events`` EVENT-like
    (t, x, y, p).

    Pixels count when their signed event count has at least ``min_count`` events, its sign agrees
    with the sign of ``dL`` and ``|dL| >= min_log_change`` (below that the APS noise dominates).
    """
    frames = np.asarray(frames, dtype=np.float64)
    if frames.ndim != 3 or len(frames) < 2 or len(frame_t_ns) != len(frames):
        raise InputError(
            f'expected >= 2 frames (F, H, W) with F times, '
            f'got {frames.shape} and {len(frame_t_ns)} times'
        )
    _, height, width = frames.shape
    log_frames = np.log(frames + eps)
    t = events['t'].astype(np.int64)
    ratios = []
    for k in range(len(frames) - 1):
        sel = (t > frame_t_ns[k]) & (t <= frame_t_ns[k + 1])
        ev = events[sel]
        count = np.zeros(height * width, dtype=np.int64)
        np.add.at(count, ev['y'].astype(np.int64) * width + ev['x'], ev['p'].astype(np.int64))
        d_log = (log_frames[k + 1] - log_frames[k]).ravel()
        use = (
            (np.abs(count) >= min_count)
            & (np.sign(count) == np.sign(d_log))
            & (np.abs(d_log) >= min_log_change)
        )
        ratios.append(np.abs(d_log[use]) / (np.abs(count[use]) + 0.5))
    r = np.concatenate(ratios)
    if len(r) == 0:
        raise InputError(
            'no pixel fired enough events between frames: lower min_count or min_log_change'
        )
    q25, q50, q75 = np.percentile(r, [25, 50, 75])
    return ThresholdEstimate(float(q50), len(r), (float(q25), float(q75)))


def read_aedat4_frames_events(
    path: str | Path,
) -> tuple[NDArray[np.float64], NDArray[np.int64], NDArray[np.void]]:
    """Frames (F, H, W) in [0, 1], their mid-exposure times (ns) and the events (EVENT_DTYPE) of
    an AEDAT4 recording (deblursr_core.data.aedat.read_aedat), as estimate_contrast_threshold
    takes them."""
    from deblursr_core.data.aedat import read_aedat

    recording = read_aedat(path)
    if not recording.frames:
        raise InputError(f'{path} has no APS frames: the calibration needs frames and events')
    frames = np.stack([f.pixels for f in recording.frames]).astype(np.float64)
    full_scale = 255.0 if recording.frames[0].pixels.dtype == np.uint8 else 65535.0
    mid_ns = np.array([f.mid_exposure_ns for f in recording.frames], dtype=np.int64)
    return frames / full_scale, mid_ns, recording.events
