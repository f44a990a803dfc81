"""How time and memory grow with the work: N rendered frames, image size, events per window.

Every point runs in a fresh child process. Memory: the peak resident size during the first call
(VmHWM, reset just before it) minus the resident size before it. Time: the median of
``--repeat`` calls after that first one. The model is the ``fast`` preset
(``ModelConfig.preset('fast')``) with RANDOM weights: timing and memory do not depend on them.
Prints a table, writes bench/results/scaling.json and the plot docs/scaling.png.

    tools/run.sh .venv/bin/python bench/bench_scaling.py            # every point (a few minutes)
    tools/run.sh .venv/bin/python bench/bench_scaling.py --quick    # fewer points, no 10 M

Sweeps (the others held at 260 x 346, N = 14, 200 k events in a 40 ms exposure):
- N: 14 .. 480 frames rendered from one prediction (``model.render``), and the network alone;
- size: 180 x 240 .. 1280 x 720: network (backbone + head), render of 14 frames, and the event
  tensor;
- events per window: 100 k .. 10 M: the event tensor (``voxelize_events``, count), the mono and
  libcaer_cmp decoders, and the whole ``Deblurrer.deblur`` call (14 frames).
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import time
from pathlib import Path

from common import machine_info

ROOT = Path(__file__).resolve().parents[1]
T0, T1 = 0, 40_000_000
# glibc: large blocks straight from / back to the OS, so that the resident size shows what a
# call allocates (with its default adaptive thresholds, freed blocks are reused unseen)
_MALLOC_ENV = dict(MALLOC_MMAP_THRESHOLD_='131072', MALLOC_TRIM_THRESHOLD_='131072')
BASE = dict(height=260, width=346, frames=14, events=200_000)
FRAMES = (14, 30, 60, 120, 240, 480)
SIZES = ((180, 240), (260, 346), (480, 640), (720, 1280))
EVENTS = (100_000, 300_000, 1_000_000, 3_000_000, 10_000_000)


def _rss_bytes() -> int:
    with open('/proc/self/statm') as f:
        return int(f.read().split()[1]) * os.sysconf('SC_PAGE_SIZE')


def _reset_peak() -> bool:
    """Reset this process's peak resident size (Linux >= 4.0: clear_refs 5)."""
    try:
        with open('/proc/self/clear_refs', 'w') as f:
            f.write('5')
        return True
    except OSError:
        return False


def _peak_bytes() -> int:
    """Peak resident size since the last reset (VmHWM), else since the start (ru_maxrss)."""
    try:
        with open('/proc/self/status') as f:
            for line in f:
                if line.startswith('VmHWM:'):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024  # Linux: kB


def _measure(fn, repeat: int) -> tuple[float, float]:
    """(median ms, peak extra MB of the first call)."""
    import gc

    gc.collect()
    _reset_peak()
    rss0 = _rss_bytes()
    fn()  # warm-up; also the memory peak
    peak_mb = max(0, _peak_bytes() - rss0) / 2**20
    times = []
    for _ in range(repeat):
        start = time.perf_counter()
        fn()
        times.append((time.perf_counter() - start) * 1e3)
    return statistics.median(times), peak_mb


def _events(n: int, h: int, w: int, seed: int = 0):
    import numpy as np

    from deblursr_core.events import EVENT_DTYPE

    rng = np.random.default_rng(seed)
    ev = np.empty(n, EVENT_DTYPE)  # built field by field: make_events' copies would set the peak
    ev['t'] = np.sort(rng.integers(T0, T1 + 1, n))
    ev['x'] = rng.integers(0, w, n)
    ev['y'] = rng.integers(0, h, n)
    ev['p'] = rng.choice(np.array([-1, 1], np.int8), n)
    return ev


def _model(device: str):
    import torch

    from deblursr_core.deblurrer import Deblurrer
    from deblursr_core.network import DeblurSRNet, ModelConfig

    torch.manual_seed(0)
    cfg = ModelConfig.preset('fast')
    net = DeblurSRNet(cfg)
    with torch.no_grad():
        net.head.out.weight.normal_(0.0, 0.05)
    return Deblurrer.from_model(net, cfg, device=device), cfg


def worker(point: dict) -> dict:
    """Run one measurement point (in a child process)."""
    import numpy as np
    import torch

    torch.set_num_threads(point['threads'])
    kind, h, w, repeat = point['kind'], point['height'], point['width'], point['repeat']
    device = torch.device(point['device'])
    n_events, frames = point['events'], point['frames']
    if kind in ('network', 'render', 'deblur'):
        deblurrer, cfg = _model(point['device'])
        model = deblurrer.model
        events = _events(n_events, h, w)
        blurry = np.random.default_rng(1).random((h, w), dtype=np.float32)
        with torch.inference_mode():
            if kind == 'deblur':
                ts = np.linspace(T0, T1, frames).astype(np.int64)
                ms, mb = _measure(lambda: deblurrer.deblur(blurry, events, (T0, T1), ts), repeat)
            else:
                from deblursr_core.voxel import voxelize_events_torch

                voxel = voxelize_events_torch(events, T0, T1, h, w, cfg.bins, cfg.voxel_mode)
                memory = torch.channels_last if device.type == 'cpu' else torch.contiguous_format
                voxel_t = voxel[None].to(device).contiguous(memory_format=memory)
                blurry_t = torch.from_numpy(blurry)[None, None].to(device)
                sync = torch.cuda.synchronize if device.type == 'cuda' else (lambda: None)
                if kind == 'network':

                    def run():
                        model.predict(blurry_t, voxel_t)
                        sync()

                else:
                    rep = model.predict(blurry_t, voxel_t)
                    tau = torch.linspace(-1, 1, frames, device=device)

                    def run():
                        model.render(rep, tau)
                        sync()

                ms, mb = _measure(run, repeat)
    elif kind == 'voxel':
        from deblursr_core.voxel import voxelize_events

        events = _events(n_events, h, w)
        ms, mb = _measure(lambda: voxelize_events(events, T0, T1, h, w, 13), repeat)
    elif kind in ('decode mono', 'decode libcaer_cmp'):
        from types import SimpleNamespace

        from deblursr_ros import EventDecoder
        from deblursr_ros.decoders.encode import encode_libcaer_cmp, encode_mono

        events = _events(n_events, h, w)
        events['t'] -= events['t'] % 1000  # libcaer_cmp carries whole microseconds
        encoding = kind.split()[1]
        data = (encode_mono if encoding == 'mono' else encode_libcaer_cmp)(events, 0)
        del events
        msg = SimpleNamespace(
            encoding=encoding, events=data, time_base=0, width=w, height=h, is_bigendian=False
        )
        ms, mb = _measure(lambda: EventDecoder().decode(msg), repeat)
    else:
        raise SystemExit(f'unknown kind {kind!r}')
    return dict(point, ms=ms, peak_mb=mb)


def points(args) -> list[dict]:
    frames = FRAMES[:4] if args.quick else FRAMES
    sizes = SIZES if not args.quick else SIZES[:3]
    events = EVENTS[:3] if args.quick else EVENTS
    common = dict(threads=args.threads, device=args.device)
    out = []

    def add(sweep: str, kind: str, **changes) -> None:
        repeat = 1 if changes.get('events', 0) >= 3_000_000 else args.repeat
        out.append(dict(BASE, **common, sweep=sweep, kind=kind, **changes, repeat=repeat))

    add('frames', 'network', frames=0)
    for n in frames:
        add('frames', 'render', frames=n)
    for h, w in sizes:
        for kind in ('network', 'render', 'voxel'):
            add('size', kind, height=h, width=w)
    for n in events:
        for kind in ('voxel', 'decode mono', 'decode libcaer_cmp', 'deblur'):
            add('events', kind, events=n)
    return out


def plot(rows: list[dict], path: Path) -> None:
    import matplotlib

    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    from matplotlib.ticker import NullFormatter

    fig, axes = plt.subplots(2, 3, figsize=(14, 7.5))
    sweeps = (
        ('frames', 'frames', 'N (sharp frames rendered)', ('render',)),
        ('size', 'pixels', 'image size (H x W)', ('network', 'render', 'voxel')),
        (
            'events',
            'events',
            'events per window',
            ('voxel', 'decode mono', 'decode libcaer_cmp', 'deblur'),
        ),
    )
    for col, (sweep, x_key, label, kinds) in enumerate(sweeps):
        for kind in kinds:
            sel = [r for r in rows if r['sweep'] == sweep and r['kind'] == kind]
            xs = [r['height'] * r['width'] if x_key == 'pixels' else r[x_key] for r in sel]
            axes[0, col].plot(xs, [r['ms'] for r in sel], 'o-', label=kind)
            axes[1, col].plot(xs, [r['peak_mb'] for r in sel], 'o-', label=kind)
        sel = [r for r in rows if r['sweep'] == sweep and r['kind'] in kinds]
        ticks = sorted({r['height'] * r['width'] if x_key == 'pixels' else r[x_key] for r in sel})
        names = {r['height'] * r['width']: f'{r["height"]}x{r["width"]}' for r in sel}
        for row, unit in ((0, 'ms per call (median)'), (1, 'peak extra memory, MB')):
            ax = axes[row, col]
            ax.set_xscale('log')
            ax.set_yscale('log')
            ax.set_xticks(ticks)
            ax.set_xticklabels(
                [names[t] if x_key == 'pixels' else f'{t:,}' for t in ticks],
                rotation=30,
                fontsize=8,
            )
            ax.xaxis.set_minor_formatter(NullFormatter())
            ax.set_xlabel(label)
            ax.set_ylabel(unit)
            ax.grid(True, which='both', alpha=0.3)
            ax.legend(fontsize=8)
    first = rows[0]
    fig.suptitle(
        f'DeblurSR scaling, fast preset (random weights), {first["device"]}, '
        f'{first["threads"]} torch threads, {os.cpu_count()} cores; '
        'others held at 260x346, N=14, 200k events'
    )
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=90)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--quick', action='store_true', help='fewer points, at most 1 M events')
    parser.add_argument('--device', default='cpu', help="'cpu' or 'cuda'")
    # 1 by default: on this shared 2-core machine 2 torch threads are several times slower (each
    # parallel region waits for a core that another job holds; see docs/PERFORMANCE.md)
    parser.add_argument('--threads', type=int, default=1, help='torch CPU threads')
    parser.add_argument('--repeat', type=int, default=3, help='median of this many calls')
    parser.add_argument('--out', type=Path, default=ROOT / 'bench' / 'results' / 'scaling.json')
    parser.add_argument('--plot', type=Path, default=ROOT / 'docs' / 'scaling.png')
    parser.add_argument('--plot-only', action='store_true', help='redraw the plot from --out')
    parser.add_argument('--worker', help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.worker:
        print(json.dumps(worker(json.loads(args.worker))))
        return
    if args.plot_only:
        plot(json.loads(args.out.read_text())['rows'], args.plot)
        print(f'wrote {args.plot}')
        return
    rows = []
    print(
        f'{"sweep":<7} {"kind":<19} {"size":>9} {"N":>4} {"events":>11} {"ms":>9} {"peak MB":>8}'
    )
    for point in points(args):
        done = subprocess.run(
            [sys.executable, __file__, '--worker', json.dumps(point)],
            capture_output=True,
            text=True,
            env=dict(os.environ, OMP_NUM_THREADS=str(args.threads), **_MALLOC_ENV),
        )
        if done.returncode != 0:
            print(f'point {point} failed:\n{done.stderr[-2000:]}', file=sys.stderr)
            continue
        row = json.loads(done.stdout.strip().splitlines()[-1])
        rows.append(row)
        print(
            f'{row["sweep"]:<7} {row["kind"]:<19} {row["height"]:>4}x{row["width"]:<4} '
            f'{row["frames"]:>4} {row["events"]:>11,} {row["ms"]:>9.1f} {row["peak_mb"]:>8.1f}',
            flush=True,
        )
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(
        json.dumps(
            dict(
                machine=machine_info(),
                model='fast preset, random weights',
                device=args.device,
                threads=args.threads,
                held=BASE,
                rows=rows,
            ),
            indent=2,
        )
        + '\n'
    )
    print(f'wrote {args.out}')
    if rows:
        plot(rows, args.plot)
        print(f'wrote {args.plot}')


if __name__ == '__main__':
    main()
