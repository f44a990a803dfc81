"""Domain randomization: every training sample from its own simulated sensor, exposure and motion.

A model trained on one simulated sensor learns that sensor's constants: with one contrast
threshold in the data, each event means a fixed step of log intensity, and the model renders the
wrong amount of change on a camera whose threshold differs. ``Randomization`` draws, per sample,
what differs between real cameras and recordings: ON and OFF thresholds (not equal), per-pixel
mismatch, refractory period, background activity, hot pixels, leak events, read noise, exposure
level and duration, camera and object motion, and the scene (photographs or procedural
dead-leaves images, data/procedural.py). ``draw_sample`` turns one RNG stream into a
``SampleConfig`` and the scene's source names.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

import numpy as np

from deblursr_core.data.procedural import DEAD_LEAVES_PREFIX
from deblursr_core.data.synth import SampleConfig
from deblursr_core.errors import ConfigError
from deblursr_core.sim import SimConfig

__all__ = ['Randomization', 'draw_sample']


@dataclass(frozen=True)
class Randomization:
    """Ranges of the per-sample draws; (low, high) pairs. Log-uniform where a quantity spans
    decades (thresholds, rates, durations, speeds), uniform elsewhere."""

    contrast: tuple[float, float] = (0.08, 0.6)  # ON threshold, log-uniform
    on_off_spread: float = 0.25  # std of log(c_OFF / c_ON): real sensors' ON != OFF
    mismatch: tuple[float, float] = (0.0, 0.1)  # per-pixel threshold std (log units), uniform,
    #                                             at most 0.4 x the smaller mean threshold
    refractory_ms: tuple[float, float] = (0.0, 2.0)  # uniform
    noise_hz: tuple[float, float] = (0.01, 5.0)  # background activity per pixel, log-uniform
    hot_fraction: tuple[float, float] = (0.0, 0.002)  # uniform
    hot_rate_hz: tuple[float, float] = (5.0, 200.0)  # log-uniform
    leak_hz: tuple[float, float] = (0.01, 1.0)  # log-uniform, on half the sensors (else 0)
    read_noise: tuple[float, float] = (0.0, 0.03)  # blurry frame noise std, uniform
    gain: tuple[float, float] = (0.3, 1.4)  # scene brightness (dark to clipped), log-uniform
    exposure_ms: tuple[float, float] = (1.0, 100.0)  # log-uniform
    camera_px: tuple[float, float] = (0.5, 100.0)  # fastest camera blur per exposure, log-unif.
    object_px: tuple[float, float] = (0.5, 100.0)  # fastest object blur per exposure, log-unif.
    max_objects: int = 4  # 0..max_objects moving objects
    procedural_share: float = 0.6  # share of layers drawn from dead-leaves images
    procedural_images: int = 128  # distinct dead-leaves seeds

    def __post_init__(self) -> None:
        for field in dataclasses.fields(self):
            value = getattr(self, field.name)
            if isinstance(value, tuple):
                low, high = value
                if not (np.isfinite(low) and np.isfinite(high) and 0 <= low <= high):
                    raise ConfigError(
                        f'Randomization.{field.name} must be (low, high) with 0 <= low <= high, '
                        f'got {value!r}'
                    )
        if self.contrast[0] <= 0:
            raise ConfigError(f'Randomization.contrast must be > 0, got {self.contrast!r}')
        if not 0.0 <= self.procedural_share <= 1.0:
            raise ConfigError(f'procedural_share must be in [0, 1], got {self.procedural_share!r}')

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, values: dict[str, Any]) -> Randomization:
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(values) - known)
        if unknown:
            raise ConfigError(f'unknown Randomization keys {unknown}: expected {sorted(known)}')
        return cls(**{k: tuple(v) if isinstance(v, list) else v for k, v in values.items()})


def _log_uniform(rng: np.random.Generator, bounds: tuple[float, float]) -> float:
    low, high = bounds
    if low <= 0:
        return float(rng.uniform(low, high))
    return float(np.exp(rng.uniform(np.log(low), np.log(high))))


def draw_sample(
    rng: np.random.Generator,
    base: SampleConfig,
    ranges: Randomization,
    photographs: tuple[str, ...],
) -> tuple[SampleConfig, str, tuple[str, ...]]:
    """One sample's ``SampleConfig`` (``base`` with the drawn sensor, noise, exposure and motion)
    and its scene sources: (config, background, object sources)."""
    low, high = ranges.contrast
    c_on = _log_uniform(rng, ranges.contrast)
    c_off = float(np.clip(c_on * np.exp(rng.normal(0.0, ranges.on_off_spread)), low, high))
    mismatch = min(float(rng.uniform(*ranges.mismatch)), 0.4 * min(c_on, c_off))
    sensor = SimConfig(
        contrast_pos=c_on,
        contrast_neg=c_off,
        threshold_sigma=mismatch,
        refractory_ns=int(rng.uniform(*ranges.refractory_ms) * 1e6),
        noise_rate_hz=_log_uniform(rng, ranges.noise_hz),
        hot_pixel_fraction=float(rng.uniform(*ranges.hot_fraction)),
        hot_pixel_rate_hz=_log_uniform(rng, ranges.hot_rate_hz),
        leak_rate_hz=_log_uniform(rng, ranges.leak_hz) if rng.random() < 0.5 else 0.0,
    )
    exposure_s = _log_uniform(rng, ranges.exposure_ms) / 1e3
    camera = _log_uniform(rng, ranges.camera_px)
    objects = _log_uniform(rng, ranges.object_px)
    cfg = dataclasses.replace(
        base,
        sensor=sensor,
        read_noise=float(rng.uniform(*ranges.read_noise)),
        intensity_gain=_log_uniform(rng, ranges.gain),
        gt_fps=base.n_frames / exposure_s,
        camera_speed=(0.5 * camera, camera),
        object_speed=(0.5 * objects, objects),
        max_objects=int(rng.integers(0, ranges.max_objects + 1)),
    )

    def source() -> str:
        if not photographs or rng.random() < ranges.procedural_share:
            return f'{DEAD_LEAVES_PREFIX}{int(rng.integers(ranges.procedural_images))}'
        return photographs[int(rng.integers(len(photographs)))]

    background = source()
    return cfg, background, tuple(source() for _ in range(max(cfg.max_objects, 1)))
