"""Samples from real recordings: a stream of sharp frames (with timestamps) and events becomes
exposures
the way the paper builds HQF: blocks of ``n_frames`` consecutive frames, the blurry frame their
mean, the
frames the ground truth, the events of the block's span."""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import numpy as np
from numpy.typing import NDArray

from deblursr_core.errors import InputError
from deblursr_core.events import slice_window, validate_events

__all__ = ['samples_from_stream']


def samples_from_stream(
    frames: NDArray[np.floating],
    frame_t_ns: NDArray[np.integer],
    events: NDArray,
    n_frames: int = 14,
    stride: int | None = None,
    source: str = 'real',
) -> Iterator[dict[str, Any]]:
    """Yield samples in the shard layout from frames (F, H, W) in [0, 1] at ``frame_t_ns`` (F,).

    Block k holds frames [k*stride, k*stride + n_frames). Its exposure spans half a frame interval
    beyond the first and the last frame, so the frames sit at the centres of n equal sub-intervals
    as in
    the synthetic protocol (tau never reaches +-1). ``stride`` defaults to ``n_frames`` (disjoint
    blocks).
    """
    frames = np.asarray(frames, dtype=np.float32)
    frame_t_ns = np.asarray(frame_t_ns, dtype=np.int64)
    if frames.ndim != 3 or len(frames) != len(frame_t_ns):
        raise InputError(
            f'expected frames (F, H, W) with F timestamps, '
            f'got {frames.shape} and {frame_t_ns.shape}'
        )
    if np.any(np.diff(frame_t_ns) <= 0):
        raise InputError('frame timestamps must increase strictly: sort the frames by time first')
    if len(frames) < n_frames:
        raise InputError(f'{len(frames)} frames are fewer than one block of n_frames={n_frames}')
    validate_events(events, frames.shape[1], frames.shape[2])
    stride = n_frames if stride is None else stride
    for k, start in enumerate(range(0, len(frames) - n_frames + 1, stride)):
        block = frames[start : start + n_frames]
        t = frame_t_ns[start : start + n_frames]
        half = int((t[-1] - t[0]) // (2 * (n_frames - 1)))
        t0, t1 = int(t[0]) - half, int(t[-1]) + half
        yield {
            'blurry': _u8(block.mean(0)),
            'sharp': _u8(block),
            'gt_t_ns': t.copy(),
            'exposure_ns': np.array([t0, t1], dtype=np.int64),
            'events': np.ascontiguousarray(slice_window(events, t0, t1)),
            'source': source,
            'seed': np.int64(k),
        }


def _u8(frames: NDArray[np.float32]) -> NDArray[np.uint8]:
    return np.clip(np.rint(frames * 255.0), 0, 255).astype(np.uint8)
