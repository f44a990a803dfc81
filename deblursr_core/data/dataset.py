"""The torch Dataset over generated (or converted) shards: random crops and flips for training, the
event tensor of the exposure, ground truth at normalized times tau in [-1, 1]."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from numpy.typing import NDArray
from torch.utils.data import Dataset

from deblursr_core.contrast import scale_event_tensor
from deblursr_core.data.shards import list_shards, read_meta, read_shard
from deblursr_core.errors import InputError
from deblursr_core.voxel import voxelize_events

__all__ = ['DeblurDataset', 'crop_events', 'flip_events', 'split_dirs']


def split_dirs(data: str | Path | Sequence[str | Path]) -> list[Path]:
    """One split directory or several as a list; a repeated one is an error (it would weight
    its samples twice without saying so)."""
    dirs = [Path(data)] if isinstance(data, (str, Path)) else [Path(d) for d in data]
    if not dirs:
        raise InputError('no training split given')
    resolved = [d.resolve() for d in dirs]
    if len(set(resolved)) != len(resolved):
        raise InputError(f'a training split is given twice: {[str(d) for d in dirs]}')
    return dirs


def crop_events(events: NDArray, y0: int, x0: int, height: int, width: int) -> NDArray:
    """Events inside the window [y0, y0+h) x [x0, x0+w), shifted to its origin (a copy)."""
    keep = (
        (events['x'] >= x0)
        & (events['x'] < x0 + width)
        & (events['y'] >= y0)
        & (events['y'] < y0 + height)
    )
    out = events[keep].copy()
    out['x'] -= x0
    out['y'] -= y0
    return out


def flip_events(
    events: NDArray, height: int, width: int, horizontal: bool, vertical: bool
) -> NDArray:
    out = events.copy()
    if horizontal:
        out['x'] = width - 1 - out['x']
    if vertical:
        out['y'] = height - 1 - out['y']
    return out


class DeblurDataset(Dataset):
    """All samples of one split directory or several (a training mix), held in memory.

    Each item: ``blurry`` (1, h, w), ``voxel`` (2m, h, w) raw counts, ``sharp`` (N, h, w), ``tau``
    (N,),
    all float32, plus ``sharp_hr`` (N, h*s, w*s) with ``hr=True`` and ``keypoints`` (n+1, h, w)
    with
    ``heuristic_segments=n``. With ``crop=(h, w)`` and ``augment`` a random crop and random flips
    are
    drawn from ``rng`` (training); without, the full frame (evaluation).
    """

    def __init__(
        self,
        split_dir: str | Path | Sequence[str | Path],
        bins: int = 13,
        voxel_mode: str = 'count',
        crop: tuple[int, int] | None = None,
        augment: bool = False,
        hr: bool = False,
        heuristic_segments: int | None = None,
        limit: int | None = None,
        threshold_reference: float = 0.0,
        threshold_jitter: bool = False,
        told_thresholds: str = 'jitter',
    ) -> None:
        self.samples: list[dict[str, Any]] = []
        # Each sample's (ON, OFF) thresholds where it does not record its own: its split's.
        self._split_contrast: list[tuple[float, float]] = []
        shards = [
            (shard, _split_contrast(split))
            for split in split_dirs(split_dir)
            for shard in list_shards(split)
        ]
        for shard, contrast in shards:
            shard_samples = read_shard(shard)
            self.samples.extend(shard_samples)
            self._split_contrast.extend([contrast] * len(shard_samples))
            if limit is not None and len(self.samples) >= limit:
                break
        if limit is not None:
            self.samples = self.samples[:limit]
        # the smallest sample of all the splits bounds the crop
        height = min(s['blurry'].shape[0] for s in self.samples)
        width = min(s['blurry'].shape[1] for s in self.samples)
        if crop is not None and (crop[0] > height or crop[1] > width):
            raise InputError(
                f'crop {crop} is larger than the samples ({height}, {width}): '
                'pass a smaller --crop'
            )
        if hr and any('sharp_hr' not in s for s in self.samples):
            raise InputError(
                f'{split_dir} has no high-resolution ground truth: '
                'generate it with `deblursr dataset --hr-scale 4`'
            )
        self.bins, self.voxel_mode, self.crop, self.augment = bins, voxel_mode, crop, augment
        self.hr, self.heuristic_segments = hr, heuristic_segments
        self.threshold_reference, self.threshold_jitter = threshold_reference, threshold_jitter
        if told_thresholds not in TOLD_THRESHOLDS:
            raise InputError(
                f'told_thresholds must be one of {TOLD_THRESHOLDS}, got {told_thresholds!r}'
            )
        self.told_thresholds = told_thresholds
        self._estimates: dict[int, NDArray[np.float64]] = {}  # the samples' automatic estimates
        self.rng = np.random.default_rng(0)

    def __len__(self) -> int:
        return len(self.samples)

    @property
    def hr_scale(self) -> int:
        s = self.samples[0]
        return s['sharp_hr'].shape[-1] // s['sharp'].shape[-1] if 'sharp_hr' in s else 1

    def __getitem__(self, index: int) -> dict[str, torch.Tensor]:
        return self.item(index, self.rng)

    def item(self, index: int, rng: np.random.Generator) -> dict[str, torch.Tensor]:
        """Sample ``index`` with its crop and flips drawn from ``rng`` (the trainer passes a
        per-step RNG)."""
        s = self.samples[index]
        blurry = s['blurry'].astype(np.float32) / 255.0
        sharp = s['sharp'].astype(np.float32) / 255.0
        events = s['events']
        height, width = blurry.shape
        y0 = x0 = 0
        if self.crop is not None:
            ch, cw = self.crop
            y0 = int(rng.integers(0, height - ch + 1))
            x0 = int(rng.integers(0, width - cw + 1))
            blurry, sharp = (
                blurry[y0 : y0 + ch, x0 : x0 + cw],
                sharp[:, y0 : y0 + ch, x0 : x0 + cw],
            )
            events = crop_events(events, y0, x0, ch, cw)
            height, width = ch, cw
        flip_h = flip_v = False
        if self.augment:
            flip_h, flip_v = bool(rng.random() < 0.5), bool(rng.random() < 0.5)
            events = flip_events(events, height, width, flip_h, flip_v)
        t0, t1 = (int(v) for v in s['exposure_ns'])
        tau = 2.0 * (s['gt_t_ns'].astype(np.float64) - t0) / (t1 - t0) - 1.0
        contrast = np.asarray(s.get('contrast', self._split_contrast[index]), dtype=np.float64)
        voxel = torch.from_numpy(
            voxelize_events(events, t0, t1, height, width, self.bins, self.voxel_mode)
        )
        thresholds = contrast.copy()
        if self.threshold_jitter:
            estimate = self.estimate(index) if self.told_thresholds == 'estimate' else None
            thresholds = _jitter_thresholds(thresholds, rng, estimate)
        if self.threshold_reference > 0:
            scale_event_tensor(voxel, tuple(thresholds), self.threshold_reference)
        item = {
            'blurry': _flip(blurry[None], flip_h, flip_v),
            'sharp': _flip(sharp, flip_h, flip_v),
            'voxel': voxel,
            'tau': torch.from_numpy(tau.astype(np.float32)),
            'thresholds': torch.from_numpy(thresholds.astype(np.float32)),
            'contrast': torch.from_numpy(contrast.astype(np.float32)),
        }
        if self.hr:
            scale = self.hr_scale
            hr = s['sharp_hr'].astype(np.float32) / 255.0
            hr = hr[:, y0 * scale : (y0 + height) * scale, x0 * scale : (x0 + width) * scale]
            item['sharp_hr'] = _flip(hr, flip_h, flip_v)
        if self.heuristic_segments is not None:
            from deblursr_core.spiking import heuristic_keypoints

            item['keypoints'] = torch.from_numpy(
                heuristic_keypoints(events, t0, t1, height, width, self.heuristic_segments)
            )
        return item

    def estimate(self, index: int) -> NDArray[np.float64]:
        """Sample ``index``'s automatic (ON, OFF) estimate from its whole frame and events, as the
        models make it in use (threshold.estimate_thresholds; computed once)."""
        if index not in self._estimates:
            from deblursr_core.deblurrer import prepare_inputs
            from deblursr_core.threshold import estimate_thresholds

            s = self.samples[index]
            frame, window, (t0, t1) = prepare_inputs(
                s['blurry'], s['events'], tuple(int(v) for v in s['exposure_ns'])
            )
            self._estimates[index] = np.asarray(
                estimate_thresholds(frame, window, t0, t1), dtype=np.float64
            )
        return self._estimates[index]

    def raw(self, index: int) -> dict[str, Any]:
        """The stored sample (uint8 frames, events, times), for baselines that take events
        directly."""
        return self.samples[index]


AUTO_SHARE = 0.5  # share of training items that see one threshold for both polarities
AUTO_JITTER = 0.12  # log-std of the error of an automatic estimate (about 15 % seen on EDI's)
CALIBRATED_JITTER = 0.03  # log-std of a calibrated sensor's threshold error


# What the automatic share of training items is told: 'jitter', the truth with an estimate's
# typical error (one c, off by AUTO_JITTER); 'estimate', the sample's own automatic estimate, so
# the model meets the estimator's actual errors, biases included (it reads c low where events
# are dense: docs/RESULTS.md).
TOLD_THRESHOLDS = ('jitter', 'estimate')


def _jitter_thresholds(
    contrast: NDArray[np.float64],
    rng: np.random.Generator,
    estimate: NDArray[np.float64] | None = None,
) -> NDArray:
    """The thresholds the network is told in training: like an automatic estimate (``estimate``
    where given, else one c for both polarities, off by ~12 %) or like a calibration (each
    polarity, off by ~3 %), so the model is trained on the errors it meets in use."""
    if rng.random() < AUTO_SHARE:
        if estimate is not None:
            return np.asarray(estimate, dtype=np.float64).copy()
        common = float(np.sqrt(contrast[0] * contrast[1]))
        return np.full(2, common * np.exp(rng.normal(0.0, AUTO_JITTER)))
    return contrast * np.exp(rng.normal(0.0, CALIBRATED_JITTER, 2))


def _split_contrast(split_dir: str | Path) -> tuple[float, float]:
    """The (ON, OFF) thresholds of a split whose samples do not record their own (older splits,
    converted recordings): its meta.json's sensor, else the simulator's default."""
    from deblursr_core.sim.config import DEFAULT_CONTRAST_THRESHOLD

    try:
        sensor = read_meta(split_dir).get('sample_config', {}).get('sensor', {})
    except InputError:
        sensor = {}
    return (
        float(sensor.get('contrast_pos', DEFAULT_CONTRAST_THRESHOLD)),
        float(sensor.get('contrast_neg', DEFAULT_CONTRAST_THRESHOLD)),
    )


def _flip(array: NDArray[np.float32], horizontal: bool, vertical: bool) -> torch.Tensor:
    if horizontal:
        array = array[..., ::-1]
    if vertical:
        array = array[..., ::-1, :]
    return torch.from_numpy(np.ascontiguousarray(array))
