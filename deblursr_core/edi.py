"""EDI: the event-based double integral (Pan et al., CVPR 2019), behind the Deblurrer signature.

With one contrast threshold c, each event changes the log intensity by c * p, so per pixel

    L(t) = L(s) * exp(-c * S(s, t))  and  B = (1/T) * integral L(s) ds
    =>  L(t) = B * exp(c * S(t)) / ((1/T) * integral exp(c * S(s)) ds)

where S(t) is the signed event count from t0 to t. S is piece-wise constant between events, so
the integral is computed exactly (a sum over inter-event pieces), with no time discretization.
c is either fixed or chosen by minimizing an energy over a range (Pan et al. Sec. 4: the latent
image should be sharp where events fire and smooth elsewhere); see ``edi_energy``. The automatic
mode uses ``threshold.estimate_contrast_threshold`` (the energy to first order in the latent's
log, about 100x faster); ``energy_threshold`` is the exact search, the reference.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from numpy.typing import ArrayLike, NDArray
from scipy.ndimage import gaussian_filter, maximum_filter

from deblursr_core import edi_cpu, threshold
from deblursr_core.deblurrer import check_timestamps, prepare_inputs
from deblursr_core.errors import InputError
from deblursr_core.events import slice_window

__all__ = [
    'EDI',
    'ESTIMATORS',
    'EventIntegrals',
    'edi_energy',
    'energy_threshold',
    'reference_windows',
]

ESTIMATORS = ('fast', 'energy')

LOG_EPS = 0.01  # log(I + 0.01), the simulator's log intensity
SMOOTHING = 0.7  # sigma (pixels) of the Gaussian on the log latent inside the energy
MASK_MARGIN = 2  # event masks are dilated by this many pixels (the smoothed gradient spreads)


@dataclass
class EventIntegrals:
    """The per-pixel pieces of S(t) over one exposure, precomputed once for many c."""

    height: int
    width: int
    t0: int
    t1: int
    events: NDArray  # the exposure's events, time-sorted
    first_piece: NDArray[np.float64]  # (H*W,) time from t0 to the first event (S = 0), in [0, 1]
    piece_pixel: NDArray[np.int64]  # (K,) pixel of the piece starting at event k
    piece_length: NDArray[np.float64]  # (K,) its length / T
    piece_count: NDArray[np.float64]  # (K,) S on the piece

    @classmethod
    def from_events(cls, window: NDArray, t0: int, t1: int, height: int, width: int):
        pixel = window['y'].astype(np.int64) * width + window['x'].astype(np.int64)
        order = np.lexsort((window['t'], pixel))  # by pixel, then time (stable)
        pixel_s = pixel[order]
        t_s = window['t'][order]
        p_s = window['p'][order].astype(np.int64)
        start = np.ones(pixel_s.size, dtype=bool)
        start[1:] = pixel_s[1:] != pixel_s[:-1]
        cumulative = np.cumsum(p_s)
        run_start = np.maximum.accumulate(np.where(start, np.arange(pixel_s.size), 0))
        base = (cumulative - p_s)[run_start]  # the cumulative sum before each pixel's run
        count = cumulative - base
        end = np.empty_like(t_s)
        end[:-1] = np.where(start[1:], t1, t_s[1:])
        if end.size:
            end[-1] = t1
        duration = float(t1 - t0)
        first_piece = np.ones(height * width)
        first_piece[pixel_s[start]] = (t_s[start] - t0) / duration
        return cls(
            height,
            width,
            t0,
            t1,
            window,
            first_piece,
            pixel_s,
            (end - t_s) / duration,
            count.astype(np.float64),
        )

    def mean_exp(self, c: float) -> NDArray[np.float64]:
        """(1/T) * integral exp(c S(s)) ds per pixel, (H*W,), exact."""
        weights = self.piece_length * np.exp(c * self.piece_count)
        size = self.height * self.width
        return self.first_piece + np.bincount(self.piece_pixel, weights=weights, minlength=size)

    def counts_at(self, timestamps: NDArray[np.int64]) -> NDArray[np.float64]:
        """S(t) per pixel at each timestamp (events at t count), (N, H*W)."""
        size = self.height * self.width
        pixel = self.events['y'].astype(np.int64) * self.width + self.events['x']
        order = np.argsort(timestamps, kind='stable')
        ends = np.searchsorted(self.events['t'], timestamps[order], side='right')
        out = np.empty((timestamps.size, size))
        running = np.zeros(size)
        done = 0
        # one bincount per timestamp over the new events only
        for j, end in zip(order, ends, strict=True):
            if end > done:
                running = running + np.bincount(
                    pixel[done:end], weights=self.events['p'][done:end], minlength=size
                )
                done = end
            out[j] = running
        return out


def edi_energy(
    latents: NDArray[np.float64],
    active: NDArray[np.bool_],
    moving: NDArray[np.bool_],
    smoothing: float = SMOOTHING,
) -> float:
    """Energy of latent frames (R, H, W) given where events fire around each frame's time
    (R, H, W) bool and where the scene moves at all during the exposure (H, W) bool: the
    gradient magnitude of the smoothed log latent that lies on moving pixels with no event near
    that time, over the square root of all the gradient on moving pixels, averaged over the R
    frames. Lower is better.

    Pan et al. (CVPR 2019, Sec. 4.2) choose c so that the latent image's edges agree with the
    events: at the true c an edge of L(t) sits where the edge is crossing pixels at t (so events
    fire there), while a wrong c leaves ghost edges along the rest of the motion path (c too
    small: the blur remains; too large: overshoot). On a real sensor both extreme normalizations
    are biased (measured on the simulator with read noise, mismatch and noise events):
    - the fraction off / total (the old energy) runs to the top of the range: read noise of the
      blurry frame (amplified by the log in dark regions) is a c-independent part of both sums,
      so anything that grows with c, the on-event edges included, lowers the fraction;
    - off alone runs low: the EDI model's own per-pixel error (events quantize log intensity to
      steps of c; thresholds vary per pixel; noise events), edges parallel to the motion (real,
      but event-free) all grow with c.
    Dividing by the square root balances the two; smoothing (sigma in pixels) keeps the per-pixel
    noise out of the gradients; static pixels (c-independent: L = B there) are left out.
    """
    # Edges in log intensity (what events measure): a huge c cannot hide its ghosts by
    # darkening everything, as it can in linear intensity.
    log_latents = np.log(np.maximum(latents, 0.0) + LOG_EPS)
    log_latents = gaussian_filter(log_latents, (0.0, smoothing, smoothing))
    _, gy, gx = np.gradient(log_latents)
    edges = np.hypot(gx, gy) * moving  # (R, H, W)
    off = (edges * ~active).sum(axis=(1, 2))
    total = float((off / np.sqrt(np.maximum(edges.sum(axis=(1, 2)), 1e-12))).sum())
    return total / max(len(latents), 1)


def reference_windows(
    events: NDArray, references: int, height: int, width: int, margin: int = MASK_MARGIN
) -> tuple[NDArray[np.int64], NDArray[np.bool_], NDArray[np.bool_]]:
    """Times (R,), active masks (R, H, W) and the moving mask (H, W) for ``edi_energy``.

    Window j holds the j-th R-quantile of the events (by count, not by time), so every window
    sees motion even when events come in bursts; its reference time is the window's middle.
    ``margin``: the masks are dilated by this many pixels (the smoothed gradient spreads).
    """
    h, w = height, width
    bounds = np.linspace(0, events.size, references + 1).astype(np.int64)
    times = np.empty(references, dtype=np.int64)
    active = np.zeros((references, h, w), dtype=bool)
    for j in range(references):
        if bounds[j + 1] <= bounds[j]:  # fewer events than windows
            times[j] = int(events['t'][min(bounds[j], events.size - 1)]) if events.size else 0
            continue
        first, last = int(events['t'][bounds[j]]), int(events['t'][bounds[j + 1] - 1])
        times[j] = (first + last) // 2
        near = slice_window(events, first, last + 1)
        active[j, near['y'], near['x']] = True
    size = 2 * margin + 1
    active = maximum_filter(active, size=(1, size, size))
    # Moving pixels: at least two events (a background-activity event alone is not motion).
    pixel = events['y'].astype(np.int64) * w + events['x'].astype(np.int64)
    moving = np.bincount(pixel, minlength=h * w).reshape(h, w) >= 2
    return times, active, maximum_filter(moving, size=size)


def _latent(frame: NDArray, integrals: EventIntegrals, counts: NDArray, c: float) -> NDArray:
    """L at the timestamps whose counts S(t) are ``counts`` (N, H*W) -> (N, H*W)."""
    ratio = np.exp(c * counts) / integrals.mean_exp(c)[None]
    return frame.reshape(1, -1) * ratio.reshape(counts.shape[0], -1)


def energy_threshold(
    frame: NDArray,
    window: NDArray,
    t0_ns: int,
    t1_ns: int,
    c_range: tuple[float, float] = threshold.C_RANGE,
    candidates: int = 16,
    references: int = 8,
    refinements: int = 10,
    smoothing: float = SMOOTHING,
) -> float:
    """The c minimizing ``edi_energy`` exactly: ``candidates`` log-spaced values over
    ``c_range``, then ``refinements`` golden-section steps between the best one's neighbours, on
    ``references`` latent frames, the energy's Gaussian of ``smoothing`` pixels. ``frame`` (H, W) in [0, 1], ``window`` the exposure's
    validated events. The reference of ``threshold.estimate_contrast_threshold``."""
    h, w = frame.shape
    frame = np.asarray(frame, dtype=np.float64)
    if window.size == 0:  # nothing moves: every c gives the blurry frame
        return float(np.sqrt(c_range[0] * c_range[1]))
    integrals = EventIntegrals.from_events(window, int(t0_ns), int(t1_ns), h, w)
    times, active, moving = reference_windows(integrals.events, references, h, w)
    counts = integrals.counts_at(times)

    def energy(log_c: float) -> float:
        latents = _latent(frame, integrals, counts, float(np.exp(log_c)))
        return edi_energy(latents.reshape(-1, h, w), active, moving, smoothing)

    grid = np.linspace(*np.log(c_range), candidates)
    # golden-section search in log c
    lo, hi = threshold.golden_section(energy, grid, [energy(v) for v in grid], refinements)
    return float(np.exp((lo + hi) / 2.0))


class EDI:
    """EDI baseline: ``EDI().deblur(blurry, events, exposure, timestamps, scale)``.

    ``c``: a fixed contrast threshold, or None to choose it per frame by minimizing
    ``edi_energy`` over ``c_range``: ``candidates`` log-spaced values, then ``refinements``
    golden-section steps, on ``references`` latent frames (None: the estimator's defaults).
    ``estimator``: 'fast' (``threshold.estimate_contrast_threshold``: the energy to first order
    in the latent's log, about 100x faster) or 'energy' (``energy_threshold``, exact).
    ``last_c``: the threshold the last ``deblur`` used.
    """

    def __init__(
        self,
        c: float | None = None,
        c_range: tuple[float, float] = threshold.C_RANGE,
        candidates: int | None = None,
        references: int | None = None,
        refinements: int | None = None,
        estimator: str = 'fast',
    ) -> None:
        if c is not None and not (np.isfinite(c) and c > 0):
            raise InputError(f'EDI threshold c must be a positive number or None, got {c!r}')
        low, high = c_range
        if not 0 < low < high:
            raise InputError(f'c_range must be (low, high) with 0 < low < high, got {c_range!r}')
        if estimator not in ESTIMATORS:
            raise InputError(f'estimator must be one of {list(ESTIMATORS)}, got {estimator!r}')
        self.c = c
        self.c_range = (float(low), float(high))
        self.estimator = estimator
        # None: the estimator's own defaults
        self.search = {
            key: int(value)
            for key, value in (
                ('candidates', candidates),
                ('references', references),
                ('refinements', refinements),
            )
            if value is not None
        }
        self.last_c: float | None = None

    def _choose_c(self, frame: NDArray, window: NDArray, t0: int, t1: int) -> float:
        if self.estimator == 'energy':
            return energy_threshold(frame, window, t0, t1, self.c_range, **self.search)
        return threshold.estimate_contrast_threshold(
            frame, window, t0, t1, c_range=self.c_range, **self.search
        )

    def estimate_c(self, blurry: ArrayLike, events: NDArray, exposure: Any) -> float:
        """The threshold the automatic mode would use for this frame."""
        frame, window, (t0, t1) = prepare_inputs(blurry, events, exposure)
        return self._choose_c(frame, window, t0, t1)

    def deblur(
        self,
        blurry: ArrayLike,
        events: NDArray,
        exposure: tuple[int, int],
        timestamps: ArrayLike,
        scale: int = 1,
    ) -> NDArray[np.float32]:
        """Sharp frames (N, H*scale, W*scale) float32 in [0, 1]; super-resolution is bicubic."""
        frame, window, (t0, t1) = prepare_inputs(blurry, events, exposure)
        ts = check_timestamps(timestamps, t0, t1)
        if not isinstance(scale, (int, np.integer)) or isinstance(scale, bool) or scale < 1:
            raise InputError(f'scale must be a positive integer (1, 2, 4), got {scale!r}')
        h, w = frame.shape
        c = self.c if self.c is not None else self._choose_c(frame, window, t0, t1)
        self.last_c = c
        if edi_cpu.AVAILABLE:  # one compiled pass over the events, in bands at several threads
            latent = edi_cpu.edi_frames(frame, window, t0, t1, ts, c, torch.get_num_threads())
        else:
            integrals = EventIntegrals.from_events(window, t0, t1, h, w)
            frame64 = frame.astype(np.float64)
            latent = _latent(frame64, integrals, integrals.counts_at(ts), c).reshape(-1, h, w)
            latent = np.clip(latent, 0.0, 1.0).astype(np.float32)
        if scale > 1 and latent.shape[0]:
            up = F.interpolate(
                torch.from_numpy(latent)[:, None],
                scale_factor=int(scale),
                mode='bicubic',
                align_corners=False,
            )
            latent = up[:, 0].clamp_(0.0, 1.0).numpy()
        return latent.reshape(-1, h * scale, w * scale)
