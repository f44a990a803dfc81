"""Reader for HQF-style HDF5 recordings (Stoffregen et al. 2020; the layout of their h5
conversions):

    events/ts (float seconds or int), events/xs, events/ys, events/ps (0/1 or -1/+1)
    images/<name> (H, W) uint8 frames, each with attribute 'timestamp' (same unit as events/ts)
    root attribute 'sensor_resolution' (H, W), optional

Converted with the paper's HQF protocol (blocks of 14 frames, blurry = their mean) into shards that
``deblursr train`` and ``deblursr evaluate`` read like the synthetic ones.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from deblursr_core.data.real import samples_from_stream
from deblursr_core.data.shards import write_meta, write_shard
from deblursr_core.data.sources import rgb_to_luma
from deblursr_core.errors import InputError
from deblursr_core.events import make_events

__all__ = ['convert_hqf', 'read_hqf']


def _to_ns(values: NDArray, unit: str) -> NDArray[np.int64]:
    if unit == 'auto':
        # Float times are seconds; integer times are microseconds (the h5 tools' two layouts).
        unit = 's' if np.asarray(values).dtype.kind == 'f' else 'us'
    factor = {'s': 1e9, 'us': 1e3, 'ns': 1.0}.get(unit)
    if factor is None:
        raise InputError(f"time unit must be 'auto', 's', 'us' or 'ns', got {unit!r}")
    return np.rint(np.asarray(values, dtype=np.float64) * factor).astype(np.int64)


def read_hqf(
    path: str | Path, time_unit: str = 'auto'
) -> tuple[NDArray[np.float32], NDArray[np.int64], NDArray]:
    """Frames (F, H, W) in [0, 1], their times (ns) and the events (EVENT_DTYPE) of one HQF h5
    file."""
    import h5py

    path = Path(path)
    if not path.is_file():
        raise InputError(f'no HQF file at {path}')
    with h5py.File(path, 'r') as f:
        for key in ('events/ts', 'events/xs', 'events/ys', 'events/ps', 'images'):
            if key not in f:
                raise InputError(
                    f'{path} has no {key!r}: expected the HQF h5 layout '
                    '(events/ts, xs, ys, ps; images/)'
                )
        ts = f['events/ts'][()]
        unit = time_unit
        if unit == 'auto' and ts.dtype.kind != 'f':
            unit = 'us'
        events = make_events(
            _to_ns(ts, unit), f['events/xs'][()], f['events/ys'][()], f['events/ps'][()]
        )
        names = sorted(f['images'].keys())
        frames, times = [], []
        for name in names:
            ds = f['images'][name]
            if 'timestamp' not in ds.attrs:
                raise InputError(f'{path}: images/{name} has no timestamp attribute')
            image = np.asarray(ds[()], dtype=np.float32)
            if image.ndim == 3:
                image = rgb_to_luma(image)
            frames.append(
                image / (255.0 if ds.dtype == np.uint8 else max(float(image.max()), 1.0))
            )
            times.append(ds.attrs['timestamp'])
    frame_t = _to_ns(np.asarray(times), unit)
    order = np.argsort(frame_t, kind='stable')
    return np.stack(frames)[order], frame_t[order], events


def convert_hqf(
    paths: list[str | Path], out_dir: str | Path, n_frames: int = 14, shard_size: int = 64
) -> Path:
    """Blocks of ``n_frames`` of every file in ``paths`` -> shards in ``out_dir`` (one split)."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    samples, shard, total = [], 0, 0
    for path in paths:
        frames, frame_t, events = read_hqf(path)
        for sample in samples_from_stream(
            frames, frame_t, events, n_frames, source=Path(path).stem
        ):
            samples.append(sample)
            if len(samples) == shard_size:
                write_shard(out / f'shard_{shard:05d}.npz', samples)
                shard, total, samples = shard + 1, total + len(samples), []
    if samples:
        write_shard(out / f'shard_{shard:05d}.npz', samples)
        total += len(samples)
    if total == 0:
        raise InputError(f'no block of {n_frames} frames in {[str(p) for p in paths]}')
    h, w = frames.shape[1:]
    write_meta(
        out,
        {
            'split': 'real',
            'n_samples': total,
            'sources': [{'name': str(p)} for p in paths],
            'sample_config': {
                'height': int(h),
                'width': int(w),
                'n_frames': n_frames,
                'protocol': 'HQF blocks',
            },
        },
    )
    return out
