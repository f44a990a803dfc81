"""Contrast-threshold calibration on a real recording with frames and events (DAVIS APS + DVS).

Between two consecutive APS frames a pixel's log intensity changes by ``dL``; in the ideal sensor
model
its signed event count ``n`` in the same interval satisfies ``|n| C <= |dL| < (|n| + 1) C`` (the
reference
level sits anywhere below the next crossing). With the residual uniform in [0, C), ``|dL| ~ (|n| +
1/2) C``, so
``C = median(|dL| / (|n| + 1/2))`` over the pixels that fired is a robust, unbiased estimate (the
plain
``|dL| / |n|`` overestimates C by up to 1/(2|n|)). The frames' exposure midpoints bound the
interval.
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
    with
    the sign of ``dL`` and ``|dL| >= min_log_change`` (below that the APS noise dominates).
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
    """Frames (F, H, W) in [0, 1], their mid-exposure times (ns) and the events (t ns, x, y, p
    +-1)."""
    import aedat

    from deblursr_core.events import EVENT_DTYPE

    frames, frame_t, chunks = [], [], []
    for packet in aedat.Decoder(str(path)):
        if 'frame' in packet:
            f = packet['frame']
            frames.append(np.asarray(f['pixels'], dtype=np.float64) / 255.0)
            frame_t.append(
                (int(f['exposure_begin_t']) + int(f['exposure_end_t'])) * 500
            )  # us/2 -> ns
        elif 'events' in packet:
            raw = packet['events']
            ev = np.empty(len(raw), dtype=EVENT_DTYPE)
            ev['t'] = raw['t'].astype(np.int64) * 1000
            ev['x'], ev['y'] = raw['x'], raw['y']
            ev['p'] = np.where(raw['on'], 1, -1)
            chunks.append(ev)
    events = np.concatenate(chunks) if chunks else np.zeros(0, dtype=EVENT_DTYPE)
    events = events[np.argsort(events['t'], kind='stable')]
    return np.stack(frames), np.asarray(frame_t, dtype=np.int64), events
