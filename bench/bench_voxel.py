"""Event-tensor (voxelization) throughput: ``deblursr_core.voxel`` as it is, and the proposed
faster version below (same bins, checked equal in the same run), per sensor size and events
per exposure. Prints a table, writes bench/results/voxel.json.

    tools/run.sh .venv/bin/python bench/bench_voxel.py [--events 100000 1000000] [--repeat 5]

Target (issue #6): at least 50 M events/s. Times are CPU seconds of this process (robust to the
other jobs of a shared machine), best of ``--repeat``; wall times are in the JSON.

Why the current code is slow and what ``voxelize_events_proposed`` changes:
- every event pays an int64 division (``offset * bins // duration``): the events are sorted by
  t, so each bin is a contiguous slice whose ends ``np.searchsorted`` finds from the exact
  integer bin edges ``ceil(b * duration / bins)``; no per-event bin arithmetic is left;
- ``np.bincount(..., minlength=2m*H*W)`` allocates and fills an int64 array of the whole tensor,
  then ``astype(float32)`` a second one (2 x 96 MB at 1280 x 720): ``np.add.at`` adds straight
  into a zeroed float32 tensor (pages that no event touches are never written);
- the flat index is built once per event in int64 (pixel + polarity plane); the bin offset is a
  view offset, not a per-event add.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch
from numpy.typing import NDArray

from deblursr_core.events import make_events, slice_window, validate_events
from deblursr_core.voxel import voxelize_events, voxelize_events_torch

ROOT = Path(__file__).resolve().parents[1]
SIZES = ((180, 240), (260, 346), (720, 1280))
T0, T1 = 0, 40_000_000  # a 40 ms exposure
BINS = 13
TARGET_MEV_S = 50.0


def voxelize_events_proposed(
    events: NDArray,
    t0_ns: int,
    t1_ns: int,
    height: int,
    width: int,
    bins: int = 13,
    mode: str = 'count',
    channels_last: bool = False,
) -> NDArray[np.float32]:
    """``deblursr_core.voxel.voxelize_events`` without per-event bin arithmetic (proposal).

    ``count``: bit-identical to the current function. ``bilinear``: the same weights, summed in
    float32 instead of float64 (differences at float32 rounding, see the JSON).
    """
    window = slice_window(events, t0_ns, t1_ns)
    validate_events(window, height, width)
    plane, channels = height * width, 2 * bins
    grid = np.zeros(channels * plane, dtype=np.float32)
    # flat index inside one bin's (2, H, W) block, or its (H, W, 2) slice of an (H, W, 2m) array
    index = window['y'].astype(np.intp)
    index *= width
    index += window['x']
    negative = window['p'] < 0
    if channels_last:
        index *= channels
        index += negative
    else:
        index += negative * np.intp(plane)
    bin_step = 2 if channels_last else 2 * plane  # where bin b starts in the flat tensor
    offset = window['t'] - np.int64(t0_ns)
    duration = t1_ns - t0_ns
    if mode == 'count':
        # bin b holds the offsets o with b * duration <= o * bins, i.e. o >= ceil(b * d / bins)
        edges = -(-np.arange(1, bins, dtype=np.int64) * duration // bins)
        cuts = np.concatenate([[0], np.searchsorted(offset, edges, side='left'), [offset.size]])
        for b in range(bins):
            part = index[cuts[b] : cuts[b + 1]]
            if part.size:
                np.add.at(grid[b * bin_step :], part, np.float32(1.0))
    else:
        position = offset.astype(np.float64) * (bins / float(duration)) - 0.5
        np.clip(position, 0.0, bins - 1.0, out=position)
        # position is non-decreasing, so floor(position) == k on one slice per k
        cuts = np.concatenate(
            [[0], np.searchsorted(position, np.arange(1, bins), side='left'), [offset.size]]
        )
        for k in range(bins):
            a, b = cuts[k], cuts[k + 1]
            if a == b:
                continue
            upper_weight = (position[a:b] - k).astype(np.float32)
            np.add.at(grid[k * bin_step :], index[a:b], np.float32(1.0) - upper_weight)
            np.add.at(grid[min(k + 1, bins - 1) * bin_step :], index[a:b], upper_weight)
    if channels_last:
        return grid.reshape(height, width, channels).transpose(2, 0, 1)
    return grid.reshape(channels, height, width)


def random_events(n: int, height: int, width: int, seed: int = 0) -> NDArray:
    rng = np.random.default_rng(seed)
    return make_events(
        np.sort(rng.integers(T0, T1 + 1, n)),
        rng.integers(0, width, n),
        rng.integers(0, height, n),
        rng.choice([-1, 1], n),
    )


def best_time(fn: Callable[[], object], repeat: int) -> tuple[float, float]:
    """(best wall seconds, best CPU seconds) over ``repeat`` runs after one warm-up."""
    fn()
    wall, cpu = float('inf'), float('inf')
    for _ in range(repeat):
        w0, c0 = time.perf_counter(), time.process_time()
        fn()
        wall = min(wall, time.perf_counter() - w0)
        cpu = min(cpu, time.process_time() - c0)
    return wall, cpu


def synced(fn: Callable[[], object], device: str) -> Callable[[], object]:
    """``fn`` followed by a CUDA synchronize when the device is a GPU."""
    if not device.startswith('cuda'):
        return fn
    return lambda: (fn(), torch.cuda.synchronize())


def cases(events: NDArray, h: int, w: int, device: str) -> dict[str, Callable[[], object]]:
    def np_current(mode: str, cl: bool = False) -> Callable[[], object]:
        return lambda: voxelize_events(events, T0, T1, h, w, BINS, mode, channels_last=cl)

    def np_proposed(mode: str, cl: bool = False) -> Callable[[], object]:
        return lambda: voxelize_events_proposed(events, T0, T1, h, w, BINS, mode, cl)

    return {
        'numpy count (current)': np_current('count'),
        'numpy count channels_last (current)': np_current('count', True),
        'numpy bilinear (current)': np_current('bilinear'),
        f'torch count {device} (current, node path)': synced(
            lambda: voxelize_events_torch(events, T0, T1, h, w, BINS, 'count', device), device
        ),
        f'torch count hwc {device} (current)': synced(
            lambda: voxelize_events_torch(
                events, T0, T1, h, w, BINS, 'count', device, layout='hwc'
            ),
            device,
        ),
        'numpy count (proposed)': np_proposed('count'),
        'numpy count channels_last (proposed)': np_proposed('count', True),
        'numpy bilinear (proposed)': np_proposed('bilinear'),
    }


def check_proposed(events: NDArray, h: int, w: int) -> dict[str, float]:
    """Max |proposed - current| per mode and layout (0 = identical)."""
    out = {}
    for mode in ('count', 'bilinear'):
        for cl in (False, True):
            ref = voxelize_events(events, T0, T1, h, w, BINS, mode, channels_last=cl)
            new = voxelize_events_proposed(events, T0, T1, h, w, BINS, mode, cl)
            key = f'{mode}{" channels_last" if cl else ""}'
            out[key] = float(np.abs(ref - new).max())
    return out


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--events', type=int, nargs='+', default=[100_000, 1_000_000])
    parser.add_argument('--repeat', type=int, default=5, help='best of this many runs')
    parser.add_argument('--threads', type=int, default=2, help='torch CPU threads')
    parser.add_argument('--device', default='cpu', help='device of the torch voxelizer')
    parser.add_argument('--out', type=Path, default=ROOT / 'bench' / 'results' / 'voxel.json')
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)
    rows, checks = [], []
    print(f'{"size":>9} {"events":>10} {"case":<38} {"cpu ms":>8} {"Mev/s":>6} {"target":>6}')
    for h, w in SIZES:
        for n in args.events:
            events = random_events(n, h, w)
            checks.append(dict(height=h, width=w, events=n, **check_proposed(events, h, w)))
            for label, fn in cases(events, h, w, args.device).items():
                wall, cpu = best_time(fn, args.repeat)
                rate = n / max(cpu, 1e-9) / 1e6
                rows.append(
                    dict(
                        height=h,
                        width=w,
                        events=n,
                        case=label,
                        seconds=wall,
                        cpu_seconds=cpu,
                        cpu_mev_per_s=rate,
                        wall_mev_per_s=n / wall / 1e6,
                        target_mev_per_s=TARGET_MEV_S,
                    )
                )
                print(
                    f'{h:>4}x{w:<4} {n:>10,} {label:<38} {cpu * 1e3:>8.1f} {rate:>6.1f} '
                    f'{TARGET_MEV_S:>6.0f}',
                    flush=True,
                )
    for c in checks:
        print(
            f'proposed vs current {c["height"]}x{c["width"]} {c["events"]:,} events: max |diff| '
            + ', '.join(
                f'{k} {v:.1e}' for k, v in c.items() if k not in ('height', 'width', 'events')
            )
        )
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(
        json.dumps(
            dict(
                machine=dict(
                    cpu_count=os.cpu_count(),
                    python=platform.python_version(),
                    numpy=np.__version__,
                    torch=torch.__version__,
                    torch_threads=args.threads,
                    torch_device=args.device,
                    load_average_1min=os.getloadavg()[0],
                ),
                bins=BINS,
                exposure_ns=T1 - T0,
                repeat=args.repeat,
                rows=rows,
                proposed_vs_current_max_abs_diff=checks,
            ),
            indent=2,
        )
        + '\n'
    )
    print(f'wrote {args.out}')


if __name__ == '__main__':
    main()
