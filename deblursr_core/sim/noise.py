"""Sensor non-idealities of the simulator: background/hot-pixel noise events and the refractory
period."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

__all__ = ['apply_refractory', 'sample_noise_events']

_NS_PER_S = 1e9


def sample_noise_events(
    rng: np.random.Generator,
    n_pix: int,
    hot_pixels: NDArray[np.int64],
    t0_ns: int,
    t1_ns: int,
    rate_hz: float,
    hot_rate_hz: float,
    leak_rate_hz: float = 0.0,
) -> tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.int8]]:
    """Poisson noise in ``(t0, t1]``: ``rate_hz`` on every pixel plus ``hot_rate_hz`` on the hot
    ones, and ON-only leak events at ``leak_rate_hz`` on every pixel.

    Polarity is +1 or -1 with equal probability; times are uniform. Returns (pixel, t_ns, p),
    unsorted.
    """
    dt_s = (t1_ns - t0_ns) / _NS_PER_S
    n_bg = rng.poisson(rate_hz * dt_s * n_pix) if rate_hz > 0 else 0
    n_hot = rng.poisson(hot_rate_hz * dt_s * len(hot_pixels)) if len(hot_pixels) else 0
    pix = np.concatenate(
        [
            rng.integers(0, n_pix, size=n_bg, dtype=np.int64),
            hot_pixels[rng.integers(0, len(hot_pixels), size=n_hot)]
            if n_hot
            else np.zeros(0, np.int64),
        ]
    )
    n = len(pix)
    # Uniform in (t0, t1]: integer offsets 1..(t1 - t0).
    t = t0_ns + rng.integers(1, t1_ns - t0_ns + 1, size=n, dtype=np.int64)
    p = np.where(rng.random(n) < 0.5, 1, -1).astype(np.int8)
    if leak_rate_hz > 0:  # drawn after the others: a sensor without leak keeps its stream
        n_leak = rng.poisson(leak_rate_hz * dt_s * n_pix)
        pix = np.concatenate([pix, rng.integers(0, n_pix, size=n_leak, dtype=np.int64)])
        t = np.concatenate(
            [t, t0_ns + rng.integers(1, t1_ns - t0_ns + 1, size=n_leak, dtype=np.int64)]
        )
        p = np.concatenate([p, np.ones(n_leak, np.int8)])
    return pix, t, p


def apply_refractory(
    pix: NDArray[np.int64],
    t_ns: NDArray[np.int64],
    last_event_ns: NDArray[np.int64],
    refractory_ns: int,
) -> NDArray[np.bool_]:
    """Which events survive a refractory period: kept iff ``refractory_ns`` after the pixel's last
    KEPT event.

    ``pix, t_ns`` sorted by time; ``last_event_ns`` (n_pix,) is each pixel's last kept event
    before them.
    The rule is sequential per pixel; it is solved by fixed-point iteration over the per-pixel
    chains (after
    k rounds the first k events of every pixel are settled), each round vectorized.
    """
    n = len(pix)
    if n == 0:
        return np.zeros(0, dtype=bool)
    order = np.lexsort((t_ns, pix))  # by pixel, then time
    p_sorted, t_sorted = pix[order], t_ns[order]
    first = np.ones(n, dtype=bool)
    first[1:] = p_sorted[1:] != p_sorted[:-1]
    group_start = np.maximum.accumulate(np.where(first, np.arange(n), 0))
    prior = last_event_ns[p_sorted]
    keep = np.ones(n, dtype=bool)
    for _ in range(n + 1):
        # Index of the latest kept event strictly before each event, within its pixel (or -1).
        kept_idx = np.where(keep, np.arange(n), -1)
        prev = np.empty(n, dtype=np.int64)
        prev[0] = -1
        prev[1:] = np.maximum.accumulate(kept_idx)[:-1]
        has_prev = prev >= group_start
        prev_t = np.where(has_prev, t_sorted[np.maximum(prev, 0)], prior)
        new_keep = (t_sorted - prev_t) >= refractory_ns
        if np.array_equal(new_keep, keep):
            break
        keep = new_keep
    out = np.empty(n, dtype=bool)
    out[order] = keep
    return out
