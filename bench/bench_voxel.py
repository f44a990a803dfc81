"""Event-tensor (voxelization) throughput of ``deblursr_core.voxel`` as it is, per sensor size and
events per exposure. Prints a table, writes bench/results/voxel.json.

    tools/run.sh .venv/bin/python bench/bench_voxel.py [--events 100000 1000000] [--repeat 5]
    tools/run.sh .venv/bin/python bench/bench_voxel.py --device cuda   # + the torch scatter there

Target: at least 50 M events/s. CPU cases are timed in CPU seconds of this process
(robust to the other jobs of a shared machine), best of ``--repeat``; wall times are in the JSON.
Cases on another ``--device`` are timed in wall seconds (with a synchronize), as their work is not
this process's CPU time, and are checked against the numpy tensor in the same run.

Cases: ``voxelize_events`` compiled (numba, the default) and numpy (the reference), in count, count
channels_last and bilinear; ``Voxelizer``, the reused tensor cleared
where the last window wrote (count, and channels_last = what ``Deblurrer.deblur`` uses on the CPU);
and the floor: allocating a fresh tensor and writing every page of it, with no events. The
``Voxelizer bilinear channels_last Nthr`` case is what ``Deblurrer.deblur`` runs with ``--threads``
torch threads: the banded pass on that many threads, timed in wall seconds (its CPU time is the
one-thread case's or more). The calls of
a case cycle through 3 sets of random events (seeds 0-2): with one set, a reused tensor would find
the cells it clears and fills still in the cache, which a camera's next window does not give it
(at 1280 x 720 with 100 k events: 1.1 ms against 3.0 ms measured). The compiled cases take the
banded pass for dense windows (``voxel._banded``); ``--one-pass`` runs them as before it, so the two
can be compared in one quiet run each.
"""

from __future__ import annotations

# isort: off
import deblursr_core  # noqa: F401 - before torch loads: the library's OpenMP policy (openmp.py)

# isort: on

import argparse
import itertools
import json
import os
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch
from common import machine_info
from numpy.typing import NDArray

from deblursr_core import voxel, voxel_cpu
from deblursr_core.events import make_events
from deblursr_core.voxel import VOXEL_MODES, Voxelizer, voxelize_events, voxelize_events_torch

__all__ = ['main']

ROOT = Path(__file__).resolve().parents[1]
SIZES = ((180, 240), (260, 346), (720, 1280))
T0, T1 = 0, 40_000_000  # a 40 ms exposure
BINS = 13
TARGET_MEV_S = 50.0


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


def cases(
    event_sets: list[NDArray], h: int, w: int, device: str, threads: int
) -> dict[str, tuple[str, Callable[[], object]]]:
    """label -> (clock, call); clock 'cpu' (process time) or 'wall' (work on another device, or
    on ``threads`` CPU threads). Each call takes the next of ``event_sets``."""

    def rotation() -> Callable[[], NDArray]:
        sets = itertools.cycle(event_sets)
        return lambda: next(sets)

    def np_case(
        mode: str, channels_last: bool = False, compiled: bool = False
    ) -> tuple[str, Callable[[], object]]:
        events = rotation()

        def call() -> object:
            return voxelize_events(events(), T0, T1, h, w, BINS, mode, channels_last, compiled)

        return 'cpu', call

    def reused_case(
        mode: str, channels_last: bool = False, threads: int = 1
    ) -> tuple[str, Callable[[], object]]:
        vox = Voxelizer(h, w, BINS, mode, channels_last, threads)
        events = rotation()
        return 'cpu' if threads == 1 else 'wall', lambda: vox(events(), T0, T1)

    def torch_case(mode: str, dev: str, layout: str) -> tuple[str, Callable[[], object]]:
        events = rotation()

        def call() -> object:
            return voxelize_events_torch(events(), T0, T1, h, w, BINS, mode, dev, layout)

        return 'wall', synced(call, dev)

    out = {
        # the floor at this size: a fresh tensor with every page written, no events
        'tensor floor (np.ones, no events)': (
            'cpu',
            lambda: np.ones(2 * BINS * h * w, np.float32),
        ),
    }
    if voxel_cpu.AVAILABLE:
        out['compiled count'] = np_case('count', compiled=True)
        out['compiled count channels_last'] = np_case('count', True, compiled=True)
        out['compiled bilinear'] = np_case('bilinear', compiled=True)
        out['Voxelizer count (reused tensor)'] = reused_case('count')
        out['Voxelizer count channels_last'] = reused_case('count', True)
        # what Deblurrer.deblur does on the CPU for the shipped models (bilinear voxels)
        out['Voxelizer bilinear channels_last'] = reused_case('bilinear', True)
        if threads > 1:  # as Deblurrer.deblur runs it with torch's threads (the banded pass's)
            label = f'Voxelizer bilinear channels_last {threads}thr'
            out[label] = reused_case('bilinear', True, threads)
    out |= {
        'numpy count': np_case('count'),
        'numpy count channels_last': np_case('count', True),
        'numpy bilinear': np_case('bilinear'),
    }
    if device != 'cpu':
        out[f'torch count {device} chw'] = torch_case('count', device, 'chw')
        out[f'torch count {device} hwc'] = torch_case('count', device, 'hwc')
        out[f'torch bilinear {device} chw (deblur)'] = torch_case('bilinear', device, 'chw')
    return out


def check_device(events: NDArray, h: int, w: int, device: str) -> dict[str, float]:
    """Max |torch on ``device`` - numpy| per mode (count: 0 expected; bilinear: float32 rounding)."""
    out = {}
    for mode in VOXEL_MODES:
        ref = voxelize_events(events, T0, T1, h, w, BINS, mode)
        got = voxelize_events_torch(events, T0, T1, h, w, BINS, mode, device).cpu().numpy()
        out[mode] = float(np.abs(ref - got).max())
    return out


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--events', type=int, nargs='+', default=[100_000, 1_000_000])
    parser.add_argument('--repeat', type=int, default=5, help='best of this many runs')
    parser.add_argument(
        '--threads',
        type=int,
        default=2,
        help="torch CPU threads, and the banded pass's in the Voxelizer case that names them",
    )
    parser.add_argument(
        '--device', default='cpu', help='also time the torch scatter on this device'
    )
    parser.add_argument(
        '--one-pass',
        action='store_true',
        help='never the banded pass: the compiled cases as before it (for a paired comparison)',
    )
    parser.add_argument(
        '--sizes', nargs='+', default=None, help='HxW sizes, e.g. 720x1280 (default: all three)'
    )
    parser.add_argument('--out', type=Path, default=ROOT / 'bench' / 'results' / 'voxel.json')
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)
    if args.one_pass:
        voxel._banded = lambda *_: False
    sizes = [tuple(int(v) for v in s.split('x')) for s in args.sizes] if args.sizes else SIZES
    rows, checks = [], []
    load_before = os.getloadavg()[0]
    print(f'{"size":>9} {"events":>10} {"case":<38} {"ms":>8} {"clock":<5} {"Mev/s":>6} target')
    for h, w in sizes:
        for n in args.events:
            event_sets = [random_events(n, h, w, seed) for seed in range(3)]
            events = event_sets[0]
            if args.device != 'cpu':
                checks.append(
                    dict(height=h, width=w, events=n, **check_device(events, h, w, args.device))
                )
            cases_here = cases(event_sets, h, w, args.device, args.threads)
            for label, (clock, fn) in cases_here.items():
                wall, cpu = best_time(fn, args.repeat)
                seconds = cpu if clock == 'cpu' else wall
                rate = n / max(seconds, 1e-9) / 1e6
                rows.append(
                    dict(
                        height=h,
                        width=w,
                        events=n,
                        case=label,
                        clock=clock,
                        seconds=wall,
                        cpu_seconds=cpu,
                        mev_per_s=rate,
                        cpu_mev_per_s=n / max(cpu, 1e-9) / 1e6,
                        wall_mev_per_s=n / wall / 1e6,
                        target_mev_per_s=None
                        if label.startswith('tensor floor')
                        else TARGET_MEV_S,
                    )
                )
                target = '' if label.startswith('tensor floor') else f'{TARGET_MEV_S:.0f}'
                print(
                    f'{h:>4}x{w:<4} {n:>10,} {label:<38} {seconds * 1e3:>8.2f} {clock:<5} '
                    f'{rate:>6.1f} {target:>6}',
                    flush=True,
                )
    for c in checks:
        print(
            f'torch {args.device} vs numpy {c["height"]}x{c["width"]} {c["events"]:,} events: '
            f'max |diff| count {c["count"]:.1e}, bilinear {c["bilinear"]:.1e}'
        )
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(
        json.dumps(
            dict(
                machine=machine_info(
                    torch=torch.__version__,
                    torch_threads=args.threads,
                    torch_device=args.device,
                    load_average_1min_before=load_before,
                    banded_pass=not args.one_pass,
                ),
                bins=BINS,
                exposure_ns=T1 - T0,
                repeat=args.repeat,
                rows=rows,
                device_vs_numpy_max_abs_diff=checks,
            ),
            indent=2,
        )
        + '\n'
    )
    print(f'wrote {args.out}')


if __name__ == '__main__':
    main()
