"""The blurry frame's read noise, kept out of the rendered frames.

Integral normalization (the paper's IN, ``spiking.integral_constant``) makes the exposure mean of
every pixel's rendered signal equal the blurry frame, and the polynomial head does the same by
construction. So the frame's read noise is in every rendered frame, and no network can take it
out: measured on the test split with a `base` checkpoint, normalizing to the noise-free
exposure mean instead would lift it from 31.83 to 32.70 dB (docs/RESULTS.md, "The blurry frame's
read noise").

``denoise_frame`` gives the normalization a better target: the frame after an edge-preserving
(bilateral) filter set by the frame's noise level. The network still sees the frame as recorded.
The filter's settings were chosen on the training split (never the test split): a 5-pixel
window, a range sigma of 3 noise sigmas and a spatial sigma of 1 pixel.

The noise level need not be known: ``'auto'`` estimates it from the frame itself
(``estimate_frame_noise``, Immerkaer's estimator), so no per-camera number is needed.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from deblursr_core.compiled import numba
from deblursr_core.errors import InputError

__all__ = ['AUTO', 'BILATERAL_DIAMETER', 'RANGE_SIGMAS', 'SPATIAL_SIGMA_PX', 'check_frame_noise',
           'denoise_frame', 'estimate_frame_noise']  # fmt: skip

AUTO = 'auto'  # estimate the read noise from each frame

BILATERAL_DIAMETER = 5  # pixels
RANGE_SIGMAS = 3.0  # the filter's range sigma, in units of the frame's noise sigma
SPATIAL_SIGMA_PX = 1.0


def check_frame_noise(noise: object) -> float | str:
    """A read-noise std in [0, 1) (frame units; 0 = off) or 'auto' (estimated per frame), or an
    InputError naming the value."""
    if noise == AUTO:
        return AUTO
    if isinstance(noise, bool) or not isinstance(noise, (int, float)):
        raise InputError(f"frame_noise must be 'auto' or a number in [0, 1), got {noise!r}")
    if not (math.isfinite(noise) and 0.0 <= noise < 1.0):
        raise InputError(
            f'frame_noise must be the blurry frame read-noise std in [0, 1) (frame units, '
            f'0 = off), got {noise!r}'
        )
    return float(noise)


# Immerkaer's mask: the difference of two Laplacians, blind to any linear or quadratic image
# (J. Immerkaer, "Fast noise variance estimation", CVIU 64(2), 1996).
_IMMERKAER = np.array([[1, -2, 1], [-2, 4, -2], [1, -2, 1]], dtype=np.float32)
_IMMERKAER_EDGE_QUANTILE = 0.9  # responses above this quantile are image edges, not noise


def _quantile(values: NDArray[np.float32], q: float) -> float:
    """``np.quantile(values, q)`` (its 'linear' method) from two order statistics found by one
    ``np.partition`` at one index (at two, [low, high], it took 0.7 ms for a 260 x 346 frame's
    responses; np.quantile 0.95 ms; this, 0.1 ms and a minimum over the values above)."""
    index = q * (values.size - 1)
    low = int(np.floor(index))
    part = np.partition(values, low)
    a = part[low]
    b = part[low + 1 :].min() if low + 1 < values.size else a
    t = np.asarray(index - low, dtype=values.dtype)  # numpy's lerp, in the values' precision,
    # from the nearer end, so that t = 1 gives b exactly
    one = np.ones_like(t)
    return float(b - (b - a) * (one - t) if t >= 0.5 else a + (b - a) * t)


def _response_kernel(f, out):  # pragma: no cover (compiled)
    # |f * Immerkaer's mask| over the interior, row by row into ``out``, the float32 operations
    # in numpy's order (the numpy expression's result, bit for bit)
    h, w = f.shape
    two, four = np.float32(2.0), np.float32(4.0)
    k = 0
    for y in range(1, h - 1):
        up, row, down = f[y - 1], f[y], f[y + 1]
        for x in range(1, w - 1):
            v = up[x - 1] - two * up[x] + up[x + 1]
            v = v - two * row[x - 1] + four * row[x] - two * row[x + 1]
            v = v + down[x - 1] - two * down[x] + down[x + 1]
            out[k + x - 1] = abs(v)
        k += w - 2


def _sum_to_kernel(values, cut):  # pragma: no cover (compiled)
    # the sum (float64) and count of the values at most ``cut``
    total = 0.0
    count = 0
    for v in values:
        if v <= cut:
            total += v
            count += 1
    return total, count


def _sum_to(values: NDArray[np.float32], cut: np.float32) -> tuple[float, int]:
    """(sum, count) of ``values`` <= ``cut``: compiled where numba is, else numpy's."""
    if numba is not None:
        total, count = _sum_to_compiled(values, cut)
        return float(total), int(count)
    kept = values[values <= cut]
    return float(kept.sum(dtype=np.float64)), int(kept.size)


if numba is not None:
    _response = numba.njit(cache=True, nogil=True)(_response_kernel)
    _sum_to_compiled = numba.njit(cache=True, nogil=True)(_sum_to_kernel)


def estimate_frame_noise(frame: NDArray[np.float32]) -> float:
    """The std of additive white noise in ``frame`` (H, W) in [0, 1], from the frame alone.

    Immerkaer (1996): sigma = sqrt(pi / 2) / 6 * mean |frame * N| over the interior, N the
    mask above (its response to white noise of std s has mean absolute value 6 s sqrt(2 / pi)).
    Edges also respond to N, so the mean runs over the pixels below the 90th percentile of the
    response, with the mean of a half-normal truncated there corrected for (/ 0.8237);
    8-bit quantization adds its own 1/sqrt(12) of a level, which is subtracted in quadrature.
    """
    frame = np.asarray(frame, dtype=np.float32)
    if frame.ndim != 2 or min(frame.shape) < 3:
        raise InputError(
            f'estimate_frame_noise needs an (H, W) frame of at least 3x3, got {frame.shape}'
        )
    if numba is not None:  # one compiled pass for the response (numpy's takes nine)
        response = np.empty((frame.shape[0] - 2) * (frame.shape[1] - 2), np.float32)
        _response(np.ascontiguousarray(frame), response)
    else:
        f = frame
        response = np.abs(
            f[:-2, :-2] - 2 * f[:-2, 1:-1] + f[:-2, 2:]
            - 2 * f[1:-1, :-2] + 4 * f[1:-1, 1:-1] - 2 * f[1:-1, 2:]
            + f[2:, :-2] - 2 * f[2:, 1:-1] + f[2:, 2:]
        ).ravel()  # fmt: skip
    cut = _quantile(response, _IMMERKAER_EDGE_QUANTILE)
    total, kept = _sum_to(response, np.float32(cut))
    # E|X| of a half-normal truncated at its 90th percentile over E|X| untruncated:
    # 2 (phi(0) - phi(1.645)) / 0.9 / sqrt(2 / pi) = 0.8237
    mean_abs = total / kept / 0.8237 if kept else 0.0
    sigma = np.sqrt(np.pi / 2.0) / 6.0 * mean_abs
    quantization = 1.0 / (255.0 * np.sqrt(12.0))
    return float(np.sqrt(max(sigma * sigma - quantization * quantization, 0.0)))


def denoise_frame(frame: NDArray[np.float32], noise: float | str) -> NDArray[np.float32]:
    """``frame`` (H, W) float32 in [0, 1] after a bilateral filter for read noise of std
    ``noise`` (frame units; 'auto': estimated from the frame); 0 returns ``frame`` itself."""
    noise = check_frame_noise(noise)
    if noise == AUTO:
        noise = estimate_frame_noise(frame)
    if noise == 0.0:
        return frame
    import cv2  # opencv-python-headless: a requirement; imported only when used

    out = cv2.bilateralFilter(
        np.ascontiguousarray(frame, dtype=np.float32),
        BILATERAL_DIAMETER,
        RANGE_SIGMAS * noise,
        SPATIAL_SIGMA_PX,
    )
    return np.clip(out, 0.0, 1.0, out=out)
