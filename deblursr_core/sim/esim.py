"""ESIM-style event simulator (Rebecq et al., CoRL 2018), vectorized over pixels.

Between two consecutive frames the log intensity ``log(I + eps)`` of each pixel is taken as linear
in time;
every crossing of the pixel's reference level +- its threshold emits one event at the interpolated
crossing
time and moves the reference by one threshold. Per-pixel threshold mismatch, background noise, hot
pixels
and a refractory period are parameters (``SimConfig``).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from deblursr_core.errors import InputError
from deblursr_core.events import EVENT_DTYPE
from deblursr_core.sim.config import SimConfig
from deblursr_core.sim.noise import apply_refractory, sample_noise_events

__all__ = ['EventSimulator', 'simulate_events']


class EventSimulator:
    """A stateful sensor of ``height x width`` pixels; feed it frames in time order.

    ``reset(frame, t_ns)`` sets the reference levels from a first frame; each ``step(frame, t_ns)``
    returns the events in ``(t_prev, t_ns]``, sorted by time (EVENT_DTYPE).
    """

    def __init__(
        self,
        height: int,
        width: int,
        config: SimConfig | None = None,
        rng: np.random.Generator | int | None = None,
    ) -> None:
        if height <= 0 or width <= 0:
            raise InputError(f'sensor size must be positive, got {height}x{width}')
        self.height, self.width = int(height), int(width)
        self.config = config if config is not None else SimConfig()
        self.rng = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)
        n_pix = self.height * self.width
        cfg = self.config
        # Per-pixel thresholds, drawn once per sensor: c ~ N(c_mean, sigma), clipped at
        # min_threshold.
        self.c_pos = self._draw_thresholds(cfg.contrast_pos, n_pix)
        self.c_neg = self._draw_thresholds(cfg.contrast_neg, n_pix)
        n_hot = round(cfg.hot_pixel_fraction * n_pix)
        self.hot_pixels = np.sort(self.rng.choice(n_pix, size=n_hot, replace=False)).astype(
            np.int64
        )
        self._ref: NDArray[np.float64] | None = None
        self._log: NDArray[np.float64] | None = None
        self._t_ns: int | None = None
        self._last_event_ns = np.full(n_pix, np.iinfo(np.int64).min // 2, dtype=np.int64)

    def _draw_thresholds(self, mean: float, n_pix: int) -> NDArray[np.float64]:
        cfg = self.config
        if cfg.threshold_sigma == 0:
            return np.full(n_pix, mean, dtype=np.float64)
        c = self.rng.normal(mean, cfg.threshold_sigma, size=n_pix)
        return np.maximum(c, cfg.min_threshold)

    def log_intensity(self, frame: NDArray[np.floating]) -> NDArray[np.float64]:
        frame = np.asarray(frame, dtype=np.float64)
        if frame.shape != (self.height, self.width):
            raise InputError(
                f'frame of shape {frame.shape} given to a {self.height}x{self.width} sensor: '
                'pass (H, W) intensities in [0, 1]'
            )
        return np.log(np.clip(frame, 0.0, None) + self.config.eps).ravel()

    def reset(self, frame: NDArray[np.floating], t_ns: int) -> None:
        self._log = self.log_intensity(frame)
        self._ref = self._log.copy()
        self._t_ns = int(t_ns)
        self._last_event_ns[:] = np.iinfo(np.int64).min // 2

    def step(self, frame: NDArray[np.floating], t_ns: int) -> NDArray[np.void]:
        if self._ref is None or self._log is None or self._t_ns is None:
            raise RuntimeError(
                'EventSimulator.step() before reset(): call reset(first_frame, t_ns)'
            )
        t_ns = int(t_ns)
        if t_ns <= self._t_ns:
            raise InputError(
                f'frame time {t_ns} ns is not after the previous frame at {self._t_ns} ns: '
                'feed frames in increasing time order'
            )
        new_log = self.log_intensity(frame)
        pix, t = self._crossings(self._log, new_log, self._t_ns, t_ns)
        pol = np.where(new_log[pix] > self._log[pix], 1, -1).astype(np.int8)
        noise_pix, noise_t, noise_p = sample_noise_events(
            self.rng,
            self.height * self.width,
            self.hot_pixels,
            self._t_ns,
            t_ns,
            self.config.noise_rate_hz,
            self.config.hot_pixel_rate_hz,
            self.config.leak_rate_hz,
        )
        pix = np.concatenate([pix, noise_pix])
        t = np.concatenate([t, noise_t])
        pol = np.concatenate([pol, noise_p])
        order = np.lexsort((pix, t))
        pix, t, pol = pix[order], t[order], pol[order]
        if self.config.refractory_ns > 0:
            keep = apply_refractory(pix, t, self._last_event_ns, self.config.refractory_ns)
            pix, t, pol = pix[keep], t[keep], pol[keep]
        if len(pix):
            # Events are sorted by time, so the last write per pixel is its latest event.
            self._last_event_ns[pix] = t
        self._log, self._t_ns = new_log, t_ns
        return _pack(pix, t, pol, self.width)

    def _crossings(
        self, a: NDArray[np.float64], b: NDArray[np.float64], ta_ns: int, tb_ns: int
    ) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
        """Threshold crossings of the linear ramp a -> b; updates the reference levels in place.

        Invariant kept per pixel: ref - c_neg < log I < ref + c_pos, so each crossing level lies
        in (a, b].
        """
        ref = self._ref
        assert ref is not None
        up = b > ref
        c = np.where(up, self.c_pos, self.c_neg)
        n = np.floor(np.abs(b - ref) / c).astype(np.int64)
        idx = np.flatnonzero(n)
        counts = n[idx]
        total = int(counts.sum())
        sign = np.where(up, 1.0, -1.0)
        if total:
            pix = np.repeat(idx, counts)
            # j = 1..n_p for each pixel p: the j-th crossing level ref + sign * j * c.
            starts = np.repeat(np.cumsum(counts) - counts, counts)
            j = np.arange(total, dtype=np.int64) - starts + 1
            level = ref[pix] + sign[pix] * j * c[pix]
            ramp = b[pix] - a[pix]
            # ramp == 0 only where rounding put b exactly on a level: the crossing is at the frame.
            safe = np.where(ramp == 0, 1.0, ramp)
            frac = np.where(ramp == 0, 1.0, np.clip((level - a[pix]) / safe, 0.0, 1.0))
            t = ta_ns + np.rint(frac * (tb_ns - ta_ns)).astype(np.int64)
            t = np.maximum(t, ta_ns + 1)  # the interval is (ta, tb]
        else:
            pix = np.zeros(0, dtype=np.int64)
            t = np.zeros(0, dtype=np.int64)
        ref += sign * n * c
        return pix, t


def _pack(
    pix: NDArray[np.int64], t: NDArray[np.int64], pol: NDArray[np.int8], width: int
) -> NDArray[np.void]:
    events = np.empty(len(pix), dtype=EVENT_DTYPE)
    events['t'] = t
    events['x'] = pix % width
    events['y'] = pix // width
    events['p'] = pol
    return events


def simulate_events(
    frames: NDArray[np.floating],
    t_ns: NDArray[np.integer],
    config: SimConfig | None = None,
    rng: np.random.Generator | int | None = None,
) -> NDArray[np.void]:
    """Events from sharp frames ``(T, H, W)`` in [0, 1] at times ``t_ns`` (T,), strictly
    increasing.

    The reference levels start at the first frame; events fall in ``(t_ns[0], t_ns[-1]]``.
    """
    frames = np.asarray(frames)
    t_ns = np.asarray(t_ns, dtype=np.int64)
    if frames.ndim != 3 or len(frames) != len(t_ns) or len(t_ns) < 2:
        raise InputError(
            'expected frames (T, H, W) and t_ns (T,) with T >= 2, '
            f'got {frames.shape} and {t_ns.shape}'
        )
    sim = EventSimulator(frames.shape[1], frames.shape[2], config, rng)
    sim.reset(frames[0], int(t_ns[0]))
    chunks = [sim.step(frame, int(t)) for frame, t in zip(frames[1:], t_ns[1:], strict=True)]
    return np.concatenate(chunks)
