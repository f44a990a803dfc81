"""The fused CPU renderer: raw head output -> clipped sharp frames in one pass over the pixels.

``spiking.render_spikes`` (torch) is the reference and the training path: it decodes the raw
parameters into keypoints, slopes and intercepts planes, contracts the kernel taps, adds the
integral constant and gathers every (timestamp, pixel)'s segment, each step a pass over memory.
On a CPU at inference those passes, not arithmetic, are the cost; this module does all of it per
pixel while the pixel's parameters sit in registers, compiled by numba, and writes each output
value once:

    softmax(width logits) -> keypoints -> k x k taps . neighbourhood -> c (exact IN)
    -> for every timestamp: its segment, intercept + slope * tau -> (discrete IN) -> clip [0, 1]

The width logits' exponentials come in precomputed (``exps``: numpy's vectorized float32 exp over
all of them, 0.3 ms at 260 x 346 against 3 ms for one libm call per value inside the kernel);
softmax(l)_i = exp(l_i) / sum_j exp(l_j) is what exp(l_i - max) / sum exp(l_j - max) is, and a
pixel whose exponentials overflow or all underflow takes the max-shifted form in the kernel.

Same mathematics, same order of operations as the torch path (float32 storage, float64
arithmetic inside a pixel); ``test/core/test_render_cpu.py`` checks them against each other.
Rows are spread over numba's threads (``numba.set_num_threads``).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from deblursr_core.compiled import ParallelKernel, numba  # the workqueue threading layer
from deblursr_core.errors import InputError

__all__ = ['AVAILABLE', 'NORMALIZATION_CODES', 'render_cells']

NORMALIZATION_CODES = {'exact': 0, 'discrete': 1, 'none': 2}

AVAILABLE = numba is not None


def _render_kernel(
    cells, exps, blurry, tau, n, k, normalization, ascending, out
):  # pragma: no cover
    height, width = blurry.shape
    s = cells.shape[2]
    taps = k * k
    radius = k // 2
    centre = taps // 2
    frames = tau.shape[0]
    for y in numba.prange(height):
        keypoints = np.empty(n + 1, np.float64)
        slope = np.empty(n, np.float64)
        intercept = np.empty(n, np.float64)
        neighbourhood = np.empty(taps, np.float64)
        values = np.empty(frames, np.float64)
        yb = y // s
        dy_cell = y - yb * s
        xb = 0
        dx_cell = 0
        for x in range(width):
            # the pixel's cell, counted along the row (an integer division per pixel cost more
            # than the rest of its keypoints)
            raw = cells[yb, xb, dy_cell, dx_cell]
            exp = exps[yb, xb, dy_cell, dx_cell]
            dx_cell += 1
            if dx_cell == s:
                dx_cell = 0
                xb += 1
            # Keypoints (spiking.keypoints_from_logits): widths = 2 softmax(logits).
            total = 0.0
            for i in range(n):
                keypoints[i + 1] = exp[i]  # the unnormalized widths, for now
                total += keypoints[i + 1]
            if not (0.0 < total < np.inf):  # overflow or all underflow: shift by the max
                top = raw[0]
                for i in range(1, n):
                    top = max(top, raw[i])
                total = 0.0
                for i in range(n):
                    keypoints[i + 1] = np.exp(raw[i] - top)
                    total += keypoints[i + 1]
            keypoints[0] = -1.0
            edge = -1.0
            for i in range(1, n):
                edge += 2.0 * keypoints[i] / total
                keypoints[i] = min(max(edge, -1.0), 1.0)
            keypoints[n] = 1.0
            pixel = np.float64(blurry[y, x])
            if taps == 1:  # one tap: the pixel itself (the same products as the loop below)
                for i in range(n):
                    slope[i] = raw[n + i] * pixel
                    intercept[i] = (raw[2 * n + i] + 1.0) * pixel
            else:
                # The k x k neighbourhood of the blurry frame, replicate padding, row-major taps.
                for dy in range(k):
                    yy = min(max(y + dy - radius, 0), height - 1)
                    for dx in range(k):
                        xx = min(max(x + dx - radius, 0), width - 1)
                        neighbourhood[dy * k + dx] = blurry[yy, xx]
                # Segment coefficients: taps contracted with the neighbourhood; the intercepts
                # are residual to the identity kernel (centre tap + 1).
                for i in range(n):
                    m = 0.0
                    b = 0.0
                    for tap in range(taps):
                        m += raw[n + i * taps + tap] * neighbourhood[tap]
                        w = raw[n + n * taps + i * taps + tap]
                        if tap == centre:
                            w += 1.0
                        b += w * neighbourhood[tap]
                    slope[i] = m
                    intercept[i] = b
            if normalization == 0:  # exact IN: the exposure mean of L equals the blurry pixel
                area = 0.0
                for i in range(n):
                    t0 = keypoints[i]
                    t1 = keypoints[i + 1]
                    area += slope[i] * (t1 * t1 - t0 * t0) * 0.5 + intercept[i] * (t1 - t0)
                c = pixel - area / 2.0
                for i in range(n):
                    intercept[i] += c
            mean = 0.0
            segment = 0
            for j in range(frames):
                t = tau[j]
                if not ascending:  # else the segment only moves forward: carry it
                    segment = 0
                while segment < n - 1 and t >= keypoints[segment + 1]:
                    segment += 1
                values[j] = intercept[segment] + slope[segment] * t
                mean += values[j]
            shift = pixel - mean / frames if normalization == 1 else 0.0
            for j in range(frames):
                out[j, y, x] = min(max(values[j] + shift, 0.0), 1.0)


_kernel = ParallelKernel(_render_kernel, cache=True, nogil=True) if AVAILABLE else None


def render_cells(
    cells: NDArray[np.float32],
    blurry: NDArray[np.float32],
    tau: NDArray[np.float32],
    n_segments: int,
    kernel_size: int,
    normalization: str = 'exact',
    threads: int | None = None,
) -> NDArray[np.float32]:
    """Frames (N, H, W) float32 in [0, 1] from raw spiking parameters.

    ``cells``: (Hb, Wb, s, s, P) float32, output pixel (y, x) in cell (y // s, x // s, y % s,
    x % s), with P = n + 2 n k^2 raw values in the order DeblurSRNet decodes them (width logits,
    slopes, residual intercepts); ``blurry``: (H, W); ``tau``: (N,) normalized times in [-1, 1];
    ``threads``: numba threads over the rows (default: numba's setting).
    """
    if not AVAILABLE:
        raise InputError('the fused CPU renderer needs numba (pip install numba)')
    if normalization not in NORMALIZATION_CODES:
        raise InputError(
            f'normalization must be one of {tuple(NORMALIZATION_CODES)}, got {normalization!r}'
        )
    taps = kernel_size * kernel_size
    expected = n_segments + 2 * n_segments * taps
    if cells.ndim != 5 or cells.shape[2] != cells.shape[3] or cells.shape[4] != expected:
        raise InputError(
            f'cells must be (Hb, Wb, s, s, P={expected}) for n={n_segments}, k={kernel_size}, '
            f'got shape {cells.shape}'
        )
    height, width = blurry.shape
    s = cells.shape[2]
    if cells.shape[0] * s < height or cells.shape[1] * s < width:
        raise InputError(f'cells {cells.shape} do not cover a {height} x {width} frame')
    if threads is not None:
        numba.set_num_threads(max(1, min(int(threads), numba.config.NUMBA_NUM_THREADS)))
    out = np.empty((tau.shape[0], height, width), dtype=np.float32)
    tau = np.ascontiguousarray(tau, dtype=np.float32)
    with np.errstate(over='ignore', under='ignore'):  # the kernel redoes those pixels
        exps = np.exp(cells[..., :n_segments])
    _kernel(
        cells,
        exps,
        np.ascontiguousarray(blurry, dtype=np.float32),
        tau,
        n_segments,
        kernel_size,
        NORMALIZATION_CODES[normalization],
        bool(np.all(tau[1:] >= tau[:-1])),  # the usual, ascending timestamps
        out,
    )
    return out
