"""A fast estimate of the contrast threshold c that EDI's automatic mode chooses.

EDI (Pan et al., CVPR 2019, Sec. 4.2) picks c by minimizing an energy over latent frames at R
reference times (``edi.edi_energy``, searched by ``edi.energy_threshold``): the gradient
magnitude of the smoothed log latent on moving pixels with no event near that time, over the
square root of all of it. With z = c S_r - log m_c (S_r the signed event count at reference r,
m_c the exposure mean of exp(c S)) the latent is L_r = B e^z, and to first order in z

    log(L_r + eps) ~= log(B + eps) + beta z,    beta = B / (B + eps)

(exact at z = 0, which every pixel without events has). Smoothing and the gradient are linear,
so grad(G * log L_r) ~= A + c D_r - U_c, with A = grad(G * log(B + eps)) and
D_r = grad(G * beta S_r) computed once; only U_c = grad(G * beta log m_c) depends on c, and over
the search range it is nearly of low rank: U_c = sum_q phi_q(c) W_q with ``RANK`` images W_q
(the leading singular vectors of beta log m_c sampled on the grid). An energy evaluation is then
one pass over the moving pixels, instead of R latents with a log per pixel, each filtered. m_c
comes from a per-pixel histogram of the time S spends at each level (S is an integer): a table
of exp(c n) and a multiply-add per level, not an exp per event. All of it on the moving pixels'
bounding box; the kernels are in ``threshold_cpu.py``.

The search is EDI's: a grid in log c, then golden-section steps between the best value's
neighbours (phi interpolated, cubic in log c, between the grid's values); the grid's
energies, which only choose that bracket, sum over the moving pixels of every ``SCREEN``-th
row. The models' estimate (``estimate_thresholds``: a wider Gaussian for a real sensor's noise)
sums its energy over a quarter of the moving pixels, cuts its Gaussian shorter and searches
with one basis image and one golden-section step fewer (``SENSOR_ENERGY_STEP``,
``SENSOR_TRUNCATE``, ``SENSOR_RANK``, ``SENSOR_REFINEMENTS``): about 0.6x the time, the same
accuracy on a validation grid.

Agreement with the exact energy search, measured on simulated exposures (thresholds 0.1-0.5,
ON != OFF): the same c within 1-2 % in the median; they part by up to about 25 % where a dark
latent falls below eps, which the exact energy floors and the first-order one does not
(docs/PERFORMANCE.md has the figures).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

from deblursr_core import threshold_cpu as kernels
from deblursr_core.errors import InputError
from deblursr_core.events_scan import event_fields
from deblursr_core.vector_math import log_in_place

__all__ = [
    'C_RANGE',
    'SCREEN',
    'SENSOR_ENERGY_STEP',
    'SENSOR_RANK',
    'SENSOR_REFINEMENTS',
    'SENSOR_SCREEN',
    'SENSOR_SMOOTHING',
    'SENSOR_TRUNCATE',
    'TRUNCATE',
    'balance_polarities',
    'estimate_contrast_threshold',
    'estimate_thresholds',
    'gaussian_weights',
    'golden_section',
    'polarity_ratio',
]

C_RANGE = (0.05, 1.0)  # the search range of c (log units)
LOG_EPS = 0.01  # log(I + 0.01), the simulator's log intensity (as edi.LOG_EPS)
SMOOTHING = 0.7  # sigma (pixels) of the Gaussian on the log latent (as edi.SMOOTHING)
# EDI's estimate cuts that Gaussian at 3 sigma: 5 taps instead of scipy's 7 at 4 sigma, the taps
# left out holding 0.01 % of its weight; against the exact energy search (edi.energy_threshold)
# on 33 validation-grid exposures the same agreement (median |log ratio| 0.0131, p90 0.144 at
# both), for 0.95x of the estimate's time
TRUNCATE = 3.0
# sigma for a real sensor's events (``estimate_thresholds``, the models' automatic threshold).
# The EDI model's own per-pixel error (per-pixel thresholds, noise events) grows with a pixel's
# event count and is high-frequency; a wrong c's ghost edges are not. At 0.7 the search read c
# up to 2x low under 8 % mismatch or 50-100 px of motion; 1.2 cut the rms log error from 0.35
# to 0.23 on simulated 40 ms exposures (thresholds 0.1-0.5, mismatch, noise, refractory, large
# motion). On ideal events (no mismatch, no noise) it reads c within about 8 % instead of 2 %.
SENSOR_SMOOTHING = 1.2
MASK_MARGIN = 2  # event masks are dilated by this many pixels (as edi.MASK_MARGIN)
REFERENCES = 8  # reference latent frames, at event-count quantiles of the exposure
CANDIDATES = 8  # log-spaced values of c on the grid
REFINEMENTS = 4  # golden-section steps between the grid neighbours of the best candidate,
# then the parabola through the best three points
INTERPOLATION_POINTS = 4  # grid values of phi(c) in its Lagrange interpolation (cubic in log c)
RANK = 5  # basis images of U_c (measured: the chosen c within 3 % of rank 8's, the exact one)
# The sensor estimate's search is coarser than EDI's: its error is the first-order energy's and
# the sensor's, not the search's. On the validation grid (66 exposures, 11 conditions;
# bench/threshold_accuracy.py) rank 4 and 3 golden-section steps gave an rms log error of
# 0.1973 against 0.1972 at 5 and 4 (no condition's moving by more than 0.003) and `fast` the
# same PSNR given the estimate (28.515 / 28.514 dB), for one basis image and one energy
# evaluation fewer, each 20 % cheaper. Rank 3 (28.510 dB) and 6 or 7 references instead of 8
# (28.46, 28.49 dB) cost accuracy.
SENSOR_RANK = 4
SENSOR_REFINEMENTS = 3
# The sensor estimate's energy sums run over the moving pixels on every SENSOR_ENERGY_STEP-th row
# and column of the frame: its gradients, smoothed over 1.2 pixels, vary slowly enough that a
# quarter of the pixels estimates the sums' ratio as well as all of them (measured on a validation
# grid of 11 sensor and motion conditions, 66 exposures: rms log error of the models' estimate
# 0.197 on every 2nd, 0.196 on all; bench/threshold_accuracy.py) for a quarter of the energy's and
# the gradients' sampling. EDI's sigma of 0.7 does not: on every 2nd pixel its estimate moved by
# over 2 % on exact scenes, so EDI's search takes every pixel.
SENSOR_ENERGY_STEP = 2
# and its Gaussian is cut at 2 sigma: 5 taps at 1.2 instead of scipy's 11 at 4 sigma (the taps
# left out hold 3 % of its weight). On that grid, against 7 taps (2.5 sigma): rms log error
# 0.201 against 0.197, the models' PSNR given the estimate 28.530 against 28.515 dB (`fast`) and
# 29.559 against 29.539 (`default`), for 6 % of the estimate's time (its 13 filtered images).
SENSOR_TRUNCATE = 2.0
# The grid's energies only choose the bracket of the golden-section search: summed over the
# moving pixels on every SCREEN-th row (of the lattice's) they chose the same bracket as over all
# of them. EDI's estimate on the 33 validation exposures of its agreement figures: the same c
# (median |log ratio| to the exact search 0.0131, p90 0.144), 0.88x of its time; the models' on
# the 66 of the validation grid: rms log error 0.2013 against 0.2012, `fast` and `default` the
# same PSNR given it (28.530, 29.559 dB), 0.96x. Below SCREEN_MIN_PIXELS screened pixels the
# grid takes them all.
SCREEN = 4
SENSOR_SCREEN = 4
SCREEN_MIN_PIXELS = 500
MAX_REFERENCES = 15  # one bit each in the kernels' 16-bit masks, one for the moving mask
# c_off / c_on from the event counts: ratios within this factor of 1 are read as 1 (scenes that
# darken or brighten during an exposure tilt the counts by up to about 1.4 on symmetric sensors:
# measured on simulated 40 ms exposures), and the ratio is clipped to this range
POLARITY_DEAD_ZONE = 1.4
POLARITY_RATIO_RANGE = (1.0 / 3.0, 3.0)
MIN_EVENTS_PER_POLARITY = 100


def gaussian_weights(sigma: float, truncate: float = 4.0) -> NDArray[np.float64]:
    """scipy.ndimage.gaussian_filter's 1-D kernel (its default truncate: 4 sigma)."""
    radius = int(truncate * sigma + 0.5)
    x = np.arange(-radius, radius + 1, dtype=np.float64)
    weights = np.exp(-0.5 * x * x / (sigma * sigma))
    return weights / weights.sum()


class _Problem:
    """The c-independent parts of the energy, on the moving pixels' bounding box: the M moving
    pixels on every ``step``-th row and column (``padded``: flat indices in the box padded by
    one pixel) with their reference bits,
    A and D_r (R, M) there; the P pixels of the box with events (box-flat ``local``): beta, top
    level, histogram (``hist[offset[k]:offset[k + 1]]``: levels top - extent + 1 .. top)."""

    def __init__(
        self,
        frame: NDArray,
        window: NDArray,
        t0: int,
        t1: int,
        references: int,
        smoothing: float = SMOOTHING,
        step: int = 1,
        truncate: float = 4.0,
        screen: int = 1,
    ):
        h, w = frame.shape
        t = window['t']
        snap, win_lo, win_hi = kernels.reference_indices(t, references)
        pixel, share, p = event_fields(window, w, t0, t1)
        state = kernels.pixel_pass(pixel, p, h * w, win_lo, win_hi)
        grown, moving = kernels.dilated_masks(state, h, w, MASK_MARGIN)
        self.weights = gaussian_weights(smoothing, truncate).astype(np.float32)
        self.padded = np.empty(0, np.int32)
        if moving[1] == 0:  # nothing moves
            return
        # the box: every pixel whose value reaches a moving pixel's smoothed gradient
        reach = self.weights.size // 2 + 1
        y0, y1 = max(int(moving[0]) - reach, 0), min(int(moving[1]) + reach, h)
        x0, x1 = max(int(moving[2]) - reach, 0), min(int(moving[3]) + reach, w)
        self.shape = (int(y1 - y0), int(x1 - x0))
        box = np.array([y0, y1, x0, x1], np.int64)
        tables = kernels.box_tables(state, grown, frame, box, LOG_EPS, step, screen)
        self.padded, self.bits, self.local, pixel_of, self.beta, self.top, start = tables[:7]
        self.offset, cursor, self.screened = tables[7:]
        # vector_math's log: numpy's float32 log is vectorized only with AVX-512 (0.45 ms here)
        log_frame = frame[y0:y1, x0:x1] + np.float32(LOG_EPS)
        flat = log_frame.reshape(-1)
        log_in_place(flat)
        self.hist, stack = kernels.reference_stack(
            share, pixel, p, snap,
            (self.local, pixel_of, self.beta, start, self.offset, cursor), log_frame,
        )  # fmt: skip
        gradients = np.empty((2, references + 1, self.padded.size), np.float32)
        kernels.gradients_at(stack, self.weights, self.padded, gradients)
        self.dx, self.dy = gradients[0, :references], gradients[1, :references]  # contiguous
        self.ax, self.ay = gradients[0, references], gradients[1, references]

    def basis(self, cs: NDArray[np.float64], rank: int) -> tuple[NDArray, NDArray]:
        """U_c for the c's ``cs`` as (C, Q) weights of Q <= ``rank`` basis gradients (2, Q, M):
        beta log m_c over the pixels with events, (C, P), is a smooth family of curves in c,
        nearly of low rank; its leading singular vectors give the weights, the pixels'
        coordinates on them the images whose smoothed gradients are the basis."""
        cs = np.ascontiguousarray(cs, np.float64)
        log_sums = kernels.log_level_sums(self.hist, self.offset, cs)
        values, gram = kernels.basis_values(log_sums, cs, self.beta, self.top)
        vectors = kernels.eigenvectors(gram)  # descending
        weights = np.ascontiguousarray(vectors[:, : min(rank, cs.size)])  # (C, Q)
        stack = kernels.basis_stack(values, weights, self.local, self.shape)
        basis = np.empty((2, weights.shape[1], self.padded.size), np.float32)
        kernels.gradients_at(stack, self.weights, self.padded, basis)
        return weights, basis

    def energy(
        self,
        c: float,
        phi: NDArray[np.float64],
        basis: NDArray[np.float32],
        screened: bool = False,
    ) -> float:
        """The first-order energy at c over the moving pixels; with ``screened`` over those on
        the screened rows only (``box_tables``)."""
        count = self.screened if screened else self.padded.size
        return float(
            kernels.energy(self.ax, self.ay, basis, phi, self.dx, self.dy, self.bits, c, count)
        )


def estimate_contrast_threshold(
    frame: NDArray[np.float32],
    window: NDArray,
    t0_ns: int,
    t1_ns: int,
    *,
    c_range: tuple[float, float] = C_RANGE,
    candidates: int = CANDIDATES,
    references: int = REFERENCES,
    refinements: int = REFINEMENTS,
    smoothing: float = SMOOTHING,
    energy_step: int = 1,
    truncate: float = TRUNCATE,
    rank: int = RANK,
    screen: int = SCREEN,
) -> float:
    """The contrast threshold c (log units) that minimizes EDI's energy for this exposure.

    ``frame``: (H, W) float32 in [0, 1], the blurry frame; ``window``: the exposure's events
    (EVENT_DTYPE, inside [t0_ns, t1_ns], validated). The search: ``candidates`` log-spaced
    values over ``c_range``, then ``refinements`` golden-section steps between the best one's
    neighbours, on ``references`` latent frames, the energy's Gaussian of ``smoothing`` pixels
    (EDI's; ``SENSOR_SMOOTHING`` for a real sensor's noise) cut at ``truncate`` sigmas, its
    sums over the moving pixels on every ``energy_step``-th row and column
    (``SENSOR_TRUNCATE`` and ``SENSOR_ENERGY_STEP`` with the sensor's sigma), U_c of ``rank``
    basis images, the grid's energies over the moving pixels on every ``screen``-th of those
    rows (``SCREEN``; the golden-section steps over all of them). Where nothing moves every c
    gives the blurry frame: then the geometric mean of ``c_range``. Without numba: the exact
    energy search (``edi.energy_threshold``, about 100x slower)."""
    low, high = c_range
    if not 0 < low < high:
        raise InputError(f'c_range must be (low, high) with 0 < low < high, got {c_range!r}')
    if not 1 <= references <= MAX_REFERENCES or candidates < 2 or refinements < 0 or rank < 1:
        raise InputError(
            f'need 1 <= references <= {MAX_REFERENCES}, candidates >= 2, refinements >= 0, '
            f'rank >= 1; got {references}, {candidates}, {refinements}, {rank}'
        )
    neutral = float(np.sqrt(low * high))
    if window.size == 0:
        return neutral
    if not kernels.AVAILABLE:
        from deblursr_core.edi import energy_threshold  # the exact search (edi imports this)

        return energy_threshold(
            frame, window, t0_ns, t1_ns, c_range, candidates, references, refinements, smoothing
        )
    if not smoothing > 0:
        raise InputError(f'smoothing must be a positive sigma in pixels, got {smoothing!r}')
    if not (isinstance(energy_step, int) and energy_step >= 1):
        raise InputError(f'energy_step must be an integer >= 1, got {energy_step!r}')
    if not truncate > 0:
        raise InputError(f'truncate must be a positive number of sigmas, got {truncate!r}')
    if not (isinstance(screen, int) and screen >= 1):
        raise InputError(f'screen must be an integer >= 1, got {screen!r}')
    problem = _Problem(
        np.ascontiguousarray(frame, np.float32),
        window,
        int(t0_ns),
        int(t1_ns),
        references,
        smoothing,
        energy_step,
        truncate,
        screen,
    )
    if problem.padded.size == 0:
        return neutral
    grid = np.linspace(np.log(low), np.log(high), candidates)
    phis, basis = problem.basis(np.exp(grid), rank)
    # the grid only picks the bracket: on the screened rows where they hold enough pixels, and
    # then its energies (another sum) are not among the points of the final parabola
    screened = problem.screened >= SCREEN_MIN_PIXELS and problem.screened < problem.padded.size
    grid_energy = [
        problem.energy(float(np.exp(u)), phis[i], basis, screened) for i, u in enumerate(grid)
    ]
    seen: dict[float, float] = {}
    if not screened:
        seen.update(zip(grid.tolist(), grid_energy, strict=True))

    def energy(u: float) -> float:
        phi = kernels.interpolate(grid, phis, u, INTERPOLATION_POINTS)
        seen[u] = problem.energy(float(np.exp(u)), phi, basis)
        return seen[u]

    lo, hi = golden_section(energy, grid, grid_energy, refinements)
    return float(np.exp(_parabola_minimum(seen, lo, hi)))


def polarity_ratio(window: NDArray) -> float:
    """c_off / c_on read from the exposure's event counts: the same log-intensity change gives
    c_off / c_on times as many ON events as OFF events where a scene's brightening and darkening
    balance over an exposure (a moving camera's edges enter and leave). 1.0 within
    ``POLARITY_DEAD_ZONE`` of 1, with fewer than ``MIN_EVENTS_PER_POLARITY`` events of a
    polarity, or where the ratio is not trusted; clipped to ``POLARITY_RATIO_RANGE``."""
    p = window['p']
    n_on = int(kernels.count_positive(p) if kernels.AVAILABLE else np.count_nonzero(p > 0))
    n_off = int(window.size) - n_on
    if min(n_on, n_off) < MIN_EVENTS_PER_POLARITY:
        return 1.0
    ratio = n_on / n_off
    if 1.0 / POLARITY_DEAD_ZONE < ratio < POLARITY_DEAD_ZONE:
        return 1.0
    return float(np.clip(ratio, *POLARITY_RATIO_RANGE))


def balance_polarities(
    window: NDArray, ratio: float, shape: tuple[int, int] | None = None
) -> NDArray:
    """The events of a sensor with c_off / c_on = ``ratio`` thinned to those of a symmetric one:
    at each pixel every (1 / ratio)-th ON event is kept where ratio > 1 (each then stands for a
    step of c_off), every ratio-th OFF event where ratio < 1 (a step of c_on), evenly in time
    (the k-th event of the pixel is kept when floor(k f) steps up, f the kept fraction).
    ``shape``: the sensor's (H, W) (default: the events' extent)."""
    if ratio == 1.0 or window.size == 0:
        return window
    thin_on = ratio > 1.0
    fraction = 1.0 / ratio if thin_on else ratio
    if kernels.AVAILABLE:
        h, w = shape or (int(window['y'].max()) + 1, int(window['x'].max()) + 1)
        keep = kernels.polarity_keep(
            window['x'], window['y'], window['p'], w, h, thin_on, fraction
        )
        return window[keep]
    thinned = np.flatnonzero((window['p'] > 0) == thin_on)
    pixel = (window['y'][thinned].astype(np.int64) << 32) | window['x'][thinned].astype(np.int64)
    order = np.argsort(pixel, kind='stable')  # by pixel, in time order within each
    sorted_pixel = pixel[order]
    starts = np.flatnonzero(np.r_[True, sorted_pixel[1:] != sorted_pixel[:-1]])
    rank = np.arange(1, sorted_pixel.size + 1) - np.repeat(
        starts, np.diff(np.r_[starts, sorted_pixel.size])
    )
    dropped = np.floor(rank * fraction) == np.floor((rank - 1) * fraction)
    keep = np.ones(window.size, dtype=bool)
    keep[thinned[order[dropped]]] = False
    return window[keep]


def estimate_thresholds(
    frame: NDArray[np.float32],
    window: NDArray,
    t0_ns: int,
    t1_ns: int,
    smoothing: float = SENSOR_SMOOTHING,
    energy_step: int = SENSOR_ENERGY_STEP,
    truncate: float = SENSOR_TRUNCATE,
    rank: int = SENSOR_RANK,
    refinements: int = SENSOR_REFINEMENTS,
    screen: int = SENSOR_SCREEN,
    **search: Any,
) -> tuple[float, float]:
    """(c_on, c_off) for this exposure: their ratio from the event counts (``polarity_ratio``),
    then EDI's energy search (``estimate_contrast_threshold``, ``search`` its other options) on the
    events balanced to a symmetric sensor (``balance_polarities``), whose c is the threshold of
    the thinned polarity's kept events. With a ratio of 1 this is the symmetric estimate."""
    ratio = polarity_ratio(window)
    balanced = balance_polarities(window, ratio, frame.shape)
    c = estimate_contrast_threshold(
        frame,
        balanced,
        t0_ns,
        t1_ns,
        smoothing=smoothing,
        energy_step=energy_step,
        truncate=truncate,
        rank=rank,
        refinements=refinements,
        screen=screen,
        **search,
    )
    if ratio > 1.0:  # ON thinned: c is c_off
        return c / ratio, c
    return c, c * ratio


def golden_section(
    energy: Callable[[float], float],
    grid: NDArray[np.float64],
    grid_energy: Sequence[float],
    steps: int,
) -> tuple[float, float]:
    """The bracket [lo, hi] around a minimum of ``energy``: the grid neighbours of the grid's best
    value, narrowed by ``steps`` golden-section steps (EDI's search and this estimate share it)."""
    best = int(np.argmin(grid_energy))
    lo, hi = grid[max(best - 1, 0)], grid[min(best + 1, grid.size - 1)]
    golden = (np.sqrt(5.0) - 1.0) / 2.0
    a, b = hi - golden * (hi - lo), lo + golden * (hi - lo)
    energy_a, energy_b = energy(a), energy(b)
    for _ in range(steps):
        if energy_a < energy_b:
            hi, b, energy_b = b, a, energy_a
            a = hi - golden * (hi - lo)
            energy_a = energy(a)
        else:
            lo, a, energy_a = a, b, energy_b
            b = lo + golden * (hi - lo)
            energy_b = energy(b)
    return float(lo), float(hi)


def _parabola_minimum(seen: dict[float, float], lo: float, hi: float) -> float:
    """The vertex of the parabola through the lowest evaluated point and its evaluated
    neighbours, inside the final bracket [lo, hi] (its middle where the three do not bend up):
    the golden section's last steps for free."""
    points = sorted(seen.items())
    best = min(range(len(points)), key=lambda i: points[i][1])
    if not 0 < best < len(points) - 1:
        return (lo + hi) / 2.0
    (u0, e0), (u1, e1), (u2, e2) = points[best - 1 : best + 2]
    bend = (u1 - u0) * (e1 - e2) - (u1 - u2) * (e1 - e0)
    if bend >= 0:  # not a minimum: the three points are collinear or bend down
        return (lo + hi) / 2.0
    step = 0.5 * ((u1 - u0) ** 2 * (e1 - e2) - (u1 - u2) ** 2 * (e1 - e0)) / bend
    return float(np.clip(u1 - step, lo, hi))
