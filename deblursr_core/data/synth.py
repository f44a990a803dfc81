"""One synthetic training/test sample: sharp frames, the blurry exposure mean, ground truth at the
paper's
14 timestamps, and the simulated events of the exposure (the paper's REDS protocol, Sec. 4 and
notes)."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from deblursr_core.data.scene import Scene
from deblursr_core.errors import ConfigError
from deblursr_core.events import slice_window
from deblursr_core.sim import EventSimulator, SimConfig

__all__ = ['REALISTIC_SENSOR', 'SampleConfig', 'gt_times_ns', 'make_sample']

# A DAVIS-like sensor: the calibrated mean threshold, 0.03 mismatch (the paper's REDS protocol),
# background
# activity, a few hot pixels and a refractory period.
REALISTIC_SENSOR = SimConfig(
    threshold_sigma=0.03,
    refractory_ns=100_000,
    noise_rate_hz=1.0,
    hot_pixel_fraction=0.001,
    hot_pixel_rate_hz=20.0,
)


@dataclass(frozen=True)
class SampleConfig:
    height: int = 96  # low-resolution sensor size
    width: int = 128
    n_frames: int = 14  # ground-truth frames per exposure (the paper's protocol)
    gt_fps: float = 120.0  # ground-truth frame rate: the exposure lasts n_frames / gt_fps
    internal_rate: int = (
        9  # rendered frames per ground-truth interval (>= 8x, as the paper's 960 fps)
    )
    warmup: float = (
        0.15  # simulated time before the exposure (share of it) so references are settled
    )
    read_noise: float = (
        0.01  # std of Gaussian read noise on the blurry frame, before 8-bit quantization
    )
    intensity_gain: float = 1.0  # the scene's brightness on the sensor: < 1 a dark exposure
    #                              (more read noise and noise events per signal), > 1 a bright
    #                              one (highlights clip at 1, as a saturated pixel does)
    hr_scale: int = 1  # > 1 also renders high-resolution ground truth (super-resolution split)
    max_objects: int = 3
    camera_speed: tuple[float, float] = (4.0, 24.0)  # px per exposure
    object_speed: tuple[float, float] = (8.0, 40.0)
    t0_ns: int = 1_000_000_000  # exposure start
    sensor: SimConfig = field(default_factory=lambda: REALISTIC_SENSOR)

    def __post_init__(self) -> None:
        if self.height < 8 or self.width < 8:
            raise ConfigError(f'sample size must be at least 8x8, got {self.height}x{self.width}')
        if not (np.isfinite(self.intensity_gain) and self.intensity_gain > 0):
            raise ConfigError(f'intensity_gain must be > 0, got {self.intensity_gain!r}')
        if not (np.isfinite(self.read_noise) and self.read_noise >= 0):
            raise ConfigError(f'read_noise must be >= 0, got {self.read_noise!r}')
        for name in ('camera_speed', 'object_speed'):
            low, high = getattr(self, name)
            if not (np.isfinite(low) and np.isfinite(high) and 0 <= low <= high):
                raise ConfigError(
                    f'{name} must be (low, high) pixels per exposure with 0 <= low <= high, '
                    f'got {getattr(self, name)!r}'
                )
        if self.internal_rate < 1 or self.n_frames < 2 or self.hr_scale < 1:
            raise ConfigError(
                'need internal_rate >= 1, n_frames >= 2, hr_scale >= 1; '
                f'got {self.internal_rate}, '
                f'{self.n_frames}, {self.hr_scale}'
            )

    @property
    def exposure_ns(self) -> int:
        return round(self.n_frames / self.gt_fps * 1e9)

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d['sensor'] = self.sensor.to_dict()
        return d

    @classmethod
    def from_dict(cls, values: dict[str, Any]) -> SampleConfig:
        values = dict(values)
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(values) - known)
        if unknown:
            raise ConfigError(
                f'unknown SampleConfig keys {unknown}: expected a subset of {sorted(known)}'
            )
        if 'sensor' in values:
            values['sensor'] = SimConfig.from_dict(values['sensor'])
        for key in ('camera_speed', 'object_speed'):
            if key in values:
                values[key] = tuple(values[key])
        return cls(**values)


def gt_times_ns(cfg: SampleConfig) -> NDArray[np.int64]:
    """Ground-truth times: centres of n equal sub-intervals of the exposure (they do not reach its
    ends)."""
    k = np.arange(cfg.n_frames, dtype=np.float64)
    return cfg.t0_ns + np.rint((k + 0.5) / cfg.n_frames * cfg.exposure_ns).astype(np.int64)


def _quantize(frames: NDArray[np.floating]) -> NDArray[np.uint8]:
    return np.clip(np.rint(np.asarray(frames) * 255.0), 0, 255).astype(np.uint8)


def make_sample(scene: Scene, cfg: SampleConfig, rng: np.random.Generator) -> dict[str, NDArray]:
    """Render, blur and simulate one exposure. Returns uint8 frames and EVENT_DTYPE events.

    Keys: blurry (H, W), sharp (N, H, W), sharp_hr (N, sH, sW) when hr_scale > 1, gt_t_ns (N,),
    exposure_ns (2,) = (t0, t1), events (inside [t0, t1]), contrast (2,) = the sensor's mean
    (ON, OFF) thresholds, read_noise () = the blurry frame's noise std.
    """
    gain = cfg.intensity_gain

    def render(u: float, factor: int = 1) -> NDArray[np.float32]:
        frame = scene.render(u, factor=factor)
        return frame if gain == 1.0 else np.minimum(frame * np.float32(gain), np.float32(1.0))

    n_int = cfg.n_frames * cfg.internal_rate
    n_warm = int(np.ceil(cfg.warmup * n_int))
    j = np.arange(-n_warm, n_int + 1)
    u = j / n_int  # exposure-normalized time of each internal frame, 0 .. 1 inclusive
    t0, t1 = cfg.t0_ns, cfg.t0_ns + cfg.exposure_ns
    t_int = t0 + np.rint(u * cfg.exposure_ns).astype(np.int64)
    frames = np.stack([render(float(x)) for x in u])  # (n_warm + n_int + 1, H, W)
    # Blurry frame: the exposure mean (trapezoidal rule over the internal frames), read noise, 8
    # bits.
    inside = frames[n_warm:]
    mean = (inside[1:-1].sum(0) + 0.5 * (inside[0] + inside[-1])) / n_int
    blurry = _quantize(mean + rng.normal(0.0, cfg.read_noise, mean.shape))
    sim = EventSimulator(cfg.height, cfg.width, cfg.sensor, rng)
    sim.reset(frames[0], int(t_int[0]))
    events = np.concatenate(
        [sim.step(f, int(t)) for f, t in zip(frames[1:], t_int[1:], strict=True)]
    )
    events = np.ascontiguousarray(slice_window(events, t0, t1))
    gt_t = gt_times_ns(cfg)
    gt_u = (gt_t - t0) / cfg.exposure_ns
    out = {
        'blurry': blurry,
        'sharp': _quantize(np.stack([render(float(x)) for x in gt_u])),
        'gt_t_ns': gt_t,
        'exposure_ns': np.array([t0, t1], dtype=np.int64),
        'events': events,
        'contrast': np.array([cfg.sensor.contrast_pos, cfg.sensor.contrast_neg], np.float32),
        'read_noise': np.float32(cfg.read_noise),
    }
    if cfg.hr_scale > 1:
        out['sharp_hr'] = _quantize(
            np.stack([render(float(x), factor=cfg.hr_scale) for x in gt_u])
        )
    return out
