"""Where a deblur's time goes: each stage of a shipped model's ``Deblurrer.deblur`` timed per call.

    tools/run.sh .venv/bin/python bench/bench_stages.py                       # fast, given c
    tools/run.sh .venv/bin/python bench/bench_stages.py --model fast --estimate  # c estimated
    tools/run.sh .venv/bin/python bench/bench_stages.py --model default          # stages_default.json

The ratio bench's input (one simulated 260 x 346 exposure, 89 k events, 14 timestamps; c = 0.27
given unless ``--estimate``), one torch, numba and OpenCV thread by default. Each stage is a
module-level function or method wrapped with a timer for the run (the wrapping costs about a microsecond a
call); a stage called inside another is counted in both (the head includes its sparse event
input, the threshold estimate its kernels). Prints a table and writes bench/results/stages.json
(stages_estimate.json with --estimate, stages_MODEL.json for another model: ``default_out``).
"""

from __future__ import annotations

# isort: off
import deblursr_core  # noqa: F401 - before torch loads: the library's OpenMP policy (openmp.py)

# isort: on

import argparse
import collections
import json
import statistics
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
from bench_ratio import FRAMES, exposure, set_threads
from common import add_model_arguments, machine_info

import deblursr_core.deblurrer as deblurrer_module
from deblursr_core import threshold as threshold_module
from deblursr_core import threshold_cpu, voxel
from deblursr_core.network import head, layout_cpu, subpixel, unet

# (label, owner, attribute): where each stage's function lives when deblur calls it
STAGES = [
    ('event tensor (Voxelizer)', voxel.Voxelizer, '__call__'),
    ('events binned by band of rows (bin_events)', deblurrer_module, 'bin_events'),
    ('threshold scaling of the event tensor', deblurrer_module, 'scale_event_tensor'),
    ('ON/OFF threshold estimate', deblurrer_module, 'estimate_thresholds'),
    ('  the events as contiguous arrays (event_fields)', threshold_module, 'event_fields'),
    ('  pass 1 over the events (pixel_pass)', threshold_cpu, 'pixel_pass'),
    ("  the moving box's tables (box_tables)", threshold_cpu, 'box_tables'),
    ('  pass 2 over the events (reference_stack)', threshold_cpu, 'reference_stack'),
    ('  gradient images (gradients_at)', threshold_cpu, 'gradients_at'),
    ('  level sums and their logs (log_level_sums)', threshold_cpu, 'log_level_sums'),
    ('  basis values (basis_values)', threshold_cpu, 'basis_values'),
    ('  basis images (basis_stack)', threshold_cpu, 'basis_stack'),
    ('  energy evaluations (energy)', threshold_cpu, 'energy'),
    ('frame read-noise estimate', deblurrer_module, 'estimate_frame_noise'),
    ('frame read-noise filter', deblurrer_module, 'denoise_frame'),
    (
        'backbone input (+ event cells)',
        layout_cpu,
        'pooled_input_and_cells',
    ),
    ('UNet backbone', unet.UNet, 'forward'),
    ('sub-pixel head (with its sparse event input)', subpixel.SubpixelHead, 'forward'),
    ('per-pixel head', head.PixelHead, 'forward'),
    ('  sparse event input', layout_cpu, 'sparse_log1p_product'),
    ('fused renderer', deblurrer_module.render_cpu, 'render_cells'),
    # one thread: the per-pixel head's chunks rendered as it hands them over
    ('per-pixel head by chunks, their rendering included', head.PixelHead, 'forward_chunks'),
    ("  the chunks' rendering (render_planes)", deblurrer_module.render_cpu, 'render_planes'),
]


def _wrap(owner: object, name: str, label: str, times: dict[str, list[float]]) -> Callable:
    original = getattr(owner, name)

    def timed(*args, **kwargs):
        start = time.perf_counter()
        try:
            return original(*args, **kwargs)
        finally:
            times[label].append(time.perf_counter() - start)

    setattr(owner, name, timed)
    return lambda: setattr(owner, name, original)


def default_out(model: str, estimate: bool) -> Path:
    """Where a run writes unless told: one file per model and threshold mode, as
    docs/PERFORMANCE.md cites them."""
    name = 'stages' + ('' if model == 'fast' else f'_{Path(model).stem}')
    return Path('bench/results') / (name + ('_estimate' if estimate else '') + '.json')


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    add_model_arguments(parser, threads=1)
    parser.add_argument('--calls', type=int, default=30)
    parser.add_argument(
        '--out',
        default=None,
        help='JSON (default: bench/results/stages.json for fast given c, stages_estimate.json '
        'with --estimate, stages_MODEL.json for another model)',
    )
    args = parser.parse_args()
    set_threads(args.threads)
    sample = exposure()
    window = tuple(int(t) for t in sample['exposure_ns'])
    stamps = np.linspace(*window, FRAMES).astype(np.int64)
    c = None if args.estimate else 0.27
    model = deblurrer_module.Deblurrer.load(args.model)
    model.warm_up()

    def call() -> None:
        model.deblur(sample['blurry'], sample['events'], window, stamps, contrast_threshold=c)

    for _ in range(3):
        call()
    times: dict[str, list[float]] = collections.defaultdict(list)
    undo = [_wrap(owner, name, label, times) for label, owner, name in STAGES]
    totals = []
    try:
        for _ in range(args.calls):
            start = time.perf_counter()
            call()
            totals.append(time.perf_counter() - start)
    finally:
        for restore in reversed(undo):
            restore()
    rows = [{'stage': 'the whole deblur', 'ms': statistics.median(totals) * 1e3, 'calls': 1.0}]
    for label, _, _ in STAGES:
        if times[label]:
            per_call = len(times[label]) / args.calls
            rows.append({
                'stage': label,
                'ms': statistics.median(times[label]) * 1e3 * per_call,
                'calls': per_call,
            })  # fmt: skip
    print(f'{args.model}, 260x346, {FRAMES} frames, {args.threads} thread(s), '
          f"c {'estimated' if args.estimate else 'given'}; median of {args.calls} calls")  # fmt: skip
    print(f'{"stage":<48} {"ms":>7}')
    for row in rows:
        print(f'{row["stage"]:<48} {row["ms"]:7.2f}')
    out = Path(args.out) if args.out else default_out(args.model, args.estimate)
    out.parent.mkdir(parents=True, exist_ok=True)
    record = machine_info(model=args.model, estimate=args.estimate, threads=args.threads)
    out.write_text(json.dumps({**record, 'rows': rows}, indent=2) + '\n')
    print(f'wrote {out}')


if __name__ == '__main__':
    main()
