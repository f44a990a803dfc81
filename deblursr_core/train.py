"""Training: L1 over all ground-truth frames, Adam with the paper's step schedule scaled to the
budget,
random crops and flips, CSV/JSON logs, checkpoints every K steps with exact resume, and
data-parallel
training on PyTorch's own engine (DDP under ``torchrun``; gloo on CPUs, NCCL on GPUs).

Exact resume needs no saved RNG streams: the batch of step s on rank r is drawn from
``default_rng([seed, r, s])``, so a resumed run draws the same crops as an uninterrupted one.
"""

from __future__ import annotations

import csv
import dataclasses
import gc
import json
import os
import platform
import shutil
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.distributed as dist
import torch.nn.functional as F
from torch.optim.swa_utils import AveragedModel, get_ema_multi_avg_fn
from tqdm import tqdm

from deblursr_core.checkpoint import load_checkpoint, save_checkpoint
from deblursr_core.data.dataset import DeblurDataset, split_dirs
from deblursr_core.data.shards import read_meta
from deblursr_core.errors import ConfigError, InputError
from deblursr_core.network.build import build_network
from deblursr_core.network.config import ModelConfig
from deblursr_core.network.model import autocast_dtype_for

__all__ = ['TrainConfig', 'lr_at', 'model_config_for', 'train']

STATE_NAME = 'state.pt'  # optimizer + model + step: what --resume reads
MODEL_NAME = 'model.pt'  # the inference checkpoint (save_checkpoint), loadable by Deblurrer


@dataclass(frozen=True)
class TrainConfig:
    data: str | tuple[str, ...]  # split directory (shards), or several: their samples pooled
    out: str  # run directory
    preset: str = 'fast'
    model_overrides: tuple[tuple[str, Any], ...] = ()  # ablation switches: (field, value) pairs
    steps: int = 1000  # the budget in optimizer steps
    max_minutes: float | None = None  # hard stop on wall time (the schedule still follows steps)
    batch_size: int = 4  # per process
    crop: tuple[int, int] = (64, 64)
    frames_per_sample: int = 0  # > 0: each step supervises this many of each sample's ground-
    #                             truth frames, drawn at random (0: all); a network that runs
    #                             once per timestamp (eSL-Net) then costs this many passes
    lr: float = 1e-4  # the paper's Adam learning rate
    milestones: tuple[float, ...] = (
        0.4,
        0.8,
    )  # lr halved here: the paper's epochs 20 and 40 of 50
    warmup: int = 0  # steps of linear lr warmup from lr / warmup: a fine-tuning stage's fresh Adam
    #                  moves every weight by about lr a step from its first step on, off the
    #                  minimum the stage starts from (docs/RESULTS.md)
    hr_supervision: bool = False  # super-resolution: add the L1 on high-resolution ground truth
    lr_supervision: bool = True  # the L1 on low-resolution ground truth
    checkpoint_every: int = 200
    keep_checkpoints: bool = (
        False  # also keep model_step<N>.pt at every checkpoint (budget comparisons)
    )
    log_every: int = 10
    seed: int = 0
    device: str = 'auto'  # 'auto': CUDA when present (the local rank's GPU under torchrun)
    threads: int | None = None  # torch CPU threads per process
    progress: bool = True
    loss: str = 'l1'  # 'l1' (the paper's), 'mse' or 'psnr' (minus the mean PSNR per frame, the
    #                   tables' metric; psnr_loss): fine-tuning phases
    precision: str = 'fp32'  # 'bf16': backbone and head under bfloat16 autocast (PRECISIONS)
    ema: float = 0.0  # > 0: also keep an exponential moving average of the weights with this
    #                   decay (e.g. 0.999) and write it as model.pt, the inference checkpoint
    told_thresholds: str = 'jitter'  # what a threshold-aware model's items are told in place
    #                                  of an automatic estimate: 'jitter' (the truth with an
    #                                  estimate's typical error) or 'estimate' (the sample's own
    #                                  automatic estimate, its biases included; DeblurDataset)
    init: str | None = None  # start from these weights ('fast', 'default' or a checkpoint path):
    #                          fine-tuning, with a fresh optimizer and schedule; the checkpoint's
    #                          model config must be the run's (preset + overrides)

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d['model_overrides'] = [list(kv) for kv in self.model_overrides]
        d['crop'] = list(self.crop)
        d['milestones'] = list(self.milestones)
        return d


def model_config_for(cfg: TrainConfig) -> ModelConfig:
    return ModelConfig.preset(cfg.preset, **dict(cfg.model_overrides))


def lr_at(cfg: TrainConfig, step: int) -> float:
    """The paper's schedule on a budget of ``cfg.steps``: halved at each milestone fraction, after
    ``cfg.warmup`` steps of linear warmup."""
    passed = sum(step >= round(m * cfg.steps) for m in cfg.milestones)
    warm = min(1.0, (step + 1) / cfg.warmup) if cfg.warmup > 0 else 1.0
    return cfg.lr * 0.5**passed * warm


def _setup_distributed(cfg: TrainConfig) -> tuple[int, int, torch.device]:
    world = int(os.environ.get('WORLD_SIZE', '1'))
    rank = int(os.environ.get('RANK', '0'))
    local_rank = int(os.environ.get('LOCAL_RANK', '0'))
    want_cuda = cfg.device == 'cuda' or (cfg.device == 'auto' and torch.cuda.is_available())
    if want_cuda:
        device = torch.device('cuda', local_rank)
        torch.cuda.set_device(device)
    else:
        device = torch.device('cpu' if cfg.device == 'auto' else cfg.device)
    if world > 1 and not dist.is_initialized():
        dist.init_process_group(backend='nccl' if device.type == 'cuda' else 'gloo')
    return rank, world, device


def _batch(ds: DeblurDataset, cfg: TrainConfig, rank: int, step: int) -> dict[str, torch.Tensor]:
    rng = np.random.default_rng([cfg.seed, rank, step])
    indices = rng.integers(0, len(ds), size=cfg.batch_size)
    items = [ds.item(int(i), rng) for i in indices]
    batch = {k: torch.stack([it[k] for it in items]) for k in items[0]}
    n = batch['tau'].shape[1]
    if 0 < cfg.frames_per_sample < n:
        # drawn after the items, from the same per-step stream: resume stays exact
        picks = np.stack(
            [np.sort(rng.choice(n, cfg.frames_per_sample, replace=False)) for _ in indices]
        )
        index = torch.from_numpy(picks)
        for key in ('tau', 'sharp', 'sharp_hr'):
            if key in batch:
                value = batch[key]
                gather = index.view(*index.shape, *([1] * (value.dim() - 2)))
                batch[key] = value.gather(1, gather.expand(-1, -1, *value.shape[2:]))
    return batch


PSNR_EPS = 1.0 / (12 * 255.0**2)  # an 8-bit level's quantization noise: no frame's MSE is below it


def psnr_loss(pred: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Minus the mean PSNR over frames, in dB (the tables' metric: PSNR per frame, averaged, here
    on [0, 1] floats): 10 log10 of each (batch, time) frame's MSE, averaged. Against MSE over the
    batch it weights each frame by 1 / its MSE, so frames already close count as much per dB as
    the rest do."""
    mse = (pred - target).square().flatten(2).mean(-1)
    return 10.0 * torch.log10(mse + PSNR_EPS).mean()


LOSSES = {'l1': F.l1_loss, 'mse': F.mse_loss, 'psnr': psnr_loss}


def _loss(
    model: torch.nn.Module, batch: dict[str, torch.Tensor], cfg: TrainConfig, scale: int
) -> torch.Tensor:
    keypoints = batch.get('keypoints')
    criterion = LOSSES[cfg.loss]
    terms = []
    if cfg.lr_supervision:
        pred = model(batch['blurry'], batch['voxel'], batch['tau'], 1, keypoints)
        terms.append(criterion(pred, batch['sharp']))
    if cfg.hr_supervision:
        pred_hr = model(batch['blurry'], batch['voxel'], batch['tau'], scale, keypoints)
        terms.append(criterion(pred_hr, batch['sharp_hr']))
    return sum(terms)


# ModelConfig fields a fine-tune (--init) may change: they change what the network is given or how
# its training gradient flows, not the shapes of its weights (e.g. count -> bilinear event voxels).
# sr_scale: a deblurring checkpoint (sr_scale 1) starts a super-resolution model of the same
# design, its residuals on the finer grid at zero (_super_resolution_weights). backbone_scale: a
# sub-pixel model starts one on a coarser backbone grid (_coarser_grid_weights).
INIT_MAY_CHANGE = (
    'voxel_mode',
    'keypoint_softness',
    'threshold_reference',
    'sr_scale',
    'backbone_scale',
)


def _super_resolution_weights(
    state: dict[str, torch.Tensor], source: ModelConfig, target: ModelConfig, name: str
) -> dict[str, torch.Tensor]:
    """The weights of a deblurring sub-pixel model (sr_scale 1) for a super-resolution one:
    every layer as it is, and the head's residuals on the finer grid (``head.fine``) at zero, so
    the new model starts as the old one with its parameters interpolated to the finer grid."""
    if source.sr_scale != 1 or target.head_grid != 'subpixel':
        raise ConfigError(
            f'--init {name}: only a sub-pixel deblurring checkpoint (sr_scale 1) starts a '
            f'super-resolution model, this one has sr_scale {source.sr_scale} and the run '
            f'head_grid {target.head_grid!r}'
        )
    fresh = build_network(target).state_dict()  # head.fine is zero-initialized
    return {**state, **{k: v for k, v in fresh.items() if k.startswith('head.fine.')}}


def _coarser_grid_weights(
    state: dict[str, torch.Tensor], source: ModelConfig, target: ModelConfig, name: str
) -> dict[str, torch.Tensor]:
    """The weights of a sub-pixel model whose backbone pixel covers s x s output pixels for one
    whose backbone pixel covers S x S (S a multiple of s): the backbone as it is (its input is
    the same means, over larger blocks), the head's layers as they are but the two that read
    and write the sub-pixel positions. Output pixel (Y, X) of an S x S block is read and written
    with the weights of position (Y % s, X % s) of the s x s block, its input weight divided by
    (S / s)^2: at the start each S x S block renders the mean of its s x s blocks' raw
    parameters, each pixel with its own frame value and (through the renderer) its own slopes."""
    s, big = source.backbone_scale, target.backbone_scale
    if source.head_grid != 'subpixel' or target.head_grid != 'subpixel' or big % s:
        raise ConfigError(
            f'--init {name}: a backbone_scale {s} checkpoint starts only a sub-pixel model whose '
            f'backbone_scale is a multiple of it, not {big} (head_grid {target.head_grid!r})'
        )
    positions = torch.arange(big)
    old = ((positions[:, None] % s) * s + positions[None, :] % s).reshape(-1)  # (S*S,)
    state = dict(state)
    w_in = state['head.inputs.weight']  # (hidden, s*s*C, 1, 1)
    c = w_in.shape[1] // (s * s)
    w_in = w_in.reshape(w_in.shape[0], s * s, c, 1, 1)[:, old] / (big // s) ** 2
    state['head.inputs.weight'] = w_in.reshape(w_in.shape[0], big * big * c, 1, 1)
    for key in ('head.out.weight', 'head.out.bias'):
        w = state[key]  # (s*s*P, hidden, 1, 1) / (s*s*P,)
        p = w.shape[0] // (s * s)
        state[key] = w.reshape(s * s, p, *w.shape[1:])[old].reshape(big * big * p, *w.shape[1:])
    return state


# what a fine-tune's record (meta['init_from']) keeps of the checkpoint it started from: its own
# training record, chained, and where a threshold-aware conversion made its weights from
INIT_RECORD = (
    'steps',
    'wall_time_s',
    'command',
    'machine',
    'init_from',
    'frame_noise',
    'threshold_aware_from',
)


def _init_weights(name: str, model: torch.nn.Module, model_cfg: ModelConfig) -> dict[str, Any]:
    """Copy the weights of a checkpoint ('fast'/'default': the shipped ones) into ``model``."""
    from deblursr_core.deblurrer import MODELS_DIR, SHIPPED_MODELS

    path = MODELS_DIR / SHIPPED_MODELS[name] if name in SHIPPED_MODELS else Path(name)
    source, source_cfg, meta = load_checkpoint(path, device=torch.device('cpu'))
    theirs, ours = source_cfg.to_dict(), model_cfg.to_dict()
    diff = {k: (theirs[k], ours[k]) for k in ours if theirs[k] != ours[k]}
    if set(diff) - set(INIT_MAY_CHANGE):
        raise ConfigError(
            f"--init {name}: its model config differs from this run's (checkpoint, run): {diff}; "
            'train with the same --preset and --set values (only '
            f'{", ".join(INIT_MAY_CHANGE)} may differ)'
        )
    if source_cfg.threshold_reference > 0 and model_cfg.threshold_reference == 0:
        # The same weights, trained on raw counts again: exact at the reference threshold, and
        # no longer correct at any other: what the threshold input was made to end. A preset's
        # default of 0 did this to a fine-tune that forgot --set (its test split looked better).
        raise ConfigError(
            f'--init {name}: the checkpoint is threshold-aware (threshold_reference '
            f'{source_cfg.threshold_reference:g}) and this run would train it on raw counts; '
            f'add --set threshold_reference={source_cfg.threshold_reference:g}'
        )
    state = source.state_dict()
    if 'backbone_scale' in diff:
        state = _coarser_grid_weights(state, source_cfg, model_cfg, name)
    if 'sr_scale' in diff:
        state = _super_resolution_weights(state, source_cfg, model_cfg, name)
    model.load_state_dict(state)
    record = {k: v for k, v in meta.items() if k in INIT_RECORD}
    changed = {k: {'checkpoint': a, 'run': b} for k, (a, b) in diff.items()}
    # a shipped model is named by its place in the package, not this machine's path to it
    where = f'deblursr_core/models/{SHIPPED_MODELS[name]}' if name in SHIPPED_MODELS else str(path)
    return {'checkpoint': where, **record, **({'changed': changed} if changed else {})}


def _load_state(
    path: Path,
    model: torch.nn.Module,
    opt: torch.optim.Optimizer,
    ema: AveragedModel | None = None,
) -> dict[str, Any]:
    state = torch.load(path, map_location='cpu', weights_only=True)
    model.load_state_dict(state['model'])
    opt.load_state_dict(state['optimizer'])
    if ema is not None:
        if 'ema' not in state:
            raise ConfigError(f'{path} holds no weight average: resume without --ema')
        ema.load_state_dict(state['ema'])
    return state


def train(
    cfg: TrainConfig,
    resume: bool = False,
    command: str | None = None,
    stop_after: int | None = None,
) -> dict[str, Any]:
    """Run (or resume) training; returns the summary also written to ``out/summary.json``.

    ``stop_after`` ends the run (with a checkpoint) at that step of the ``cfg.steps`` schedule, to
    split a budget over several runs; ``resume`` continues from ``out/state.pt`` exactly.
    """
    if cfg.steps < 1 or cfg.batch_size < 1:
        raise ConfigError(
            f'steps and batch_size must be >= 1, got {cfg.steps} and {cfg.batch_size}'
        )
    fps = cfg.frames_per_sample
    if isinstance(fps, bool) or not isinstance(fps, int) or fps < 0:
        raise ConfigError(f'frames_per_sample must be an integer >= 0 (0: all), got {fps!r}')
    if not (cfg.lr_supervision or cfg.hr_supervision):
        raise ConfigError('nothing to learn from: enable lr_supervision and/or hr_supervision')
    if cfg.loss not in LOSSES:
        raise ConfigError(f'loss must be one of {sorted(LOSSES)}, got {cfg.loss!r}')
    if isinstance(cfg.warmup, bool) or not isinstance(cfg.warmup, int) or cfg.warmup < 0:
        raise ConfigError(f'warmup must be a number of steps >= 0, got {cfg.warmup!r}')
    autocast_dtype = autocast_dtype_for(cfg.precision)
    if not 0.0 <= cfg.ema < 1.0:
        raise ConfigError(f'ema must be a decay in [0, 1), got {cfg.ema}')
    if cfg.threads:
        torch.set_num_threads(cfg.threads)
    rank, world, device = _setup_distributed(cfg)
    model_cfg = model_config_for(cfg)
    heuristic = model_cfg.n_segments if model_cfg.keypoints == 'heuristic' else None
    ds = DeblurDataset(
        cfg.data,
        bins=model_cfg.bins,
        voxel_mode=model_cfg.voxel_mode,
        crop=cfg.crop,
        augment=True,
        hr=cfg.hr_supervision,
        heuristic_segments=heuristic,
        threshold_reference=model_cfg.threshold_reference,
        threshold_jitter=model_cfg.threshold_reference > 0,
        told_thresholds=cfg.told_thresholds,
    )
    torch.manual_seed(cfg.seed)
    model = build_network(model_cfg).to(device)
    model.autocast_dtype = autocast_dtype
    opt = torch.optim.Adam(model.parameters(), lr=cfg.lr)
    out = Path(cfg.out)
    start_step, elapsed_before = 0, 0.0
    # What the weights started from (the checkpoint's own record), kept in model.pt: a
    # fine-tuned model's card can state its whole training.
    # On --resume the state's weights then replace these; the record stays.
    init_meta = _init_weights(cfg.init, model, model_cfg) if cfg.init else None
    # Written into every model.pt: the training frames' read noise (Deblurrer then keeps it out
    # of the sharp frames) and, for a fine-tune, the record of what it started from. A fine-tune
    # of a checkpoint that estimates the noise per frame ('auto', the shipped ones) keeps doing
    # so: its users' cameras are not the training split's one noise level.
    record: dict[str, Any] = {'frame_noise': _frame_noise(cfg.data)}
    if init_meta:
        record['init_from'] = init_meta
        if init_meta.get('frame_noise') == 'auto':
            record['frame_noise'] = 'auto'
    # The weights' moving average (torch's own AveragedModel), updated after every step.
    ema = (
        AveragedModel(model, multi_avg_fn=get_ema_multi_avg_fn(cfg.ema), use_buffers=True)
        if cfg.ema > 0
        else None
    )
    if resume and (out / STATE_NAME).exists():
        state = _load_state(out / STATE_NAME, model, opt, ema)
        start_step, elapsed_before = int(state['step']), float(state['elapsed_s'])
    net: torch.nn.Module = model
    if world > 1:
        net = torch.nn.parallel.DistributedDataParallel(
            model, device_ids=[device.index] if device.type == 'cuda' else None
        )
    is_main = rank == 0
    if is_main:
        out.mkdir(parents=True, exist_ok=True)
        (out / 'train_config.json').write_text(json.dumps(cfg.to_dict(), indent=2) + '\n')
    log_path = out / 'log.csv'
    log_file = None
    if is_main:
        new = not (resume and log_path.exists())
        if not new:
            _truncate_log(log_path, start_step)
        log_file = open(log_path, 'w' if new else 'a', newline='')
        writer = csv.writer(log_file)
        if new:
            writer.writerow(['step', 'loss', 'lr', 'elapsed_s', 'samples_per_s'])
    scale = ds.hr_scale
    t_start = time.monotonic()
    bar = tqdm(
        total=cfg.steps, initial=start_step, disable=not (cfg.progress and is_main), desc='train'
    )
    losses: list[float] = []
    step = start_step
    net.train()
    last = cfg.steps if stop_after is None else min(stop_after, cfg.steps)
    while step < last:
        elapsed = elapsed_before + time.monotonic() - t_start
        if cfg.max_minutes is not None and elapsed > 60.0 * cfg.max_minutes:
            break
        for group in opt.param_groups:
            group['lr'] = lr_at(cfg, step)
        batch = {k: v.to(device) for k, v in _batch(ds, cfg, rank, step).items()}
        loss = _loss(net, batch, cfg, scale)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        if ema is not None:
            ema.update_parameters(model)
        step += 1
        value = float(loss.detach())
        if world > 1:
            reduced = torch.tensor([value], device=device)
            dist.all_reduce(reduced)
            value = float(reduced) / world
        losses.append(value)
        bar.update(1)
        bar.set_postfix(loss=f'{value:.4f}')
        if is_main and (step % cfg.log_every == 0 or step == cfg.steps):
            elapsed = elapsed_before + time.monotonic() - t_start
            rate = (
                (step - start_step)
                * cfg.batch_size
                * world
                / max(time.monotonic() - t_start, 1e-9)
            )
            writer.writerow(
                [
                    step,
                    f'{value:.6f}',
                    f'{lr_at(cfg, step - 1):.3g}',
                    f'{elapsed:.1f}',
                    f'{rate:.2f}',
                ]
            )
            log_file.flush()
        if is_main and step % cfg.checkpoint_every == 0:
            _save(
                out,
                model,
                opt,
                model_cfg,
                cfg,
                step,
                elapsed_before + time.monotonic() - t_start,
                command,
                ema,
                record,
            )
    bar.close()
    elapsed = elapsed_before + time.monotonic() - t_start
    # Every rank reports a checksum of its weights: under DDP they must agree.
    checksum = float(sum(p.detach().double().sum() for p in model.parameters()))
    summary: dict[str, Any] = {'rank': rank, 'world_size': world, 'weights_checksum': checksum}
    if is_main:
        _save(out, model, opt, model_cfg, cfg, step, elapsed, command, ema, record)
        log_file.close()
        summary.update(
            {
                'steps': step,
                'elapsed_s': round(elapsed, 1),
                'parameters': model.parameter_count,
                'final_loss': losses[-1] if losses else None,
                'losses': losses,
                'machine': _machine(device),
            }
        )
        (out / 'summary.json').write_text(json.dumps({**summary, 'losses': None}, indent=2) + '\n')
    if world > 1:
        # DDP's reducer holds the process group: free it first, so that destroy_process_group
        # really tears the group down now, while the interpreter is whole, and not at exit.
        del net
        gc.collect()
        dist.barrier()
        dist.destroy_process_group()
    return summary


def _truncate_log(path: Path, step: int) -> None:
    """Drop log rows after ``step`` (written after the last checkpoint, before an interruption)."""
    rows = list(csv.reader(path.open()))
    kept = [rows[0]] + [r for r in rows[1:] if r and int(r[0]) <= step]
    with path.open('w', newline='') as f:
        csv.writer(f).writerows(kept)


def _machine(device: torch.device) -> str:
    if device.type == 'cuda':
        return torch.cuda.get_device_name(device)
    cpu = platform.processor() or platform.machine()
    return f'{cpu} CPU, {os.cpu_count()} cores, torch {torch.get_num_threads()} threads'


def _frame_noise(data: str | tuple[str, ...]) -> float | str:
    """The read-noise std of the training frames (synthetic splits record it; 0 if not), or
    'auto' where it differs per sample (a randomized split, or splits of different noise):
    estimated per frame in use."""
    levels = {_split_frame_noise(split) for split in split_dirs(data)}
    return levels.pop() if len(levels) == 1 else 'auto'


def _split_frame_noise(split: Path) -> float | str:
    try:
        meta = read_meta(split)
    except InputError:
        return 0.0
    if meta.get('randomization'):
        return 'auto'
    noise = meta.get('sample_config', {}).get('read_noise', 0.0)
    return float(noise) if isinstance(noise, (int, float)) else 0.0


def _save(out, model, opt, model_cfg, cfg, step, elapsed, command, ema=None, record=None) -> None:
    state = {
        'model': model.state_dict(),
        'optimizer': opt.state_dict(),
        'step': step,
        'elapsed_s': elapsed,
    }
    if ema is not None:
        state['ema'] = ema.state_dict()
    tmp = out / (STATE_NAME + '.tmp')
    torch.save(state, tmp)
    os.replace(tmp, out / STATE_NAME)
    save_checkpoint(
        out / MODEL_NAME,
        ema.module if ema is not None else model,  # the average is the inference model
        model_cfg,
        steps=step,
        wall_time_s=round(elapsed, 1),
        train_config=cfg.to_dict(),
        command=command or ' '.join(sys.argv),
        machine=_machine(next(model.parameters()).device),
        **(record or {}),
    )
    if cfg.keep_checkpoints:
        shutil.copyfile(out / MODEL_NAME, out / f'model_step{step}.pt')
