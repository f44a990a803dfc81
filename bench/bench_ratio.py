"""Real-time costs as ratios to a ResNet-18 forward pass, measured interleaved in one process.

    tools/run.sh .venv/bin/python bench/bench_ratio.py                 # 2 threads and 1
    tools/run.sh .venv/bin/python bench/bench_ratio.py --rounds 9 --cases fast threshold

Milliseconds move with the machine and with whatever else runs on it; a ratio to a fixed
yardstick measured beside it moves far less. The yardstick: ResNet-18 (torchvision layout,
random weights, eval, batch 1, 224 x 224, plain torch; bench/resnet18.py). Each round runs, for
each torch thread count in turn, the yardstick and then every case once; a case's ratio is the
median over the rounds of (case / the yardstick of its round). numba's kernels and OpenCV's
filters get the same thread count. It also prints ResNet-18's own speed-up from one thread to
the most measured (``yardstick_thread_gain`` in the JSON): a 2-thread ratio reads against it.
The input: one simulated 260 x 346 exposure (the data set's sensor, c = 0.27; the same seed
every run) with 14 timestamps across it.

Cases and targets (ratios): ``fast`` (the shipped real-time model, 14 frames, estimating the
threshold from the frame as it does when none is given) <= 0.5, goal 0.3; ``fast_c`` (the same,
given the threshold: a calibrated sensor; the estimate is its own case); ``fast_stream`` (``fast``
as the node runs it on a stream: the estimate smoothed and made on every ``threshold_interval``-th
window, NodeParams' defaults; the mean over that many consecutive windows); ``default`` (the shipped
model) and ``default_c`` <= 3; ``default_bf16_c`` (``precision='bf16'``, given the threshold);
``edi`` (EDI with automatic c, 14 frames) <= 0.3; ``threshold`` (EDI's contrast-threshold
estimate alone) <= 0.1; ``thresholds`` (the models' ON/OFF estimate,
``threshold.estimate_thresholds``: included in ``fast`` and ``default``) <= 0.1. Prints a table,
writes bench/results/ratio.json.

``--designs`` adds candidate network designs, measured before anyone trains them: each a preset
with overrides as bench_model.py reads them ('fast:head_hidden=32,unet_widths=[12,24,48]'), random
weights (the cost does not depend on them), threshold-aware and given the threshold, the frame's
read noise estimated (as the shipped models run), against the ``fast_c`` target.

    tools/run.sh .venv/bin/python bench/bench_ratio.py --threads 1 --cases fast_c \
        --designs fast 'fast:head_hidden=32' --out bench/results/ratio_designs.json
"""

from __future__ import annotations

# isort: off
import deblursr_core  # noqa: F401 - before torch loads: the library's OpenMP policy (openmp.py)

# isort: on

import argparse
import json
import os
import statistics
import time
from collections.abc import Callable
from pathlib import Path

import cv2
import numpy as np
import torch
from common import machine_info
from resnet18 import ResNet18, resnet18_input

from deblursr_core.compiled import numba
from deblursr_core.data.generate import generate_sample
from deblursr_core.data.synth import SampleConfig
from deblursr_core.deblurrer import Deblurrer, prepare_inputs
from deblursr_core.edi import EDI
from deblursr_core.threshold import estimate_contrast_threshold, estimate_thresholds

CASES = (
    'fast',
    'fast_c',
    'fast_stream',
    'default',
    'default_c',
    'default_bf16_c',
    'edi',
    'threshold',
    'thresholds',
)
TARGETS = {
    'fast': 0.5,
    'fast_c': 0.5,
    'fast_stream': 0.5,
    'default': 3.0,
    'default_c': 3.0,
    'default_bf16_c': 3.0,
    'edi': 0.3,
    'threshold': 0.1,
    'thresholds': 0.1,
}
GOALS = {'fast': 0.3, 'fast_c': 0.3}
DEFAULT_CASES = (
    'fast',
    'fast_c',
    'fast_stream',
    'default',
    'default_c',
    'edi',
    'threshold',
    'thresholds',
)
THRESHOLD = 0.27  # the simulated sensor's, for the cases given it
HEIGHT, WIDTH, FRAMES = 260, 346, 14


def exposure(seed: int = 7, index: int = 1) -> dict:
    """The simulated 260 x 346 exposure every case deblurs (about 2 s to make)."""
    cfg = SampleConfig(height=HEIGHT, width=WIDTH, internal_rate=4)
    return generate_sample('test', index, seed, cfg)


def make_cases(sample: dict, names: list[str]) -> dict[str, Callable]:
    blurry, events = sample['blurry'], sample['events']
    window = tuple(int(t) for t in sample['exposure_ns'])
    stamps = np.linspace(*window, FRAMES).astype(np.int64)
    frame, inside, (t0, t1) = prepare_inputs(blurry, events, window)
    cases: dict[str, Callable] = {}
    for name in names:
        if name == 'fast_stream':
            cases[name] = _stream_case(blurry, events, window, stamps)
        elif name.startswith(('fast', 'default')):
            shipped, *options = name.split('_')
            model = Deblurrer.load(shipped, precision='bf16' if 'bf16' in options else 'fp32')
            model.warm_up()
            given = THRESHOLD if 'c' in options else None
            cases[name] = lambda m=model, c=given: m.deblur(
                blurry, events, window, stamps, contrast_threshold=c
            )
        elif name.startswith('design:'):
            cases[name] = _design_case(name.partition(':')[2], blurry, events, window, stamps)
        elif name == 'edi':
            cases[name] = lambda: EDI().deblur(blurry, events, window, stamps)
        elif name == 'threshold':
            cases[name] = lambda: estimate_contrast_threshold(frame, inside, t0, t1)
        elif name == 'thresholds':
            cases[name] = lambda: estimate_thresholds(frame, inside, t0, t1)
    return cases


def _design_case(spec: str, blurry, events, window, stamps) -> Callable:
    """A candidate design (bench_model.py's spec), random weights, given the threshold."""
    from bench_model import random_deblurrer

    torch.manual_seed(0)
    # as the shipped models run: threshold-aware, the frame's read noise estimated and filtered
    model = random_deblurrer(spec, {'threshold_reference': THRESHOLD}, frame_noise='auto')
    model.warm_up()
    given = THRESHOLD if model.takes_threshold else None
    return lambda: model.deblur(blurry, events, window, stamps, contrast_threshold=given)


def _stream_case(blurry, events, window, stamps) -> Callable:
    """``fast`` on consecutive windows of one stream with the node's threshold settings; one
    call deblurs ``threshold_interval`` windows (one estimate among them), ``run.windows`` says
    how many, and the time is per window."""
    from deblursr_ros.params import NodeParams

    params = NodeParams()
    model = Deblurrer.load(
        'fast',
        threshold_smoothing=params.threshold_smoothing,
        threshold_interval=params.threshold_interval,
    )
    model.warm_up()

    def run() -> None:
        for _ in range(params.threshold_interval):
            model.deblur(blurry, events, window, stamps)

    run.windows = params.threshold_interval
    return run


def yardstick_gain(rows: list[dict]) -> tuple[int, float] | None:
    """(threads, ResNet-18's speed-up there over one thread) for the most threads measured
    beside one; None without both."""
    ms = {row['threads']: row['ms_median'] for row in rows if row['case'] == 'resnet18'}
    if 1 not in ms or len(ms) < 2:
        return None
    most = max(ms)
    return most, ms[1] / ms[most]


def set_threads(threads: int) -> None:
    """torch's, numba's and OpenCV's threads (OpenCV's filters take one per core unless told)."""
    torch.set_num_threads(threads)
    if numba is not None:
        numba.set_num_threads(min(threads, numba.config.NUMBA_NUM_THREADS))
    cv2.setNumThreads(threads)


def measure(cases: dict[str, Callable], threads: list[int], rounds: int) -> list[dict]:
    net = ResNet18().eval()
    image = resnet18_input()

    def yardstick() -> None:
        with torch.inference_mode():
            net(image)

    times = {(n, name): [] for n in threads for name in ('resnet18', *cases)}
    for n in threads:  # warm-up: first calls compile and allocate
        set_threads(n)
        yardstick()
        for run in cases.values():
            run()
    for _ in range(rounds):
        for n in threads:
            set_threads(n)
            for name, run in (('resnet18', yardstick), *cases.items()):
                start = time.perf_counter()
                run()
                ms = (time.perf_counter() - start) * 1e3
                times[n, name].append(ms / getattr(run, 'windows', 1))
    rows = []
    for n in threads:
        base = times[n, 'resnet18']
        for name in ('resnet18', *cases):
            ms = times[n, name]
            ratio = statistics.median(m / b for m, b in zip(ms, base, strict=True))
            rows.append(
                {
                    'case': name,
                    'threads': n,
                    'ms_median': statistics.median(ms),
                    'ms_min': min(ms),
                    'ratio_median': ratio,
                    'target_ratio': TARGETS.get('fast_c' if name.startswith('design:') else name),
                    'goal_ratio': GOALS.get(name),
                }
            )
    return rows


def _check(row: dict) -> str:
    target = row['target_ratio']
    if target is None:
        return ''
    return 'ok' if row['ratio_median'] <= target else 'ABOVE'


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--cases', nargs='+', choices=CASES, default=list(DEFAULT_CASES))
    parser.add_argument(
        '--designs',
        nargs='*',
        default=[],
        help="candidate designs, e.g. 'fast:head_hidden=32' (random weights, given c)",
    )
    parser.add_argument('--threads', nargs='+', type=int, default=[2, 1])
    parser.add_argument('--rounds', type=int, default=5)
    parser.add_argument('--out', default=str(Path(__file__).parent / 'results' / 'ratio.json'))
    args = parser.parse_args(argv)
    load_before = os.getloadavg()[0]
    sample = exposure()
    cases = make_cases(sample, [*args.cases, *(f'design:{d}' for d in args.designs)])
    rows = measure(cases, args.threads, args.rounds)
    print(
        f'{HEIGHT}x{WIDTH}, {FRAMES} frames, {sample["events"].size:,} events; '
        f'{args.rounds} rounds; load average {load_before:.1f} before, '
        f'{os.getloadavg()[0]:.1f} after'
    )
    width = max([14, *(len(row['case']) for row in rows)])
    print(
        f'{"case":>{width}} {"threads":>7} {"ms":>8} {"min ms":>8} {"ratio":>7} {"target":>7} check'
    )
    for row in rows:
        target = f'<= {row["target_ratio"]:g}' if row['target_ratio'] else ''
        print(
            f'{row["case"]:>{width}} {row["threads"]:>7} {row["ms_median"]:>8.1f} '
            f'{row["ms_min"]:>8.1f} {row["ratio_median"]:>7.3f} {target:>7} {_check(row)}'
        )
    gain = yardstick_gain(rows)
    if gain is not None:
        # the VM's phase moves this between 1.3x and 1.9x: a 2-thread ratio reads against it
        print(f'ResNet-18 at {gain[0]} threads: {gain[1]:.2f}x its speed on one')
    result = {
        'machine': machine_info(torch=torch.__version__, load_average_before=load_before),
        'size': [HEIGHT, WIDTH],
        'frames': FRAMES,
        'events': int(sample['events'].size),
        'rounds': args.rounds,
        'rows': rows,
        'yardstick_thread_gain': None if gain is None else {'threads': gain[0], 'gain': gain[1]},
    }
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=2) + '\n')
    print(f'wrote {out}')


if __name__ == '__main__':
    main()
