"""Parameters of the ESIM-style event simulator, one frozen dataclass (defaults commented)."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

from deblursr_core.errors import ConfigError

__all__ = ['DEFAULT_CONTRAST_THRESHOLD', 'SimConfig']

# Calibrated on the real DAVIS346 recording (docs/DATA.md, "Real recordings", and
# deblursr_core/sim/calibrate.py): median over pixels of |delta log I| / |signed event count|
# between consecutive APS frames.
DEFAULT_CONTRAST_THRESHOLD = 0.27


@dataclass(frozen=True)
class SimConfig:
    """How the simulated sensor turns log-intensity changes into events.

    All thresholds are in natural-log units of ``I + eps``; rates are per pixel.
    """

    contrast_pos: float = DEFAULT_CONTRAST_THRESHOLD  # mean ON threshold c+
    contrast_neg: float = DEFAULT_CONTRAST_THRESHOLD  # mean OFF threshold c-
    threshold_sigma: float = 0.0  # std of the per-pixel threshold mismatch (absolute, log units)
    min_threshold: float = 0.01  # per-pixel thresholds are clipped below at this value
    eps: float = 0.01  # log(I + eps), as ESIM and the paper's REDS protocol
    refractory_ns: int = 0  # a pixel ignores crossings this long after its last event
    noise_rate_hz: float = 0.0  # background-activity events per pixel per second (random polarity)
    hot_pixel_fraction: float = 0.0  # share of pixels that fire at hot_pixel_rate_hz
    hot_pixel_rate_hz: float = 100.0  # rate of each hot pixel (events per second)
    leak_rate_hz: float = 0.0  # leak events per pixel per second: ON only (the DAVIS pixel's
    #                            reset switch leaks charge toward an ON crossing)

    def __post_init__(self) -> None:
        for name in ('contrast_pos', 'contrast_neg', 'min_threshold', 'eps'):
            value = getattr(self, name)
            if not value > 0:
                raise ConfigError(
                    f'SimConfig.{name} must be > 0, got {value!r}: pass a positive float'
                )
        for name in (
            'threshold_sigma', 'noise_rate_hz', 'hot_pixel_rate_hz', 'refractory_ns',
            'leak_rate_hz',
        ):  # fmt: skip
            value = getattr(self, name)
            if value < 0:
                raise ConfigError(
                    f'SimConfig.{name} must be >= 0, got {value!r}: pass 0 to disable it'
                )
        if not 0.0 <= self.hot_pixel_fraction <= 1.0:
            raise ConfigError(
                f'SimConfig.hot_pixel_fraction must be in [0, 1], got {self.hot_pixel_fraction!r}'
            )

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, values: dict[str, Any]) -> SimConfig:
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(values) - known)
        if unknown:
            raise ConfigError(
                f'unknown SimConfig keys {unknown}: expected a subset of {sorted(known)}'
            )
        return cls(**values)
