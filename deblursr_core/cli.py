"""The ``deblursr`` console script: ``simulate``, ``dataset``, ``train``, ``threshold-aware``,
``train-upscaler`` and ``evaluate``."""

from __future__ import annotations

import argparse
import ast
import json
import os
import shlex
import sys
from pathlib import Path
from typing import Any

import numpy as np

from deblursr_core.allocator import tune_allocator

__all__ = ['main']


def _sim_args(p: argparse.ArgumentParser) -> None:
    from deblursr_core.sim import SimConfig

    d = SimConfig()
    g = p.add_argument_group('sensor (event simulator)')
    g.add_argument(
        '--contrast',
        type=float,
        default=d.contrast_pos,
        help='mean contrast threshold (log units)',
    )
    g.add_argument(
        '--threshold-sigma', type=float, default=None, help='per-pixel threshold mismatch std'
    )
    g.add_argument(
        '--noise-rate', type=float, default=None, help='background events per pixel per second'
    )
    g.add_argument(
        '--refractory-us', type=float, default=None, help='refractory period in microseconds'
    )
    g.add_argument('--hot-pixel-fraction', type=float, default=None)
    g.add_argument(
        '--hot-pixel-rate', type=float, default=None, help='events per second of a hot pixel'
    )


def _sim_config(args: argparse.Namespace, base: Any) -> Any:
    changes: dict[str, Any] = {'contrast_pos': args.contrast, 'contrast_neg': args.contrast}
    for arg, field in (
        ('threshold_sigma', 'threshold_sigma'),
        ('noise_rate', 'noise_rate_hz'),
        ('hot_pixel_fraction', 'hot_pixel_fraction'),
        ('hot_pixel_rate', 'hot_pixel_rate_hz'),
    ):
        if getattr(args, arg) is not None:
            changes[field] = getattr(args, arg)
    if args.refractory_us is not None:
        changes['refractory_ns'] = round(args.refractory_us * 1000)
    return type(base).from_dict({**base.to_dict(), **changes})


def _cmd_simulate(args: argparse.Namespace) -> int:
    from deblursr_core.sim import SimConfig, simulate_events

    with np.load(args.frames) as z:
        frames = z['frames'].astype(np.float32)
        t_ns = z['t_ns'].astype(np.int64)
    if frames.max() > 1.0:
        frames = frames / 255.0
    cfg = _sim_config(args, SimConfig())
    events = simulate_events(frames, t_ns, cfg, rng=args.seed)
    np.savez(args.out, events=events, height=frames.shape[1], width=frames.shape[2])
    print(f'{len(events)} events ({np.mean(events["p"] > 0):.0%} ON) -> {args.out}')
    return 0


def _cmd_dataset(args: argparse.Namespace) -> int:
    from deblursr_core.data import REALISTIC_SENSOR, SampleConfig, generate_split

    if args.from_hqf:
        from deblursr_core.data.hqf import convert_hqf

        out = convert_hqf(args.from_hqf, args.out, n_frames=args.frames)
        print(f'real data -> {out}')
        return 0

    motion = {
        key: tuple(value)
        for key, value in (
            ('camera_speed', args.camera_speed),
            ('object_speed', args.object_speed),
        )
        if value is not None
    }
    cfg = SampleConfig(
        height=args.height,
        width=args.width,
        n_frames=args.frames,
        internal_rate=args.internal_rate,
        hr_scale=args.hr_scale,
        read_noise=args.read_noise,
        **motion,
        sensor=_sim_config(args, REALISTIC_SENSOR),
    )
    randomize = None
    if args.randomize:
        from deblursr_core.data.randomize import Randomization

        randomize = Randomization()
    from deblursr_core.grid import parse_size

    sizes = tuple(parse_size(text) for text in args.sizes)
    for split, n in (('train', args.train), ('test', args.test)):
        if n > 0:
            path = generate_split(
                Path(args.out) / split,
                split,
                n,
                cfg,
                seed=args.seed,
                shard_size=args.shard_size,
                randomize=randomize,
                sizes=sizes,
            )
            print(f'{split}: {n} samples -> {path}')
    return 0


def _parse_override(text: str) -> tuple[str, Any]:
    key, sep, value = text.partition('=')
    if not sep:
        raise argparse.ArgumentTypeError(f'expected KEY=VALUE, got {text!r}')
    try:
        parsed = ast.literal_eval(value)
    except (ValueError, SyntaxError):
        parsed = value
    return key.strip(), parsed


def _cmd_train(args: argparse.Namespace) -> int:
    from deblursr_core.train import TrainConfig, train

    overrides = list(args.set or [])
    for flag, key, value in (
        ('no_ak', 'keypoints', 'heuristic'),
        ('no_in', 'normalization', 'none'),
        ('no_ks', 'kernel_size', 1),
    ):
        if getattr(args, flag):
            overrides.append((key, value))
    if args.representation:
        overrides.append(('representation', args.representation))
    cfg = TrainConfig(
        data=args.data[0] if len(args.data) == 1 else tuple(args.data),
        out=args.out,
        preset=args.preset,
        model_overrides=tuple(overrides),
        steps=args.steps,
        max_minutes=args.max_minutes,
        batch_size=args.batch_size,
        crop=(args.crop[0], args.crop[-1]),
        frames_per_sample=args.frames_per_sample,
        lr=args.lr,
        warmup=args.warmup,
        precision=args.precision,
        hr_supervision=args.hr_supervision,
        lr_supervision=not args.no_lr_supervision,
        checkpoint_every=args.checkpoint_every,
        keep_checkpoints=args.keep_checkpoints,
        log_every=args.log_every,
        seed=args.seed,
        device=args.device,
        threads=args.threads,
        progress=not args.no_progress,
        init=args.init,
        told_thresholds=args.told_thresholds,
        loss=args.loss,
        ema=args.ema,
    )
    command = args.command_text or 'deblursr ' + ' '.join(shlex.quote(a) for a in args.argv)
    summary = train(cfg, resume=args.resume, command=command, stop_after=args.stop_after)
    if summary.get('steps') is not None:
        print(json.dumps({k: v for k, v in summary.items() if k != 'losses'}))
    if summary['world_size'] > 1:
        # Under torchrun every file is written and the process group is gone; end here, without
        # the interpreter's teardown. There, gloo's C++ threads can meet destroyed objects and
        # abort the process ("terminate called without an active exception"), which torchrun
        # reports as a failed job after a good training (CI once; here 1 of 40 runs with both
        # cores kept busy, 0 of 45 beside two trainings; 0 of 80 busy with this exit).
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(0)
    return 0


def _cmd_threshold_aware(args: argparse.Namespace) -> int:
    from deblursr_core.contrast import make_threshold_aware

    frame_noise = args.frame_noise if args.frame_noise == 'auto' else float(args.frame_noise)
    make_threshold_aware(args.source, args.out, args.reference, frame_noise, args.source_name)
    print(f'{args.source} -> {args.out}: threshold-aware, reference threshold {args.reference}')
    return 0


def _cmd_train_upscaler(args: argparse.Namespace) -> int:
    import torch

    from deblursr_core.upscaler import train_upscaler

    torch.set_num_threads(args.threads)
    meta = train_upscaler(
        args.data,
        args.out,
        steps=args.steps,
        batch_size=args.batch_size,
        crop=args.crop,
        lr=args.lr,
        channels=args.channels,
        seed=args.seed,
        input_model=args.input_model,
    )
    print(f'{args.out}: {meta["steps"]} steps on {meta["frames"]} frames, {meta["elapsed_s"]} s')
    return 0


def _cmd_evaluate(args: argparse.Namespace) -> int:
    from deblursr_core.evaluate import run_evaluation

    run_evaluation(args)
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog='deblursr', description=__doc__)
    sub = parser.add_subparsers(dest='cmd', required=True)

    p = sub.add_parser(
        'simulate', help='events from sharp frames (an .npz with frames (T,H,W) and t_ns (T,))'
    )
    p.add_argument('--frames', required=True)
    p.add_argument('--out', required=True)
    p.add_argument('--seed', type=int, default=0)
    _sim_args(p)
    p.set_defaults(func=_cmd_simulate)

    p = sub.add_parser('dataset', help='generate the synthetic train/test splits as shards')
    p.add_argument('--out', required=True, help='directory; train/ and test/ are written inside')
    p.add_argument('--train', type=int, default=640, help='training samples')
    p.add_argument('--test', type=int, default=48, help='test samples')
    p.add_argument('--height', type=int, default=96)
    p.add_argument('--width', type=int, default=128)
    p.add_argument('--frames', type=int, default=14, help='ground-truth frames per exposure')
    p.add_argument(
        '--internal-rate', type=int, default=9, help='rendered frames per ground-truth interval'
    )
    p.add_argument(
        '--hr-scale', type=int, default=1, help='also write high-resolution ground truth (x s)'
    )
    p.add_argument('--read-noise', type=float, default=0.01)
    p.add_argument(
        '--camera-speed',
        type=float,
        nargs=2,
        metavar=('LOW', 'HIGH'),
        default=None,
        help='range of the camera blur, pixels per exposure (default: 4 24)',
    )
    p.add_argument(
        '--object-speed',
        type=float,
        nargs=2,
        metavar=('LOW', 'HIGH'),
        default=None,
        help="range of the moving objects' blur, pixels per exposure (default: 8 40)",
    )
    p.add_argument('--seed', type=int, default=0)
    p.add_argument('--shard-size', type=int, default=64)
    p.add_argument(
        '--randomize',
        action='store_true',
        help="draw every sample's sensor (ON/OFF thresholds, mismatch, noise, refractory, leak), "
        'read noise, brightness, exposure time, motion and scene (photographs and procedural '
        'dead-leaves images) at random (deblursr_core/data/randomize.py); the sensor options '
        'below are then ignored',
    )
    p.add_argument(
        '--sizes',
        nargs='+',
        default=[],
        metavar='HxW',
        help='frame sizes of the shards in turn (one size per shard), e.g. 96x128 128x176; '
        'default: --height x --width',
    )
    p.add_argument(
        '--from-hqf',
        nargs='+',
        default=None,
        metavar='H5',
        help='convert HQF-style HDF5 recordings instead (blocks of --frames frames); for bags '
        'with frames and events: python -m deblursr_ros.bag_dataset',
    )
    _sim_args(p)
    p.set_defaults(func=_cmd_dataset, threshold_sigma=None)

    p = sub.add_parser('train', help='train a model (DDP under torchrun)')
    p.add_argument(
        '--data',
        required=True,
        nargs='+',
        metavar='DIR',
        help='training split directory, or several: their samples are pooled (a mix of conditions)',
    )
    p.add_argument('--out', required=True, help='run directory (log.csv, state.pt, model.pt)')
    p.add_argument(
        '--preset',
        default='fast',
        help="ModelConfig preset: 'paper', 'base', 'mid', 'fast' or 'esl' (the eSL-Net baseline)",
    )
    p.add_argument(
        '--representation',
        choices=('spike', 'poly', 'esl'),
        default=None,
        help="'spike' (DeblurSR), 'poly' (the E-CIR-style polynomial head) or 'esl' (the eSL-Net "
        'baseline; --preset esl has its sizes)',
    )
    p.add_argument(
        '--no-ak', action='store_true', help='ablation: heuristic keypoints from event times'
    )
    p.add_argument('--no-in', action='store_true', help='ablation: no integral normalization')
    p.add_argument('--no-ks', action='store_true', help='ablation: kernel size 1')
    p.add_argument(
        '--set',
        type=_parse_override,
        action='append',
        metavar='KEY=VALUE',
        help='any other ModelConfig field, e.g. --set feature_dim=64',
    )
    p.add_argument('--steps', type=int, default=1000)
    p.add_argument('--max-minutes', type=float, default=None)
    p.add_argument('--batch-size', type=int, default=4)
    p.add_argument('--crop', type=int, nargs='+', default=[64, 64], help='H [W]')
    p.add_argument(
        '--frames-per-sample',
        type=int,
        default=0,
        help="supervise this many of each sample's ground-truth frames per step, drawn at random "
        '(0: all); eSL-Net runs once per frame, so this sets its cost',
    )
    p.add_argument('--lr', type=float, default=1e-4)
    p.add_argument(
        '--warmup',
        type=int,
        default=0,
        help='steps of linear lr warmup (for fine-tuning stages: a fresh Adam at full lr first '
        'moves the weights off the minimum they start from)',
    )
    p.add_argument(
        '--precision',
        choices=('fp32', 'bf16'),
        default='fp32',
        help="'bf16': the backbone and head under bfloat16 autocast (weights, optimizer and the "
        'rendering stay float32); faster on CPUs with AMX or AVX512-BF16 and on recent GPUs',
    )
    p.add_argument(
        '--hr-supervision', action='store_true', help='super-resolution: loss on HR ground truth'
    )
    p.add_argument(
        '--no-lr-supervision',
        action='store_true',
        help='with --hr-supervision: no loss on the low-resolution ground truth (a model with '
        'sr_scale > 1 renders its own scale only)',
    )
    p.add_argument('--checkpoint-every', type=int, default=200)
    p.add_argument(
        '--keep-checkpoints', action='store_true', help='keep model_step<N>.pt at each checkpoint'
    )
    p.add_argument('--log-every', type=int, default=10)
    p.add_argument('--seed', type=int, default=0)
    p.add_argument('--device', default='auto')
    p.add_argument('--threads', type=int, default=None)
    p.add_argument('--resume', action='store_true', help='continue exactly from OUT/state.pt')
    p.add_argument(
        '--loss',
        choices=('l1', 'mse', 'psnr'),
        default='l1',
        help="'l1' (the paper's), 'mse', or 'psnr' (minus the mean PSNR per frame, the tables' "
        'metric): the last two for fine-tuning phases',
    )
    p.add_argument(
        '--ema',
        type=float,
        default=0.0,
        help='keep a moving average of the weights with this decay (e.g. 0.999); model.pt is '
        'the average',
    )
    p.add_argument(
        '--told-thresholds',
        choices=('jitter', 'estimate'),
        default='jitter',
        help='threshold-aware models: what the half of the items that stand for an automatic '
        "estimate are told: 'jitter' (the true threshold with an estimate's typical error) or "
        "'estimate' (each sample's own automatic estimate, the estimator's biases included)",
    )
    p.add_argument(
        '--init',
        default=None,
        help="start from these weights ('fast', 'default' or a checkpoint): fine-tuning, with "
        'a fresh optimizer and schedule; use the same --preset and --set as the checkpoint '
        '(voxel_mode and keypoint_softness may differ)',
    )
    p.add_argument(
        '--stop-after', type=int, default=None, help='stop (with a checkpoint) at this step'
    )
    p.add_argument('--no-progress', action='store_true')
    p.add_argument('--command-text', default=None, help=argparse.SUPPRESS)
    p.set_defaults(func=_cmd_train)

    p = sub.add_parser(
        'threshold-aware',
        help='make a checkpoint trained on raw counts of one sensor take the threshold as input',
    )
    p.add_argument('source', help='checkpoint trained on raw event counts')
    p.add_argument('out', help='the threshold-aware checkpoint to write')
    p.add_argument(
        '--reference',
        type=float,
        required=True,
        help="the contrast threshold of the source's training data (0.27 for the project's plain "
        'synthetic splits)',
    )
    p.add_argument(
        '--frame-noise',
        default='auto',
        help="the normalization's read-noise record: 'auto' (estimated per frame) or a number",
    )
    p.add_argument(
        '--source-name',
        default=None,
        help='how the new record names the source (default: its path)',
    )
    p.set_defaults(func=_cmd_threshold_aware)

    p = sub.add_parser(
        'train-upscaler',
        help='train the single-image upscaler (the super-resolution sanity row) on the sharp '
        'frames of a super-resolution split',
    )
    p.add_argument('--data', required=True, help='a split made with --hr-scale S')
    p.add_argument('--out', required=True, help='the checkpoint to write (.pt)')
    p.add_argument('--steps', type=int, default=3000)
    p.add_argument('--batch-size', type=int, default=16)
    p.add_argument('--crop', type=int, default=32, help='low-resolution crop size')
    p.add_argument('--lr', type=float, default=1e-3)
    p.add_argument('--channels', type=int, default=32)
    p.add_argument(
        '--input-model',
        default=None,
        help="train on this model's deblurred frames (a shipped name or a checkpoint) instead of "
        'the sharp ones: the frames the upscaler is applied to',
    )
    p.add_argument('--seed', type=int, default=0)
    p.add_argument('--threads', type=int, default=1)
    p.set_defaults(func=_cmd_train_upscaler)

    p = sub.add_parser('evaluate', help="the paper's tables on a test split")
    from deblursr_core.evaluate import add_arguments

    add_arguments(p)
    p.set_defaults(func=_cmd_evaluate)
    return parser


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    args = build_parser().parse_args(argv)
    tune_allocator()  # training steps and deblurs reuse their tensors' memory (allocator.py)
    args.argv = argv
    return int(args.func(args) or 0)


if __name__ == '__main__':
    sys.exit(main())
