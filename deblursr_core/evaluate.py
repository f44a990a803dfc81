"""Evaluation: the paper's Table 1 (EDI, polynomial, DeblurSR), Table 2 (the AK/IN/KS ablation)
and the
x4 super-resolution table on the project's held-out test split, as markdown, JSON and a PNG figure.

Metrics follow the paper's protocol (``deblursr_core.metrics``): per frame on uint8 frames,
averaged over
all ground-truth timestamps of every test sample. Every learned row states its training budget
(steps,
wall time, machine) as read from its checkpoint.
"""

from __future__ import annotations

import argparse
import json
import platform
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from numpy.typing import NDArray
from tqdm import tqdm

from deblursr_core.data.shards import list_shards, read_meta, read_shard
from deblursr_core.deblurrer import Deblurrer
from deblursr_core.edi import EDI
from deblursr_core.errors import InputError
from deblursr_core.frame_noise import denoise_frame
from deblursr_core.metrics import frame_metrics
from deblursr_core.upscaler import Upscaler, load_upscaler, upscale_frames

__all__ = ['MethodResult', 'add_arguments', 'evaluate_method', 'load_samples', 'run_evaluation']

Predictor = Callable[[dict[str, Any], int], NDArray[np.float32]]


@dataclass
class MethodResult:
    label: str
    psnr: float
    ssim: float
    mse: float  # the paper's "MSE": normalized RMSE
    seconds_per_sample: float
    budget: dict[str, Any] = field(default_factory=dict)  # steps, wall time, machine, parameters

    def to_dict(self) -> dict[str, Any]:
        return dict(self.__dict__)


def _labelled(text: str) -> tuple[str, str]:
    label, sep, path = text.rpartition('=')
    if not sep:
        raise argparse.ArgumentTypeError(f'expected LABEL=CHECKPOINT, got {text!r}')
    return label, path


def _upscaled(text: str) -> tuple[str, str, str]:
    label, path = _labelled(text)
    checkpoint, sep, upscaler = path.rpartition(',')
    if not sep or not checkpoint or not upscaler:
        raise argparse.ArgumentTypeError(f'expected LABEL=CHECKPOINT,UPSCALER, got {text!r}')
    return label, checkpoint, upscaler


def add_arguments(p: argparse.ArgumentParser) -> None:
    from deblursr_core.grid import add_grid_arguments

    p.add_argument('--data', default=None, help='test split directory (all but --grid)')
    p.add_argument(
        '--model',
        type=_labelled,
        action='append',
        default=[],
        metavar='LABEL=CKPT',
        help='Table 1 rows (DeblurSR and the polynomial head), same budget',
    )
    p.add_argument(
        '--model-flips',
        type=_labelled,
        action='append',
        default=[],
        metavar='LABEL=CKPT',
        help="Table 1 rows run with the flip self-ensemble (Deblurrer ensemble='flips': the mean "
        'over the four mirror images of the input, 4x the compute)',
    )
    p.add_argument(
        '--model-bf16',
        type=_labelled,
        action='append',
        default=[],
        metavar='LABEL=CKPT',
        help="Table 1 and --grid rows run under bfloat16 autocast (Deblurrer precision='bf16': "
        'the faster inference on CPUs with AVX512-BF16 or AMX; emulated, and slow, elsewhere)',
    )
    p.add_argument(
        '--ablation',
        type=_labelled,
        action='append',
        default=[],
        metavar='LABEL=CKPT',
        help='Table 2 rows (AK/IN/KS variants), same budget',
    )
    p.add_argument('--sr-data', default=None, help='test split with high-resolution ground truth')
    p.add_argument(
        '--sr',
        type=_labelled,
        action='append',
        default=[],
        metavar='LABEL=CKPT',
        help='super-resolution rows; a polynomial checkpoint is upsampled bicubically',
    )
    p.add_argument(
        '--sr-bicubic',
        type=_labelled,
        action='append',
        default=[],
        metavar='LABEL=CKPT',
        help='super-resolution rows deblurred at the input size, then upsampled bicubically '
        "(e.g. the deblurring model 'fast': the row a super-resolution model has to beat)",
    )
    p.add_argument(
        '--sr-upscaled',
        type=_upscaled,
        action='append',
        default=[],
        metavar='LABEL=CKPT,UPSCALER',
        help='super-resolution rows deblurred at the input size, then upsampled by a learned '
        'single-image upscaler (`deblursr train-upscaler`): the sanity row without events',
    )
    p.add_argument(
        '--figure-model', default=None, help='LABEL of the Table 1 model shown in the figure'
    )
    p.add_argument(
        '--true-c', type=float, default=None, help='also report EDI given this (true) threshold'
    )
    p.add_argument(
        '--frame-noise',
        type=float,
        default=None,
        help="the blurry frames' read-noise std for every model row's normalization target "
        "(Deblurrer frame_noise; default: each checkpoint's record), and an extra Table 1 row: "
        'EDI on the same denoised frame',
    )
    p.add_argument('--limit', type=int, default=None, help='evaluate only the first N samples')
    p.add_argument('--device', default='auto')
    p.add_argument('--out', default='docs/RESULTS.md', help='markdown tables')
    p.add_argument('--json', default=None, help='JSON results (default: --out with .json)')
    p.add_argument('--figure', default=None, help='PNG figure (default: --out with .png)')
    p.add_argument('--title', default='Results')
    p.add_argument('--note', action='append', default=[], help='a line added under the title')
    add_grid_arguments(p)


def load_samples(split_dir: str | Path, limit: int | None = None) -> list[dict[str, Any]]:
    samples: list[dict[str, Any]] = []
    for shard in list_shards(split_dir):
        samples.extend(read_shard(shard))
        if limit is not None and len(samples) >= limit:
            return samples[:limit]
    return samples


def _inputs(
    sample: dict[str, Any],
) -> tuple[NDArray[np.float32], NDArray, tuple[int, int], NDArray[np.int64]]:
    blurry = sample['blurry'].astype(np.float32) / 255.0
    t0, t1 = (int(v) for v in sample['exposure_ns'])
    return blurry, sample['events'], (t0, t1), sample['gt_t_ns'].astype(np.int64)


def _bicubic(frames: NDArray[np.float32], scale: int) -> NDArray[np.float32]:
    if scale == 1:
        return frames
    up = F.interpolate(
        torch.from_numpy(frames)[:, None], scale_factor=scale, mode='bicubic', align_corners=False
    )
    return up[:, 0].clamp(0.0, 1.0).numpy()


def edi_predictor(c: float | None, frame_noise: float = 0.0) -> Predictor:
    """EDI; with ``frame_noise`` > 0 on the blurry frame after the same bilateral filter the
    learned models' normalization targets (frame_noise.denoise_frame)."""
    edi = EDI(c=c)

    def predict(sample: dict[str, Any], scale: int) -> NDArray[np.float32]:
        blurry, events, exposure, ts = _inputs(sample)
        blurry = denoise_frame(blurry, frame_noise)
        return _bicubic(edi.deblur(blurry, events, exposure, ts), scale)

    return predict


def blurry_predictor(sample: dict[str, Any], scale: int) -> NDArray[np.float32]:
    """No deblurring: the blurry frame at every timestamp (the floor every method must clear)."""
    blurry, _, _, ts = _inputs(sample)
    return _bicubic(np.repeat(blurry[None], len(ts), axis=0), scale)


def model_predictor(deblurrer: Deblurrer, true_c: bool = False) -> Predictor:
    """DeblurSR and eSL-Net render at the output resolution themselves; the polynomial head
    has no super-resolution of its own (as E-CIR), so its frames are upsampled bicubically.
    ``true_c``: the model is given each sample's true (ON, OFF) thresholds (a calibrated
    sensor) instead of estimating them."""
    native_sr = deblurrer.cfg.representation != 'poly'

    def predict(sample: dict[str, Any], scale: int) -> NDArray[np.float32]:
        blurry, events, exposure, ts = _inputs(sample)
        given = None
        if true_c:
            if 'contrast' not in sample:
                raise InputError("true_c: this split does not record its samples' thresholds")
            given = tuple(float(c) for c in sample['contrast'])
        if native_sr:
            return deblurrer.deblur(
                blurry, events, exposure, ts, scale=scale, contrast_threshold=given
            )
        return _bicubic(
            deblurrer.deblur(blurry, events, exposure, ts, contrast_threshold=given), scale
        )

    return predict


def evaluate_method(
    label: str,
    predict: Predictor,
    samples: list[dict[str, Any]],
    scale: int = 1,
    progress: bool = True,
) -> tuple[MethodResult, list[NDArray[np.float32]]]:
    """Mean per-frame metrics over all samples and timestamps; returns the predictions too."""
    scores: dict[str, list[NDArray[np.float64]]] = {'psnr': [], 'ssim': [], 'mse': []}
    predictions = []
    start = time.perf_counter()
    for sample in tqdm(samples, desc=label, disable=not progress, leave=False):
        pred = predict(sample, scale)
        gt = sample['sharp_hr'] if scale > 1 else sample['sharp']
        for key, values in frame_metrics(gt, pred).items():
            scores[key].append(values)
        predictions.append(pred)
    seconds = (time.perf_counter() - start) / max(len(samples), 1)
    means = {k: float(np.mean(np.concatenate(v))) for k, v in scores.items()}
    return MethodResult(label, means['psnr'], means['ssim'], means['mse'], seconds), predictions


def training_stages(meta: dict[str, Any]) -> list[dict[str, Any]]:
    """A checkpoint's training, first stage first: the ``init_from`` records of fine-tunes."""
    stages = []
    while meta:
        stages.append(meta)
        meta = meta.get('init_from') or {}
    return stages[::-1]


def _budget(deblurrer: Deblurrer) -> dict[str, Any]:
    meta = deblurrer.meta
    tc = meta.get('train_config', {})
    stages = training_stages(meta)
    steps = [s.get('steps') for s in stages]
    return {
        # '10000 + 3000' for a model fine-tuned from another; the stages' wall times add up
        'steps': ' + '.join(str(v) for v in steps) if len(steps) > 1 else meta.get('steps'),
        'wall_time_min': round(sum(float(s.get('wall_time_s', 0.0)) for s in stages) / 60.0, 1),
        'batch_size': tc.get('batch_size'),
        'crop': tc.get('crop'),
        'machine': meta.get('machine'),
        'parameters': sum(p.numel() for p in deblurrer.model.parameters()),
        'preset': tc.get('preset'),
        'overrides': tc.get('model_overrides'),
        'hr_supervision': tc.get('hr_supervision'),
        # how the row ran, not how it was trained
        'inference': {'precision': deblurrer.precision, 'ensemble': deblurrer.ensemble},
    }


def _device(name: str) -> str:
    return ('cuda' if torch.cuda.is_available() else 'cpu') if name == 'auto' else name


def _table(title: str, rows: list[MethodResult], learned: bool = True) -> list[str]:
    lines = [
        f'### {title}',
        '',
        '| method | MSE (NRMSE) | PSNR (dB) | SSIM | s / sample | params | steps | wall (min) |',
        '|---|---|---|---|---|---|---|---|',
    ]
    for r in rows:
        b = r.budget
        params = f'{b["parameters"] / 1e6:.3f} M' if b.get('parameters') else '-'
        lines.append(
            f'| {r.label} | {r.mse:.3f} | {r.psnr:.2f} | {r.ssim:.3f} | '
            f'{r.seconds_per_sample:.3f} | '
            f'{params} | {b.get("steps", "-") or "-"} | '
            f'{b.get("wall_time_min", "-") if b else "-"} |'
        )
    budgets = {
        (r.budget.get('steps'), r.budget.get('batch_size'), str(r.budget.get('crop')))
        for r in rows
        if r.budget
    }
    if learned and budgets:
        machines = sorted({str(r.budget.get('machine')) for r in rows if r.budget})
        lines += [
            '',
            'Budget of the learned rows (steps, batch, crop): '
            + '; '.join(f'{s} x {b} x {c}' for s, b, c in sorted(budgets, key=str))
            + f'. Trained on: {", ".join(machines)}.',
        ]
    return [*lines, '']


def run_evaluation(args: argparse.Namespace) -> dict[str, Any]:
    if args.grid:
        from deblursr_core.grid import run_grid

        return run_grid(args)
    if not args.data and not (args.sr_data and _sr_rows(args)):
        raise InputError(
            'evaluate needs --data (a test split), --sr-data with --sr/--sr-bicubic rows, or '
            '--grid'
        )
    if not args.data:
        return _run_sr_only(args)
    device = _device(args.device)
    samples = load_samples(args.data, args.limit)
    meta = read_meta(args.data)
    out_md = Path(args.out)
    out_json = Path(args.json) if args.json else out_md.with_suffix('.json')
    out_png = Path(args.figure) if args.figure else out_md.with_suffix('.png')
    results: dict[str, Any] = {'data': str(args.data), 'n_samples': len(samples), 'tables': {}}
    figure_preds: dict[str, list[NDArray[np.float32]]] = {}

    table1 = [evaluate_method('blurry input (no deblurring)', blurry_predictor, samples)[0]]
    for label, c in [('EDI (automatic c)', None)] + (
        [(f'EDI (true c = {args.true_c})', args.true_c)] if args.true_c else []
    ):
        res, preds = evaluate_method(label, edi_predictor(c), samples)
        table1.append(res)
        if c is None:
            figure_preds['EDI'] = preds
    noise = args.frame_noise
    if noise:
        label = f'EDI (automatic c), frame denoised for read noise {noise}'
        table1.append(evaluate_method(label, edi_predictor(None, noise), samples)[0])
    models = {
        label: Deblurrer.load(path, device=device, frame_noise=noise) for label, path in args.model
    }
    models.update(
        (label, Deblurrer.load(path, device=device, ensemble='flips', frame_noise=noise))
        for label, path in args.model_flips
    )
    models.update(
        (label, Deblurrer.load(path, device=device, precision='bf16', frame_noise=noise))
        for label, path in args.model_bf16
    )
    for label, deblurrer in models.items():
        res, preds = evaluate_method(label, model_predictor(deblurrer), samples)
        res.budget = _budget(deblurrer)
        table1.append(res)
        figure_preds[label] = preds
    results['tables']['table1'] = [r.to_dict() for r in table1]

    ablation = []
    for label, path in args.ablation:
        deblurrer = Deblurrer.load(path, device=device)
        res, _ = evaluate_method(label, model_predictor(deblurrer), samples)
        res.budget = _budget(deblurrer)
        ablation.append(res)
    results['tables']['ablation'] = [r.to_dict() for r in ablation]

    sr_rows: list[MethodResult] = []
    sr_meta: dict[str, Any] = {}
    if args.sr_data and _sr_rows(args):
        sr_rows, sr_meta = _sr_table(args, device, results)

    fig_label = args.figure_model or (args.model[-1][0] if args.model else None)
    if fig_label and figure_preds:
        _figure(out_png, samples, figure_preds, fig_label)
        results['figure'] = str(out_png)

    results['machine'] = f'{platform.machine()} {platform.processor()}'.strip()
    out_json.parent.mkdir(parents=True, exist_ok=True)
    out_json.write_text(json.dumps(results, indent=2) + '\n')
    md = _markdown(
        args,
        meta,
        sr_meta,
        len(samples),
        table1,
        ablation,
        sr_rows,
        out_png if fig_label else None,
    )
    out_md.write_text(md)
    print(md)
    return results


def _sr_table(
    args: argparse.Namespace, device: str, results: dict[str, Any]
) -> tuple[list[MethodResult], dict[str, Any]]:
    """Table 3 on ``--sr-data``: the blurry frame and EDI upsampled bicubically, the
    ``--sr-bicubic`` rows (deblurred at the input size, then bicubic) and the ``--sr`` rows
    (the model renders the output size itself; a polynomial head is upsampled bicubically)."""
    samples = load_samples(args.sr_data, args.limit)
    scale = samples[0]['sharp_hr'].shape[-1] // samples[0]['sharp'].shape[-1]
    rows = [
        evaluate_method('blurry input + bicubic', blurry_predictor, samples, scale)[0],
        evaluate_method('EDI (automatic c) + bicubic', edi_predictor(None), samples, scale)[0],
    ]
    if args.true_c:
        label = f'EDI (true c = {args.true_c}) + bicubic'
        rows.append(evaluate_method(label, edi_predictor(args.true_c), samples, scale)[0])
    for label, path, native in [(*row, False) for row in args.sr_bicubic] + [
        (*row, True) for row in args.sr
    ]:
        deblurrer = Deblurrer.load(path, device=device)
        predict = model_predictor(deblurrer) if native else bicubic_predictor(deblurrer)
        res, _ = evaluate_method(label, predict, samples, scale)
        res.budget = _budget(deblurrer)
        rows.append(res)
    for label, path, upscaler_path in args.sr_upscaled:
        deblurrer = Deblurrer.load(path, device=device)
        upscaler = load_upscaler(upscaler_path)
        if upscaler.scale != scale:
            raise InputError(f'{upscaler_path} upscales x{upscaler.scale}, the split is x{scale}')
        res, _ = evaluate_method(label, upscaled_predictor(deblurrer, upscaler), samples, scale)
        res.budget = {**_budget(deblurrer), 'upscaler': upscaler.meta}
        rows.append(res)
    results['tables']['super_resolution'] = [r.to_dict() for r in rows]
    results['sr_data'] = str(args.sr_data)
    results['sr_scale'] = scale
    return rows, read_meta(args.sr_data)


def _sr_rows(args: argparse.Namespace) -> bool:
    return bool(args.sr or args.sr_bicubic or args.sr_upscaled)


def upscaled_predictor(deblurrer: Deblurrer, upscaler: Upscaler) -> Predictor:
    """The model at the input size (scale 1), its frames upsampled by a learned single-image
    upscaler (upscaler.py)."""

    def predict(sample: dict[str, Any], scale: int) -> NDArray[np.float32]:
        blurry, events, exposure, ts = _inputs(sample)
        return upscale_frames(upscaler, deblurrer.deblur(blurry, events, exposure, ts, scale=1))

    return predict


def bicubic_predictor(deblurrer: Deblurrer) -> Predictor:
    """The model at the input size (scale 1), its frames upsampled bicubically."""

    def predict(sample: dict[str, Any], scale: int) -> NDArray[np.float32]:
        blurry, events, exposure, ts = _inputs(sample)
        return _bicubic(deblurrer.deblur(blurry, events, exposure, ts, scale=1), scale)

    return predict


def _run_sr_only(args: argparse.Namespace) -> dict[str, Any]:
    """``evaluate --sr-data`` without ``--data``: Table 3 alone."""
    results: dict[str, Any] = {'tables': {}}
    rows, sr_meta = _sr_table(args, _device(args.device), results)
    c = sr_meta.get('sample_config', {})
    sensor = c.get('sensor', {})
    lines = [f'# {args.title}', '', *args.note, *([''] if args.note else [])]
    lines += [
        f'Super-resolution split `{args.sr_data}`: {len(load_samples(args.sr_data, args.limit))}'
        f' samples, {c.get("height")}x{c.get("width")} input (events and frame simulated at '
        f'that size), x{results["sr_scale"]} ground truth; sensor threshold '
        f'{sensor.get("contrast_pos")}.',
        '',
    ]
    lines += _table(f'Table 3: super-resolution (x{results["sr_scale"]})', rows)
    results['machine'] = f'{platform.machine()} {platform.processor()}'.strip()
    out_md = Path(args.out)
    out_json = Path(args.json) if args.json else out_md.with_suffix('.json')
    out_json.parent.mkdir(parents=True, exist_ok=True)
    out_json.write_text(json.dumps(results, indent=2) + '\n')
    md = '\n'.join(lines) + '\n'
    out_md.write_text(md)
    print(md)
    return results


def _markdown(args, meta, sr_meta, n, table1, ablation, sr_rows, png) -> str:
    cfg = meta.get('sample_config', {})
    lines = [f'# {args.title}', '']
    lines += list(args.note) + ([''] if args.note else [])
    lines += [
        f'Held-out test split `{args.data}`: {n} samples of '
        f'{cfg.get("height")}x{cfg.get("width")}, '
        f'{cfg.get("n_frames")} ground-truth frames per exposure, source images '
        f'{", ".join(s["name"] for s in meta.get("sources", []))} '
        '(none of them used in training). '
        "Metrics per frame on uint8 frames, averaged over all timestamps (the paper's protocol); "
        "MSE is the paper's normalized RMSE.",
        '',
    ]
    lines += _table('Table 1: motion deblurring', table1)
    if ablation:
        lines += _table(
            'Table 2: ablation (AK automatic keypoints, IN integral normalization, KS kernel)',
            ablation,
        )
    if sr_rows:
        c = sr_meta.get('sample_config', {})
        lines += [
            f'Super-resolution split `{args.sr_data}`: {c.get("height")}x{c.get("width")} input, '
            f'x{c.get("hr_scale")} ground truth.',
            '',
        ]
        lines += _table(f'Table 3: super-resolution (x{c.get("hr_scale")})', sr_rows)
    if png is not None:
        lines += [
            f'![input, ground truth, EDI, polynomial, ours at three times]({Path(png).name})',
            '',
        ]
    return '\n'.join(lines) + '\n'


def _figure(path: Path, samples, preds: dict[str, list[NDArray[np.float32]]], ours: str) -> None:
    import matplotlib

    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    # The sample where ours gains most over the blurry input is the most telling; pick
    # deterministically.
    gains = [
        float(np.mean(np.abs(s['sharp'] / 255.0 - s['blurry'][None] / 255.0))) for s in samples
    ]
    i = int(np.argmax(gains))
    s = samples[i]
    n = s['sharp'].shape[0]
    times = [0, n // 2, n - 1]
    poly = next((k for k in preds if 'poly' in k.lower()), None)
    columns = [('input (blurry)', None), ('ground truth', 'gt'), ('EDI', 'EDI')]
    if poly:
        columns.append((poly, poly))
    columns.append((ours, ours))
    fig, axes = plt.subplots(
        len(times), len(columns), figsize=(2.6 * len(columns), 2.1 * len(times))
    )
    for r, k in enumerate(times):
        for c, (title, key) in enumerate(columns):
            ax = axes[r, c]
            if key is None:
                image = s['blurry'] / 255.0
            elif key == 'gt':
                image = s['sharp'][k] / 255.0
            else:
                image = preds[key][i][k]
            ax.imshow(image, cmap='gray', vmin=0, vmax=1)
            ax.set_xticks([])
            ax.set_yticks([])
            if r == 0:
                ax.set_title(title, fontsize=9)
            if c == 0:
                ax.set_ylabel(f'frame {k + 1}/{n}', fontsize=9)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=90)
    plt.close(fig)
