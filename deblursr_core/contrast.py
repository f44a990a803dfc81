"""The contrast threshold as a model input: the event tensor in units of log intensity.

An event is a step of the log intensity by the pixel's contrast threshold c (ON: +c_on, OFF:
-c_off), so the same motion gives a sensor with c = 0.1 2.7 times the events of one with c = 0.27.
A network that sees raw counts has to assume one c; with ``ModelConfig.threshold_reference`` = r
> 0 it sees each polarity's counts times c / r instead: the log-intensity change divided by r,
the same tensor on any sensor (up to the quantization of the steps). r is the threshold of the
data the network was first trained on, so at c = r the tensor is the raw counts and weights
trained on counts start from where they were.

Where c comes from: a calibrated sensor's (ON, OFF) thresholds, or by default an estimate from
the frame and its events (``threshold.estimate_contrast_threshold``, EDI's criterion).
"""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from typing import Any, Union

import numpy as np
import torch

from deblursr_core import voxel_cpu
from deblursr_core.errors import InputError
from deblursr_core.voxel import BinnedEvents

__all__ = [
    'ThresholdTracker',
    'Thresholds',
    'check_thresholds',
    'make_threshold_aware',
    'scale_event_tensor',
]

# (ON, OFF) contrast thresholds in natural-log units of intensity
Thresholds = tuple[float, float]
ThresholdSpec = Union[None, float, Sequence[float]]  # noqa: UP007 (a runtime alias)


def _check_one(name: str, value: object) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise InputError(f'{name} must be a number (log-intensity units), got {value!r}')
    if not (math.isfinite(value) and value > 0):
        raise InputError(
            f'{name} must be a positive finite contrast threshold (log-intensity units, e.g. '
            f'0.1-0.5), got {value!r}'
        )
    return float(value)


def check_thresholds(spec: ThresholdSpec, name: str = 'contrast_threshold') -> Thresholds | None:
    """None (estimate per window), one threshold for both polarities, or (ON, OFF).

    Returns (c_on, c_off) or None; anything else is an InputError naming the value."""
    if spec is None:
        return None
    if isinstance(spec, (bool, str, bytes)):
        raise InputError(
            f'{name} must be a number (log-intensity units) or (on, off), got {spec!r}'
        )
    if isinstance(spec, (int, float)):
        c = _check_one(name, spec)
        return (c, c)
    try:
        values = list(spec)  # type: ignore[arg-type]
    except TypeError as error:
        raise InputError(
            f'{name} must be None (automatic), a number or (on, off), got {spec!r}'
        ) from error
    if len(values) == 1:
        c = _check_one(name, values[0])
        return (c, c)
    if len(values) != 2:
        raise InputError(f'{name} must be one threshold or two (on, off), got {len(values)}')
    return (_check_one(f'{name} (on)', values[0]), _check_one(f'{name} (off)', values[1]))


def scale_event_tensor(
    voxel: torch.Tensor | BinnedEvents, thresholds: torch.Tensor | Thresholds, reference: float
) -> torch.Tensor | BinnedEvents:
    """``voxel`` (B, 2m, H, W) or (2m, H, W) with channels [bin0+, bin0-, bin1+, ...], scaled in
    place: ON channels by c_on / reference, OFF channels by c_off / reference. ``thresholds``:
    (c_on, c_off) for all, or a (B, 2) tensor, one pair per sample. Returns ``voxel``; for
    ``BinnedEvents`` (not written out, immutable) a copy that carries the factors."""
    if not reference > 0:
        raise InputError(f'threshold reference must be > 0, got {reference!r}')
    if isinstance(thresholds, torch.Tensor) and thresholds.dim() == 2:
        if voxel.dim() != 4 or thresholds.shape != (voxel.shape[0], 2):
            raise InputError(
                f'thresholds must be (B, 2) for a (B, 2m, H, W) tensor, got '
                f'{tuple(thresholds.shape)} and {tuple(voxel.shape)}'
            )
        factors = (thresholds / reference).to(voxel.dtype)
        voxel[:, 0::2].mul_(factors[:, 0].view(-1, 1, 1, 1))
        voxel[:, 1::2].mul_(factors[:, 1].view(-1, 1, 1, 1))
        return voxel
    c_on, c_off = (float(v) for v in thresholds)
    # binned events carry the factors to the pass that reads them
    if isinstance(voxel, BinnedEvents):
        return voxel.scaled(_channel_factors(c_on, c_off, reference, voxel.shape[1]))
    pixel_last = _pixel_last_grid(voxel)
    if pixel_last is not None:  # the CPU inference's channels-last tensor: one compiled pass
        voxel_cpu.scale_channels(
            pixel_last, _channel_factors(c_on, c_off, reference, pixel_last.shape[1])
        )
        return voxel
    if c_on == c_off:
        return voxel.mul_(c_on / reference)
    # One pass in memory order with a factor per channel: multiplying the ON and the OFF
    # channels as two strided slices is two slow passes over a channels-last tensor.
    channels = voxel.shape[-3]
    factors = torch.tensor([c_on / reference, c_off / reference], dtype=voxel.dtype)
    factors = factors.repeat(channels // 2).to(voxel.device).view(channels, 1, 1)
    return voxel.mul_(factors)


def _channel_factors(c_on: float, c_off: float, reference: float, channels: int) -> np.ndarray:
    """The float32 factor of each of ``channels`` channels [ON, OFF, ON, ...]."""
    return np.tile(np.array([c_on, c_off], np.float32) / np.float32(reference), channels // 2)


def _pixel_last_grid(voxel: torch.Tensor) -> np.ndarray | None:
    """A (1, C, H, W) CPU float32 channels-last ``voxel`` with an even C as the (H * W, C) numpy
    view of its memory (None for any other tensor, or without numba)."""
    if (
        not voxel_cpu.AVAILABLE
        or voxel.device.type != 'cpu'
        or voxel.dtype != torch.float32
        or voxel.dim() != 4
        or voxel.shape[0] != 1
        or voxel.shape[1] % 2
        or voxel.requires_grad
        or not voxel.is_contiguous(memory_format=torch.channels_last)
    ):
        return None
    _, c, h, w = voxel.shape
    return voxel.permute(0, 2, 3, 1).numpy().reshape(h * w, c)


MIN_EVENTS_FOR_AN_ESTIMATE = 200  # fewer events than this: too little motion to tell c


class ThresholdTracker:
    """The automatic threshold smoothed over consecutive windows (a live camera's c does not
    change from frame to frame, its per-window estimate does).

    An exponential average of log c, of each polarity's: ``value = exp(smoothing *
    log(previous) + (1 - smoothing) * log(estimate))``; ``smoothing`` 0 = each window's own
    estimate. ``update`` takes one c or (c_on, c_off) and returns the same kind. A window with
    fewer than ``min_events`` events does not move it (with little motion every c explains the
    frame). ``interval`` N > 1: once it holds a value, only every N-th window is estimated
    (``due``) and the others take the value as it stands (``hold``): the estimate is about a
    quarter of the real-time model's window, the sensor's threshold does not change between
    windows. ``frame_noise``: the frame read noise estimated on the last estimated window (a
    Deblurrer with ``frame_noise='auto'``), which the held windows take too; ``reset`` clears
    both."""

    def __init__(
        self,
        smoothing: float = 0.0,
        min_events: int = MIN_EVENTS_FOR_AN_ESTIMATE,
        interval: int = 1,
    ):
        if isinstance(smoothing, bool) or not isinstance(smoothing, (int, float)):
            raise InputError(f'threshold smoothing must be a number in [0, 1), got {smoothing!r}')
        if not 0.0 <= smoothing < 1.0:
            raise InputError(f'threshold smoothing must be in [0, 1), got {smoothing!r}')
        if isinstance(interval, bool) or not isinstance(interval, int) or interval < 1:
            raise InputError(
                f'threshold interval must be a whole number of windows >= 1, got {interval!r}'
            )
        self.smoothing = float(smoothing)
        self.min_events = int(min_events)
        self.interval = interval
        self.pair: Thresholds | None = None
        self.updates = 0
        self._held = 0  # windows since the last estimate that took the value as it stood
        self.frame_noise: float | None = None

    def due(self) -> bool:
        """Whether this window needs its own estimate (always before the first value)."""
        return self.pair is None or self._held + 1 >= self.interval

    def hold(self) -> Thresholds:
        """The value as it stands, for a window that is not ``due``."""
        if self.pair is None:
            raise InputError('no threshold to hold yet: the first window must be estimated')
        self._held += 1
        return self.pair

    @property
    def value(self) -> float | None:
        """The smoothed threshold (the geometric mean of ON and OFF), None before any."""
        return None if self.pair is None else math.sqrt(self.pair[0] * self.pair[1])

    def update(self, estimate: float | Sequence[float], n_events: int) -> Any:
        """Fold in one window's estimate; returns the threshold(s) to use for that window."""
        single = isinstance(estimate, (int, float)) and not isinstance(estimate, bool)
        pair = check_thresholds(estimate, 'threshold estimate')
        if pair is None:
            raise InputError('threshold estimate must be a number or (on, off), got None')
        if n_events >= self.min_events:
            if self.pair is None:
                self.pair = pair
            else:
                a = self.smoothing
                self.pair = tuple(  # type: ignore[assignment]
                    math.exp(a * math.log(old) + (1 - a) * math.log(new))
                    for old, new in zip(self.pair, pair, strict=True)
                )
            self.updates += 1
        self._held = 0
        used = pair if self.pair is None else self.pair  # too few events: history, else this
        return math.sqrt(used[0] * used[1]) if single else used

    def reset(self) -> None:
        """Forget the history (a new recording, a restarted driver, another camera)."""
        self.pair, self.updates, self._held = None, 0, 0
        self.frame_noise = None


def make_threshold_aware(
    source: str | os.PathLike[str],
    out: str | os.PathLike[str],
    reference: float,
    frame_noise: float | str = 'auto',
    source_name: str | None = None,
) -> dict[str, Any]:
    """Write ``source``, a checkpoint trained on raw counts of a sensor with threshold
    ``reference``, as a threshold-aware one: the same weights, ``threshold_reference`` =
    ``reference``. At c = reference the two see the same tensor, so it renders as before there;
    at any other c it sees the log-intensity change instead of counts it would misread.
    ``source_name``: how the record names the source (default: its path). Returns the new
    checkpoint's metadata."""
    from deblursr_core.checkpoint import load_checkpoint, save_checkpoint
    from deblursr_core.errors import ConfigError
    from deblursr_core.frame_noise import check_frame_noise

    reference = _check_one('reference threshold', reference)
    net, cfg, meta = load_checkpoint(source)
    if cfg.threshold_reference > 0:
        raise ConfigError(
            f'{source} is threshold-aware already (threshold_reference '
            f'{cfg.threshold_reference}): nothing to convert'
        )
    record = {
        k: v
        for k, v in meta.items()
        if k in ('steps', 'wall_time_s', 'command', 'machine', 'init_from')
    }
    new_meta = {
        **meta,
        'frame_noise': check_frame_noise(frame_noise),
        'threshold_aware_from': {
            'checkpoint': source_name or str(source),
            'reference_threshold': reference,
            **record,
        },
    }
    save_checkpoint(out, net, cfg.replace(threshold_reference=reference), **new_meta)
    return new_meta
