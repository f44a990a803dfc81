"""What a lever of the CPU path gives: one deblur with it off and on, paired in one process.

    tools/run.sh .venv/bin/python bench/bench_split.py                 # fast, given c, 2 threads
    tools/run.sh .venv/bin/python bench/bench_split.py --estimate --rounds 30
    GOMP_SPINCOUNT=300000 tools/run.sh .venv/bin/python bench/bench_split.py   # libgomp's default spin
    tools/run.sh .venv/bin/python bench/bench_split.py --lever binned --threads 1

``--lever split`` (the default): the split compiled passes at several threads. "Off" is the code as it
runs on one thread: every compiled pass in one band (the renderer, the backbone input's pooling, the
sparse event input) and nothing beside the caller (the threshold estimate and the normalization target
in line); "on" is the shipped path. The process's libgomp spin count is the library's unless the
environment sets one (deblursr_core/openmp.py): with libgomp's default the split passes gain nothing.
``--lever binned``: the events going to the network binned by band (``Deblurrer.binned_events``) against
the written event tensor. Both sides run in this process, alternating, on the ratio bench's input
(bench_ratio.py), so the VM's phase moves both alike; the figure is the median of the per-round ratios
on / off, with its quartiles, and ResNet-18 is timed in every round too.
"""

from __future__ import annotations

# isort: off
import deblursr_core  # noqa: F401 - before torch loads: the library's OpenMP policy (openmp.py)

# isort: on

import argparse
import json
import statistics
import time
from pathlib import Path

import numpy as np
import torch
from bench_ratio import FRAMES, THRESHOLD, exposure, set_threads
from common import add_model_arguments, machine_info
from resnet18 import ResNet18, resnet18_input

from deblursr_core import compiled, render_cpu
from deblursr_core.deblurrer import Deblurrer
from deblursr_core.network import layout_cpu


def _one_band(rows: int, threads: int, least: int = 1) -> list[tuple[int, int]]:
    return [(0, rows)]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    add_model_arguments(parser, threads=2)
    parser.add_argument('--lever', choices=('split', 'binned'), default='split')
    parser.add_argument('--rounds', type=int, default=30)
    parser.add_argument('--out', type=Path, default=None, help='default: results/LEVER.json')
    args = parser.parse_args(argv)
    out = args.out or Path(__file__).parent / 'results' / f'{args.lever}.json'
    set_threads(args.threads)
    sample = exposure()
    window = tuple(int(t) for t in sample['exposure_ns'])
    stamps = np.linspace(*window, FRAMES).astype(np.int64)
    model = Deblurrer.load(args.model)
    model.warm_up()
    given = None if args.estimate else THRESHOLD
    shipped = (compiled.thread_bands, Deblurrer._beside)

    def deblur(lever: bool) -> float:
        if args.lever == 'binned':
            model.binned_events = lever
        else:
            bands, beside = shipped if lever else (_one_band, lambda self: False)
            render_cpu.thread_bands = layout_cpu.thread_bands = bands
            Deblurrer._beside = beside
        start = time.perf_counter()
        model.deblur(sample['blurry'], sample['events'], window, stamps, contrast_threshold=given)
        return time.perf_counter() - start

    net, image = ResNet18().eval(), resnet18_input()
    off, on, yard = [], [], []
    try:
        with torch.inference_mode():
            for _ in range(3):
                net(image)
                deblur(False)
                deblur(True)
            for k in range(args.rounds):
                start = time.perf_counter()
                net(image)
                yard.append(time.perf_counter() - start)
                for lever in (False, True) if k % 2 == 0 else (True, False):
                    (on if lever else off).append(deblur(lever))
    finally:
        render_cpu.thread_bands = layout_cpu.thread_bands = shipped[0]
        Deblurrer._beside = shipped[1]
        model.binned_events = True
    ratios = [b / a for a, b in zip(off, on, strict=True)]
    q1, _, q3 = statistics.quantiles(ratios, n=4)
    record = machine_info(
        lever=args.lever,
        model=args.model,
        estimate=args.estimate,
        threads=args.threads,
        rounds=args.rounds,
        off_ms=1e3 * statistics.median(off),
        on_ms=1e3 * statistics.median(on),
        resnet18_ms=1e3 * statistics.median(yard),
        on_over_off=statistics.median(ratios),
        on_over_off_quartiles=[q1, q3],
    )
    print(
        f'{args.model}, c {"estimated" if args.estimate else "given"}, {args.threads} threads, '
        f'{args.rounds} rounds: {args.lever} off {record["off_ms"]:.1f} ms, on {record["on_ms"]:.1f} '
        f'ms, on / off {record["on_over_off"]:.3f} (quartiles {q1:.3f}-{q3:.3f}); ResNet-18 '
        f'{record["resnet18_ms"]:.1f} ms'
    )
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(record, indent=2) + '\n')
    print(f'wrote {out}')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
