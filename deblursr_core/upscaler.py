"""A plain learned single-image upscaler: the sanity row of the super-resolution table.

Event-based super-resolution has to beat what a learned upscaler makes of the deblurred frames
without the events; this is that upscaler. ESPCN (Shi et al., CVPR 2016, "Real-Time Single Image
and Video Super-Resolution Using an Efficient Sub-Pixel Convolutional Neural Network"): 5x5, 3x3
and 3x3 convolutions on the low-resolution frame, the last with scale^2 channels rearranged into
the high-resolution grid (pixel shuffle). Two choices of ours: ReLU instead of tanh, and the
output is a residual on the bicubic upsampling (the last layer starts at zero, so an untrained
upscaler is bicubic, and training can only move away from it where the data says so).

It is trained (``deblursr train-upscaler``) on the frames of a super-resolution split against
their high-resolution ground truth: by default the split's sharp low-resolution frames, or, with
``input_model``, the frames that deblurring model renders at the input size from each sample's
blurry frame and events, the frames it is applied to (``deblursr evaluate --sr-upscaled``), so it
also learns what of the model's errors bicubic would only enlarge.
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from numpy.typing import NDArray
from torch import nn

from deblursr_core.errors import ConfigError, InputError

__all__ = ['FORMAT', 'Upscaler', 'load_upscaler', 'train_upscaler', 'upscale_frames']

FORMAT = 'deblursr-upscaler-v1'


class Upscaler(nn.Module):
    """(B, 1, H, W) in [0, 1] -> (B, 1, s H, s W): bicubic + a learned residual."""

    def __init__(self, scale: int, channels: int = 32) -> None:
        super().__init__()
        if not isinstance(scale, int) or scale < 2:
            raise ConfigError(f'upscaler scale must be an integer >= 2, got {scale!r}')
        if not isinstance(channels, int) or channels < 1:
            raise ConfigError(f'upscaler channels must be a positive integer, got {channels!r}')
        self.scale, self.channels = scale, channels
        self.conv1 = nn.Conv2d(1, channels, 5, padding=2)
        self.conv2 = nn.Conv2d(channels, channels, 3, padding=1)
        self.conv3 = nn.Conv2d(channels, scale * scale, 3, padding=1)
        nn.init.zeros_(self.conv3.weight)
        nn.init.zeros_(self.conv3.bias)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if x.dim() != 4 or x.shape[1] != 1:
            raise InputError(f'the upscaler takes (B, 1, H, W) frames, got {tuple(x.shape)}')
        base = F.interpolate(x, scale_factor=self.scale, mode='bicubic', align_corners=False)
        residual = self.conv3(torch.relu(self.conv2(torch.relu(self.conv1(x)))))
        return base + F.pixel_shuffle(residual, self.scale)


def upscale_frames(upscaler: Upscaler, frames: NDArray[np.float32]) -> NDArray[np.float32]:
    """(N, H, W) frames -> (N, s H, s W), clipped to [0, 1]."""
    device = next(upscaler.parameters()).device
    with torch.inference_mode():
        x = torch.from_numpy(np.ascontiguousarray(frames, np.float32))[:, None].to(device)
        return upscaler(x)[:, 0].clamp_(0.0, 1.0).cpu().numpy()


def load_upscaler(path: str | Path, device: str | torch.device = 'cpu') -> Upscaler:
    try:
        ckpt = torch.load(Path(path), map_location='cpu', weights_only=True)
    except FileNotFoundError:
        raise InputError(f'no upscaler checkpoint at {path}') from None
    if not isinstance(ckpt, dict) or ckpt.get('format') != FORMAT:
        raise InputError(f'{path} is not an upscaler checkpoint (format {FORMAT!r})')
    net = Upscaler(int(ckpt['scale']), int(ckpt['channels']))
    net.load_state_dict(ckpt['state_dict'])
    net.meta = ckpt.get('meta', {})
    return net.eval().to(device)


def _frame_pairs(
    split_dir: str | Path, input_model: Any = None
) -> tuple[NDArray[np.float32], NDArray[np.uint8], int]:
    """Every low-resolution frame of a super-resolution split, in [0, 1] (the sharp ground truth,
    or ``input_model``'s deblurred frames at the ground truth's times), and its high-resolution
    ground truth: (F, h, w) float32, (F, s h, s w) uint8, and s."""
    from deblursr_core.data.shards import list_shards, read_shard

    low, high = [], []
    for shard in list_shards(split_dir):
        for sample in read_shard(shard):
            if 'sharp_hr' not in sample:
                raise InputError(
                    f'{split_dir} has no high-resolution ground truth (make it with '
                    '`deblursr dataset --hr-scale S`)'
                )
            if input_model is None:
                low.append(sample['sharp'].astype(np.float32) / 255.0)
            else:
                exposure = tuple(int(t) for t in sample['exposure_ns'])
                blurry = sample['blurry'].astype(np.float32) / 255.0
                times = sample['gt_t_ns'].astype(np.int64)
                low.append(input_model.deblur(blurry, sample['events'], exposure, times, scale=1))
            high.append(sample['sharp_hr'])
    if not low:
        raise InputError(f'no samples in {split_dir}')
    lo, hi = np.concatenate(low), np.concatenate(high)
    scale = hi.shape[-1] // lo.shape[-1]
    if scale < 2 or hi.shape[-2:] != (lo.shape[-2] * scale, lo.shape[-1] * scale):
        raise InputError(
            f'{split_dir}: ground truth {hi.shape[-2:]} is not a multiple of {lo.shape[-2:]}'
        )
    return lo, hi, scale


def train_upscaler(
    data: str | Path,
    out: str | Path,
    steps: int = 3000,
    batch_size: int = 16,
    crop: int = 32,
    lr: float = 1e-3,
    channels: int = 32,
    seed: int = 0,
    log_every: int = 100,
    input_model: str | None = None,
) -> dict[str, Any]:
    """Train on ``data``'s frame pairs (random crops of ``crop`` low-resolution pixels, random
    flips; MSE, Adam, the lr halved at 50 % and 75 % of the steps); ``input_model``: a
    ``Deblurrer.load`` name or checkpoint whose deblurred frames are the inputs (default: the
    sharp frames). Writes ``out`` (the checkpoint) and ``out`` with ``.log.csv``; returns the
    checkpoint's meta."""
    if steps < 1 or batch_size < 1 or crop < 4 or not lr > 0:
        raise ConfigError(
            f'steps, batch size >= 1, crop >= 4 and lr > 0, got {steps}, {batch_size}, {crop}, {lr}'
        )
    deblurrer = None
    if input_model is not None:
        from deblursr_core.deblurrer import Deblurrer

        deblurrer = Deblurrer.load(input_model)
    low, high, scale = _frame_pairs(data, deblurrer)
    if crop > min(low.shape[-2:]):
        raise ConfigError(f'crop {crop} is larger than the frames {low.shape[-2:]}')
    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    net = Upscaler(scale, channels)
    opt = torch.optim.Adam(net.parameters(), lr=lr)
    sched = torch.optim.lr_scheduler.MultiStepLR(opt, [steps // 2, 3 * steps // 4], 0.5)
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    log_path = out.with_suffix('.log.csv')
    log = log_path.open('w')
    log.write('step,loss,elapsed_s\n')
    start = time.perf_counter()
    h, w = low.shape[-2:]
    for step in range(1, steps + 1):
        idx = rng.integers(0, low.shape[0], batch_size)
        ys, xs = (
            rng.integers(0, h - crop + 1, batch_size),
            rng.integers(0, w - crop + 1, batch_size),
        )
        lo = np.stack(
            [low[i, y : y + crop, x : x + crop] for i, y, x in zip(idx, ys, xs, strict=True)]
        )
        hi = np.stack(
            [
                high[i, y * scale : (y + crop) * scale, x * scale : (x + crop) * scale]
                for i, y, x in zip(idx, ys, xs, strict=True)
            ]
        )
        if rng.random() < 0.5:
            lo, hi = lo[..., ::-1], hi[..., ::-1]
        if rng.random() < 0.5:
            lo, hi = lo[:, ::-1], hi[:, ::-1]
        x_t = torch.from_numpy(np.ascontiguousarray(lo, np.float32))[:, None]
        y_t = torch.from_numpy(np.ascontiguousarray(hi, np.float32) / 255.0)[:, None]
        loss = F.mse_loss(net(x_t), y_t)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        sched.step()
        if step % log_every == 0 or step == steps:
            log.write(f'{step},{loss.item():.6g},{time.perf_counter() - start:.1f}\n')
            log.flush()
    log.close()
    meta = {
        'data': str(data),
        'input_model': input_model,
        'frames': int(low.shape[0]),
        'steps': steps,
        'batch_size': batch_size,
        'crop': crop,
        'lr': lr,
        'seed': seed,
        'elapsed_s': round(time.perf_counter() - start, 1),
        'threads': torch.get_num_threads(),
    }
    torch.save(
        {
            'format': FORMAT,
            'scale': scale,
            'channels': channels,
            'state_dict': net.state_dict(),
            'meta': meta,
        },
        out,
    )
    out.with_suffix('.json').write_text(json.dumps(meta, indent=2) + '\n')
    return meta
