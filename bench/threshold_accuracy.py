"""How close the automatic contrast threshold comes to the truth, and what its error costs a model.

    deblursr evaluate --grid --grid-images train --grid-seed 11 --grid-samples 6 \
        --grid-sizes 180x240 260x346 --grid-dir data/grid_val --out runs/grid_val.md
    tools/run.sh .venv/bin/python bench/threshold_accuracy.py --grid-dir data/grid_val --model fast

The first command makes a validation grid: the robustness grid's conditions simulated from the
training photographs with another seed, so settings are chosen without looking at the held-out
grid. For every condition split under ``--grid-dir`` this prints, per estimate, the rms of
log(estimate / truth) (the truth: the geometric mean of ON and OFF, against one c; ON and OFF
separately against a pair), and with ``--model`` the model's PSNR given each estimate and given
the true thresholds. Estimates: EDI's (one c, its energy's sigma 0.7), one c with the sensor
sigma (1.2), and the models' pair (``threshold.estimate_thresholds``). Writes
bench/results/threshold_accuracy.json.
"""

from __future__ import annotations

# isort: off
import deblursr_core  # noqa: F401 - before torch loads: the library's OpenMP policy (openmp.py)

# isort: on

import argparse
import json
from pathlib import Path

import numpy as np
import torch
from common import machine_info

from deblursr_core import threshold
from deblursr_core.deblurrer import Deblurrer, prepare_inputs
from deblursr_core.evaluate import load_samples
from deblursr_core.metrics import frame_metrics


def _estimates(frame, window, t0, t1) -> dict[str, tuple[float, float]]:
    edi = threshold.estimate_contrast_threshold(frame, window, t0, t1)
    sensor = threshold.estimate_contrast_threshold(
        frame, window, t0, t1, smoothing=threshold.SENSOR_SMOOTHING
    )
    return {
        "EDI's (one c, sigma 0.7)": (edi, edi),
        'one c, sigma 1.2': (sensor, sensor),
        'ON and OFF (the models)': threshold.estimate_thresholds(frame, window, t0, t1),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--grid-dir', required=True, help='a grid made by evaluate --grid')
    parser.add_argument('--model', default=None, help="also score a model ('fast', a path)")
    parser.add_argument('--out', default='bench/results/threshold_accuracy.json')
    args = parser.parse_args()
    torch.set_num_threads(1)
    model = Deblurrer.load(args.model) if args.model else None
    rows = []
    for split in sorted(p for p in Path(args.grid_dir).iterdir() if (p / 'meta.json').exists()):
        errors: dict[str, list[float]] = {}
        psnr: dict[str, list[float]] = {}
        for sample in load_samples(split):
            on, off = (float(v) for v in sample['contrast'])
            frame, window, (t0, t1) = prepare_inputs(
                sample['blurry'], sample['events'], tuple(int(v) for v in sample['exposure_ns'])
            )
            estimates = _estimates(frame, window, t0, t1)
            for name, (e_on, e_off) in estimates.items():
                if e_on == e_off:
                    error = [np.log(e_on / np.sqrt(on * off))]
                else:
                    error = [np.log(e_on / on), np.log(e_off / off)]
                errors.setdefault(name, []).extend(error)
            if model is None:
                continue
            ts = sample['gt_t_ns']
            for name, pair in [*estimates.items(), ('the true thresholds', (on, off))]:
                frames = model.deblur(frame, window, (t0, t1), ts, contrast_threshold=pair)
                psnr.setdefault(name, []).append(
                    float(frame_metrics(sample['sharp'], frames)['psnr'].mean())
                )
        row = {
            'condition': split.name,
            'rms_log_error': {k: float(np.sqrt(np.mean(np.square(v)))) for k, v in errors.items()},
            'psnr': {k: float(np.mean(v)) for k, v in psnr.items()},
        }
        rows.append(row)
        cells = ', '.join(f'{k} {v:.3f}' for k, v in row['rms_log_error'].items())
        scores = ', '.join(f'{k} {v:.2f}' for k, v in row['psnr'].items())
        print(f'{split.name}: rms log error: {cells}' + (f'; PSNR: {scores}' if scores else ''))
    names = list(rows[0]['rms_log_error']) if rows else []
    truth = 'the true thresholds'
    with_truth = bool(rows and truth in rows[0]['psnr'])
    print(
        '\nrms log error of the estimate' + (" / the model's PSNR given it" if with_truth else '')
    )
    print('| condition | ' + ' | '.join(names) + (f' | {truth} |' if with_truth else ' |'))
    print('|---|' + '---|' * (len(names) + with_truth))
    for row in rows:
        cells = [
            f'{row["rms_log_error"][n]:.3f}'
            + (f' / {row["psnr"][n]:.2f} dB' if with_truth else '')
            for n in names
        ]
        if with_truth:
            cells.append(f'{row["psnr"][truth]:.2f} dB')
        print(f'| {row["condition"]} | ' + ' | '.join(cells) + ' |')
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(
        json.dumps(
            {
                'grid_dir': args.grid_dir,
                'model': args.model,
                'rows': rows,
                'machine': machine_info(),
            },
            indent=2,
        )
        + '\n'
    )


if __name__ == '__main__':
    main()
