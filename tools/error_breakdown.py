"""Where the residual error of a deblurring method sits on a test split: why a model stops where
it does (issue #3's "find out why").

    tools/run.sh .venv/bin/python tools/error_breakdown.py --data data/synth/test \
        --model default --model fast --out docs/error_breakdown.json

For each method (the blurry input, EDI with automatic c, EDI with the true c when given, and each
model) it prints and writes:
- PSNR per ground-truth frame index (0 and 13 are the ends of the exposure, the frames farthest
  from the blurry mean);
- the mean squared error split by pixel class: pixels with no event in the exposure (static or
  below threshold: events carry no information there), pixels with events, and pixels on the
  moving objects' boundaries (where the ground truth changes by more than 0.25 within the
  exposure: occlusions), as a share of the total;
- the PSNR an oracle would reach that is exact on every event pixel and keeps the method's error
  elsewhere, and vice versa: the headroom in each class.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from deblursr_core import EDI, Deblurrer
from deblursr_core.evaluate import load_samples


def _psnr(mse: float) -> float:
    return float(10 * np.log10(255.0**2 / max(mse, 1e-12)))


def _classes(sample: dict) -> dict[str, np.ndarray]:
    h, w = sample['blurry'].shape
    ev = sample['events']
    t0, t1 = (int(v) for v in sample['exposure_ns'])
    inside = (ev['t'] >= t0) & (ev['t'] <= t1)
    counts = np.zeros(h * w, np.int64)
    np.add.at(counts, ev['y'][inside].astype(np.int64) * w + ev['x'][inside], 1)
    has_events = counts.reshape(h, w) > 0
    sharp = sample['sharp'].astype(np.float32) / 255.0
    boundary = (sharp.max(0) - sharp.min(0)) > 0.25
    return {'no events': ~has_events, 'events': has_events, 'occlusion/edge': boundary}


def breakdown(predict, samples: list[dict]) -> dict:
    n_frames = samples[0]['sharp'].shape[0]
    per_frame = np.zeros(n_frames)
    sums = {'no events': 0.0, 'events': 0.0, 'occlusion/edge': 0.0}
    pixels = dict.fromkeys(sums, 0)
    total = 0.0
    count = 0
    for sample in samples:
        pred = np.clip(predict(sample), 0, 1)
        gt = sample['sharp'].astype(np.float64)
        pred_u8 = (pred * 255.0).astype(np.uint8).astype(np.float64)  # as the metrics do
        err = (pred_u8 - gt) ** 2  # (N, H, W)
        per_frame += err.mean(axis=(1, 2))
        for name, mask in _classes(sample).items():
            sums[name] += float(err[:, mask].sum())
            pixels[name] += int(mask.sum()) * err.shape[0]
        total += float(err.sum())
        count += err.size
    per_frame /= len(samples)
    mse = total / count
    out = {
        'psnr_of_mean_mse': _psnr(mse),
        'psnr_per_frame_index': [_psnr(v) for v in per_frame],
        'pixel_share': {k: pixels[k] / count for k in sums},
        'error_share': {k: sums[k] / total for k in sums},
        'psnr_in_class': {k: _psnr(sums[k] / max(pixels[k], 1)) for k in sums},
        'psnr_if_class_were_exact': {k: _psnr((total - sums[k]) / count) for k in sums},
    }
    return out


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--data', required=True)
    parser.add_argument('--model', action='append', default=[], help="'default', 'fast' or a path")
    parser.add_argument('--true-c', type=float, default=None)
    parser.add_argument('--limit', type=int, default=None)
    parser.add_argument('--out', default=None)
    args = parser.parse_args(argv)
    samples = load_samples(args.data, args.limit)

    def inputs(sample):
        blurry = sample['blurry'].astype(np.float32) / 255.0
        t0, t1 = (int(v) for v in sample['exposure_ns'])
        return blurry, sample['events'], (t0, t1), sample['gt_t_ns'].astype(np.int64)

    methods = {
        'blurry input': lambda s: np.repeat(inputs(s)[0][None], len(s['gt_t_ns']), 0),
        'EDI (automatic c)': lambda s: EDI().deblur(*inputs(s)),
    }
    if args.true_c is not None:
        methods[f'EDI (true c = {args.true_c})'] = lambda s: EDI(c=args.true_c).deblur(*inputs(s))
    for name in args.model:
        d = Deblurrer.load(name)
        methods[f'DeblurSR {name}'] = lambda s, d=d: d.deblur(*inputs(s))
    results = {}
    for label, predict in methods.items():
        r = breakdown(predict, samples)
        results[label] = r
        frames = ' '.join(f'{v:.1f}' for v in r['psnr_per_frame_index'])
        print(f'{label}: PSNR of the mean MSE {r["psnr_of_mean_mse"]:.2f} dB; per frame {frames}')
        for k in r['error_share']:
            print(
                f'    {k:>15}: {100 * r["pixel_share"][k]:5.1f} % of pixels, '
                f'{100 * r["error_share"][k]:5.1f} % of the error, {r["psnr_in_class"][k]:.2f} dB '
                f'there; exact there -> {r["psnr_if_class_were_exact"][k]:.2f} dB'
            )
    if args.out:
        Path(args.out).write_text(json.dumps({'data': args.data, 'methods': results}, indent=2))
        print(f'wrote {args.out}')


if __name__ == '__main__':
    main()
