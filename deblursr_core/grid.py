"""The robustness grid: every method on held-out sensors, exposures and motions it was not
trained for, one row per condition (``deblursr evaluate --grid``).

A user's camera is never the simulator a model was trained on. Each condition changes one thing
from a base sensor (threshold, ON/OFF asymmetry, mismatch, noise, refractory period and hot
pixels, motion) and is simulated from images that no training split uses (matplotlib's sample
data and the test split's photographs), at the sizes of real sensors (180x240 as a DAVIS240,
260x346 as a DAVIS346), with a 40 ms exposure. The grid data is generated once per condition
into ``--grid-dir`` (seeded: the same command makes the same data) and reused.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from deblursr_core.data.generate import generate_split
from deblursr_core.data.shards import read_meta
from deblursr_core.data.synth import SampleConfig
from deblursr_core.errors import InputError
from deblursr_core.sim import SimConfig

__all__ = ['CONDITIONS', 'GridCondition', 'grid_split', 'run_grid']

EXPOSURE_S = 0.040
N_FRAMES = 14
BASE_SENSOR = SimConfig(
    contrast_pos=0.25,
    contrast_neg=0.25,
    threshold_sigma=0.03,
    noise_rate_hz=0.1,
)
BASE_SAMPLE = SampleConfig(
    height=180,
    width=240,
    n_frames=N_FRAMES,
    gt_fps=N_FRAMES / EXPOSURE_S,
    internal_rate=6,
    read_noise=0.01,
    camera_speed=(8.0, 30.0),
    object_speed=(10.0, 40.0),
    sensor=BASE_SENSOR,
)
# shards in turn, one sample each by default: three DAVIS240 frames for one DAVIS346 frame
SIZES = ((180, 240), (180, 240), (180, 240), (260, 346))


@dataclass(frozen=True)
class GridCondition:
    name: str
    description: str
    sensor: dict[str, Any] = field(default_factory=dict)  # SimConfig fields changed
    sample: dict[str, Any] = field(default_factory=dict)  # SampleConfig fields changed

    def sample_config(self) -> SampleConfig:
        sensor = dataclasses.replace(BASE_SENSOR, **self.sensor)
        return dataclasses.replace(BASE_SAMPLE, sensor=sensor, **self.sample)


def _threshold(c: float) -> GridCondition:
    return GridCondition(f'c{c:.2f}', f'threshold {c:.2f}', {'contrast_pos': c, 'contrast_neg': c})


CONDITIONS: tuple[GridCondition, ...] = (
    *(_threshold(c) for c in (0.10, 0.15, 0.20, 0.35, 0.50)),
    GridCondition('on_off', 'ON 0.15 != OFF 0.30', {'contrast_pos': 0.15, 'contrast_neg': 0.30}),
    GridCondition('off_on', 'ON 0.40 != OFF 0.22', {'contrast_pos': 0.40, 'contrast_neg': 0.22}),
    GridCondition('mismatch', 'mismatch sigma 0.08', {'threshold_sigma': 0.08}),
    GridCondition(
        'large_motion',
        'large motion (camera 40-80 px, objects 50-100 px)',
        sample={'camera_speed': (40.0, 80.0), 'object_speed': (50.0, 100.0)},
    ),
    GridCondition(
        'noisy',
        'noisy (2 Hz/px noise, read noise 0.02)',
        {'noise_rate_hz': 2.0},
        {'read_noise': 0.02},
    ),
    GridCondition(
        'refractory_hot',
        '1 ms refractory + 0.05 % hot pixels',
        {'refractory_ns': 1_000_000, 'hot_pixel_fraction': 0.0005, 'hot_pixel_rate_hz': 50.0},
    ),
)
_BY_NAME = {c.name: c for c in CONDITIONS}


def grid_split(
    root: str | Path,
    condition: GridCondition,
    n_samples: int,
    seed: int = 0,
    sizes: tuple[tuple[int, int], ...] = SIZES,
    images: str = 'eval',
    hr_scale: int = 1,
) -> Path:
    """The condition's split under ``root``, generated unless it exists as asked. ``images``:
    'eval' (the held-out images: the grid) or 'train' (the training photographs: a validation
    grid, for choosing settings without looking at the held-out one); ``hr_scale`` > 1: with
    ground truth that many times finer (the same scenes; the sensor at the grid's size)."""
    if images not in ('eval', 'train'):
        raise InputError(f"grid images must be 'eval' or 'train', got {images!r}")
    if not isinstance(hr_scale, int) or hr_scale < 1:
        raise InputError(f'grid scale must be an integer >= 1, got {hr_scale!r}')
    out = Path(root) / condition.name
    cfg = condition.sample_config()
    if hr_scale > 1:
        cfg = dataclasses.replace(cfg, hr_scale=hr_scale)
    try:
        meta = read_meta(out)
        if (
            meta.get('n_samples') == n_samples
            and meta.get('split') == images
            and meta.get('seed') == seed
            and meta.get('sizes') == [list(size) for size in sizes]
            and meta.get('sample_config') == json.loads(json.dumps(cfg.to_dict()))
        ):
            return out
    except InputError:
        pass
    shard = max(1, -(-n_samples // len(sizes)))  # one shard per size
    return generate_split(
        out, images, n_samples, cfg, seed=seed, shard_size=shard, sizes=sizes, progress=False
    )


def parse_size(text: str) -> tuple[int, int]:
    """'96x128' -> (96, 128), or an InputError naming the text."""
    try:
        height, width = (int(v) for v in text.lower().split('x'))
    except ValueError as error:
        raise InputError(f'expected a size HEIGHTxWIDTH such as 96x128, got {text!r}') from error
    if height < 8 or width < 8:
        raise InputError(f'size {text!r} is smaller than 8x8')
    return height, width


def add_grid_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        '--grid',
        action='store_true',
        help='the robustness grid: held-out sensors, exposures and motions (deblursr_core/'
        'grid.py); --model rows run with the automatic threshold, and again given the true one',
    )
    p.add_argument(
        '--grid-conditions',
        nargs='+',
        default=[c.name for c in CONDITIONS],
        choices=[c.name for c in CONDITIONS],
        metavar='NAME',
        help=f'conditions to run (default: all: {", ".join(c.name for c in CONDITIONS)})',
    )
    p.add_argument('--grid-samples', type=int, default=4, help='samples per condition')
    p.add_argument('--grid-dir', default='data/grid', help='where the grid data is generated')
    p.add_argument('--grid-seed', type=int, default=0)
    p.add_argument(
        '--grid-images',
        choices=('eval', 'train'),
        default='eval',
        help="'eval': held-out images (the grid); 'train': the training photographs, a "
        'validation grid for choosing settings (use another --grid-dir and --grid-seed)',
    )
    p.add_argument(
        '--grid-scale',
        type=int,
        default=1,
        help='super-resolution grid: ground truth this many times finer than the sensor; the '
        'blurry and EDI rows are upsampled bicubically, the models render the scale (use another '
        '--grid-dir: the data differs)',
    )
    p.add_argument(
        '--grid-sizes',
        nargs='+',
        default=[f'{h}x{w}' for h, w in SIZES],
        metavar='HxW',
        help='frame sizes of the grid shards in turn',
    )


def run_grid(args: argparse.Namespace) -> dict[str, Any]:
    """Evaluate blurry, EDI (true and automatic c) and every --model on each condition."""
    from deblursr_core.deblurrer import Deblurrer
    from deblursr_core.evaluate import (
        _device,
        blurry_predictor,
        edi_predictor,
        evaluate_method,
        load_samples,
        model_predictor,
    )

    if args.grid_samples < 1:
        raise InputError(f'--grid-samples must be >= 1, got {args.grid_samples}')
    sizes = tuple(parse_size(text) for text in args.grid_sizes)
    scale = int(getattr(args, 'grid_scale', 1))
    device = _device(args.device)
    models = {label: Deblurrer.load(path, device=device) for label, path in args.model}
    models.update(
        (label, Deblurrer.load(path, device=device, precision='bf16'))
        for label, path in args.model_bf16
    )
    rows: list[dict[str, Any]] = []
    for name in args.grid_conditions:
        condition = _BY_NAME[name]
        split = grid_split(
            args.grid_dir,
            condition,
            args.grid_samples,
            args.grid_seed,
            sizes,
            args.grid_images,
            scale,
        )
        samples = load_samples(split)
        sensor = condition.sample_config().sensor
        true_c = (sensor.contrast_pos, sensor.contrast_neg)
        edi_c = float(np.sqrt(true_c[0] * true_c[1]))  # EDI takes one c for both polarities
        methods: list[tuple[str, Any]] = [
            ('blurry', blurry_predictor),
            ('EDI (true c)', edi_predictor(edi_c)),
            ('EDI (auto c)', edi_predictor(None)),
        ]
        for label, deblurrer in models.items():
            methods.append((label, model_predictor(deblurrer)))
            if deblurrer.takes_threshold:
                methods.append((f'{label} (true c)', model_predictor(deblurrer, true_c=True)))
        results = {}
        for label, predict in methods:
            res, _ = evaluate_method(label, predict, samples, scale, progress=False)
            results[label] = {'psnr': res.psnr, 'ssim': res.ssim, 'mse': res.mse}
        rows.append(
            {
                'condition': condition.name,
                'description': condition.description,
                'n_samples': len(samples),
                'scale': scale,
                'true_c': list(true_c),
                'results': results,
            }
        )
        line = ', '.join(f'{k} {v["psnr"]:.2f}' for k, v in results.items())
        print(f'[grid] {condition.description}: {line}', flush=True)
    out = {
        'grid': rows,
        'scale': scale,
        'models': {label: path for label, path in args.model},
        'models_bf16': {label: path for label, path in args.model_bf16},
    }
    md = grid_markdown(rows, args)
    out_md = Path(args.out)
    out_md.parent.mkdir(parents=True, exist_ok=True)
    out_md.write_text(md)
    json_path = Path(args.json) if args.json else out_md.with_suffix('.json')
    json_path.write_text(json.dumps(out, indent=2) + '\n')
    print(md)
    return out


def grid_markdown(rows: list[dict[str, Any]], args: argparse.Namespace) -> str:
    methods = list(rows[0]['results']) if rows else []
    lines = [f'# {args.title}', '']
    lines += list(args.note) + ([''] if args.note else [])
    lines += [
        f'{rows[0]["n_samples"] if rows else 0} samples per condition (180x240 and 260x346, '
        f'{N_FRAMES} ground-truth frames per {EXPOSURE_S * 1e3:.0f} ms exposure), from images no '
        'training split uses. PSNR (dB) / SSIM per frame on uint8 frames, averaged over all '
        "timestamps (the paper's protocol); the JSON also has the paper's MSE (NRMSE). "
        'EDI (true c) takes the geometric mean of ON and OFF; a model row estimates c per frame, '
        'its "(true c)" twin is given the ON and OFF thresholds.',
        '',
    ]
    scale = rows[0].get('scale', 1) if rows else 1
    if scale > 1:
        lines += [
            f'Super-resolution x{scale}: ground truth {scale}x finer than the sensor (the same '
            'scenes); the blurry and EDI rows are upsampled bicubically, the models render '
            f'x{scale} themselves.',
            '',
        ]
    lines += [
        '| condition | ' + ' | '.join(methods) + ' |',
        '|---|' + '---|' * len(methods),
    ]
    for row in rows:
        cells = [
            f'{row["results"][m]["psnr"]:.2f} / {row["results"][m]["ssim"]:.3f}' for m in methods
        ]
        lines.append(f'| {row["description"]} | ' + ' | '.join(cells) + ' |')
    lines += _margins(rows, methods)
    return '\n'.join(lines) + '\n'


REFERENCE = 'EDI (true c)'  # the classical method given the sensor's threshold: the bar to beat


def _margins(rows: list[dict[str, Any]], methods: list[str]) -> list[str]:
    """Each learned row's PSNR minus EDI's with the true c, and the worst condition."""
    learned = [m for m in methods if m not in ('blurry', REFERENCE, 'EDI (auto c)')]
    if not rows or not learned or REFERENCE not in methods:
        return []
    lines = [
        '',
        f'PSNR minus {REFERENCE} (dB):',
        '',
        '| condition | ' + ' | '.join(learned) + ' |',
        '|---|' + '---|' * len(learned),
    ]
    margins = {
        m: [row['results'][m]['psnr'] - row['results'][REFERENCE]['psnr'] for row in rows]
        for m in learned
    }
    for i, row in enumerate(rows):
        cells = [f'{margins[m][i]:+.2f}' for m in learned]
        lines.append(f'| {row["description"]} | ' + ' | '.join(cells) + ' |')
    lines.append('| **worst** | ' + ' | '.join(f'{min(margins[m]):+.2f}' for m in learned) + ' |')
    return lines
