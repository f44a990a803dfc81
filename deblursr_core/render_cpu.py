"""The fused CPU renderer: raw head output -> clipped sharp frames in one pass over the pixels.

``spiking.render_spikes`` (torch) is the reference and the training path: it decodes the raw
parameters into keypoints, slopes and intercepts planes, contracts the kernel taps, adds the
integral constant and gathers every (timestamp, pixel)'s segment, each step a pass over memory.
On a CPU at inference those passes, not arithmetic, are the cost; this module does all of it in
one pass over the rows, compiled by numba, and writes each output value once:

    softmax(width logits) -> keypoints -> k x k taps . neighbourhood -> c (exact IN)
    -> for every timestamp: its segment (a select per keypoint), intercept + slope * tau
    -> (discrete IN) -> clip [0, 1]

A row's parameters are laid out as one plane per parameter and every step is a loop over the
row's pixels in float32, which LLVM vectorizes (8 lanes with AVX2), the softmax's exponential
included (``vector_math.exp_shifted``). At 260 x 346, 14 timestamps, n = 6, one thread on an AVX2
CPU, `fast`'s parameters: 4.9 ms, where a pixel at a time in float64, with a segment search per
timestamp and numpy's exp beforehand, took 9.6 ms.

Same mathematics as the torch path, which is float32 too; ``test/core/test_render_cpu.py``
checks them against each other. A timestamp within float32 rounding of a keypoint can fall on
either side of it in the two paths (one value in 1.3 M, measured on `fast`'s parameters).
Bands of rows run on several threads at once (``threads``).

Two inputs: ``render_cells`` takes the whole head output, each pixel's parameters together
(gathered into a row's planes as it goes); ``render_planes`` a chunk of rows already as planes,
as the per-pixel head hands it over (``PixelHead.forward_chunks``). `default`'s 190 parameters a
pixel cost more to write out whole and gather back than to render: at 260 x 346 on one thread
its renderer took 8.5 ms on chunks of planes in the cache against 16 on the whole output
(random parameters, the same frames), and the whole deblur 0.96x (docs/PERFORMANCE.md). Both
render a row with ``_render_row``.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from deblursr_core.compiled import numba, run_parallel, thread_bands
from deblursr_core.errors import InputError
from deblursr_core.vector_math import exp_shifted

__all__ = ['AVAILABLE', 'NORMALIZATION_CODES', 'render_cells', 'render_planes']

NORMALIZATION_CODES = {'exact': 0, 'discrete': 1, 'none': 2}

AVAILABLE = numba is not None


def _render_row(params, r, blurry, y, tau, n, k, normalization, out, scratch):  # pragma: no cover
    """Output row y of every frame from its pixels' raw parameters ``params[:, r]`` (a (P, R, W)
    C-contiguous array: ``params[q, r]`` is parameter q's row, a C-contiguous view that LLVM
    vectorizes). Each timestamp's value is chosen among the n segments by a select per keypoint
    (the last one at or before it), not a search per pixel. ``scratch``: ``_scratch``'s
    buffers."""
    height, width = blurry.shape
    taps = k * k
    radius = k // 2
    centre = taps // 2
    frames = tau.shape[0]
    zero = np.float32(0.0)
    one_ = np.float32(1.0)
    two = np.float32(2.0)
    half = np.float32(0.5)
    widths, keypoints, slope, intercept, rows, values, line, bits = scratch
    total = rows[0]
    pixel = rows[1]
    value = rows[2]
    mean = rows[3]
    # softmax(width logits), shifted by the pixel's largest logit (as torch.softmax):
    # exp(l - max) <= 1, the sum >= 1
    top = total
    top[:] = params[0, r]
    for i in range(1, n):
        row = params[i, r]
        for x in range(width):
            top[x] = max(top[x], row[x])
    for i in range(n):
        exp_shifted(params[i, r], top, widths[i], bits)
    total[:] = zero
    for i in range(n):
        row = widths[i]
        for x in range(width):
            total[x] += row[x]
    # Keypoints (spiking.keypoints_from_logits): widths = 2 softmax(logits), summed.
    edge = value
    edge[:] = -one_
    keypoints[0] = -one_
    keypoints[n] = one_
    for i in range(1, n):
        row = keypoints[i]
        e = widths[i - 1]
        for x in range(width):
            edge[x] += two * e[x] / total[x]
            row[x] = min(max(edge[x], -one_), one_)
    src = blurry[y]
    for x in range(width):
        pixel[x] = src[x]
    if taps == 1:  # one tap: the pixel itself (the same products as the taps below)
        for i in range(n):
            rs = params[n + i, r]
            ri = params[2 * n + i, r]
            m = slope[i]
            b = intercept[i]
            for x in range(width):
                m[x] = rs[x] * pixel[x]
                b[x] = (ri[x] + one_) * pixel[x]
    else:
        # Segment coefficients: the k x k taps (row-major, replicate padding) contracted
        # with the neighbourhood; the intercepts are residual to the identity kernel
        # (centre tap + 1).
        slope[:] = 0.0
        intercept[:] = 0.0
        for dy in range(k):
            src = blurry[min(max(y + dy - radius, 0), height - 1)]
            for x in range(width):
                line[radius + x] = src[x]
            for q in range(radius):
                line[q] = src[0]
                line[radius + width + q] = src[width - 1]
            for dx in range(k):
                tap = dy * k + dx
                near = line[dx : dx + width]
                one = one_ if tap == centre else zero
                for i in range(n):
                    rs = params[n + i * taps + tap, r]
                    ri = params[n + n * taps + i * taps + tap, r]
                    m = slope[i]
                    b = intercept[i]
                    for x in range(width):
                        m[x] += rs[x] * near[x]
                        b[x] += (ri[x] + one) * near[x]
    if normalization == 0:  # exact IN: the exposure mean of L equals the blurry pixel
        area = value
        area[:] = zero
        for i in range(n):
            k0 = keypoints[i]
            k1 = keypoints[i + 1]
            m = slope[i]
            b = intercept[i]
            for x in range(width):
                area[x] += m[x] * (k1[x] * k1[x] - k0[x] * k0[x]) * half + b[x] * (k1[x] - k0[x])
        for x in range(width):
            area[x] = pixel[x] - area[x] / two
        for i in range(n):
            b = intercept[i]
            for x in range(width):
                b[x] += area[x]
    for j in range(frames):
        t = tau[j]
        here = values[j] if normalization == 1 else value
        m = slope[0]
        b = intercept[0]
        for x in range(width):
            here[x] = b[x] + m[x] * t
        for i in range(1, n):
            m = slope[i]
            b = intercept[i]
            start = keypoints[i]
            for x in range(width):
                later = b[x] + m[x] * t
                here[x] = later if t >= start[x] else here[x]
        if normalization != 1:
            dst = out[j, y]
            for x in range(width):
                dst[x] = min(max(here[x], zero), one_)
    if normalization == 1:  # discrete IN: the mean over the timestamps is the pixel
        mean[:] = 0.0
        for j in range(frames):
            here = values[j]
            for x in range(width):
                mean[x] += here[x]
        for x in range(width):
            mean[x] = pixel[x] - mean[x] / frames
        for j in range(frames):
            here = values[j]
            dst = out[j, y]
            for x in range(width):
                dst[x] = min(max(here[x] + mean[x], zero), one_)


def _scratch(width, n, k, frames, normalization):  # pragma: no cover - compiled
    """A row's working planes for ``_render_row``: one plane per quantity, so that every step
    is a loop over the row's pixels that LLVM vectorizes (rows of C-contiguous arrays: a view
    with a stride is not vectorized)."""
    radius = k // 2
    return (
        np.empty((n, width), np.float32),  # widths
        np.empty((n + 1, width), np.float32),  # keypoints
        np.empty((n, width), np.float32),  # slope
        np.empty((n, width), np.float32),  # intercept
        np.empty((4, width), np.float32),  # total, pixel, value, mean
        np.empty((frames if normalization == 1 else 1, width), np.float32),  # values
        np.empty(width + 2 * radius, np.float32),  # a blurry row, replicate-padded
        np.empty(width, np.int32),  # bits
    )


def _render_kernel(cells, blurry, tau, n, k, normalization, first, last, out):  # pragma: no cover
    # Rows first to last - 1: render_cells runs bands of rows on several threads at once.
    width = blurry.shape[1]
    s = cells.shape[2]
    params = cells.shape[4]
    raw = np.empty((params, 1, width), np.float32)  # the row's parameters, one plane each
    scratch = _scratch(width, n, k, tau.shape[0], normalization)
    for y in range(first, last):
        yb = y // s
        dy_cell = y - yb * s
        xb = 0
        dx_cell = 0
        for x in range(width):
            # the pixel's cell, counted along the row (an integer division per pixel cost
            # more than the rest of its keypoints)
            src = cells[yb, xb, dy_cell, dx_cell]
            for q in range(params):
                raw[q, 0, x] = src[q]
            dx_cell += 1
            if dx_cell == s:
                dx_cell = 0
                xb += 1
        _render_row(raw, 0, blurry, y, tau, n, k, normalization, out, scratch)


def _render_planes_kernel(planes, row0, blurry, tau, n, k, normalization, out):  # pragma: no cover
    # planes (P, R, W): the raw parameters of output rows row0 .. row0 + R - 1
    scratch = _scratch(blurry.shape[1], n, k, tau.shape[0], normalization)
    for j in range(planes.shape[1]):
        _render_row(planes, j, blurry, row0 + j, tau, n, k, normalization, out, scratch)


# error_model='numpy': a float division is not checked for a zero divisor (a branch that stops
# the loops from vectorizing; every divisor here is >= 1)
if AVAILABLE:
    _jit = numba.njit(cache=True, nogil=True, error_model='numpy')
    _scratch = _jit(_scratch)
    _render_row = _jit(_render_row)
    _kernel = _jit(_render_kernel)
    _planes_kernel = _jit(_render_planes_kernel)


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
    ``threads``: bands of rows rendered at once on that many threads (``compiled.run_parallel``;
    default: numba's thread count).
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
    out = np.empty((tau.shape[0], height, width), dtype=np.float32)
    args = (
        cells,
        np.ascontiguousarray(blurry, dtype=np.float32),
        np.ascontiguousarray(tau, dtype=np.float32),
        n_segments,
        kernel_size,
        NORMALIZATION_CODES[normalization],
    )
    threads = numba.get_num_threads() if threads is None else max(1, int(threads))
    bands = thread_bands(height, threads)
    run_parallel([(_kernel, (*args, lo, hi, out)) for lo, hi in bands], threads)
    return out


def render_planes(
    planes: NDArray[np.float32],
    row0: int,
    blurry: NDArray[np.float32],
    tau: NDArray[np.float32],
    n_segments: int,
    kernel_size: int,
    normalization: str,
    out: NDArray[np.float32],
) -> None:
    """Rows row0 .. row0 + R - 1 of the frames ``out`` (N, H, W) float32 from their raw
    parameters as planes (P, R, W), channel-first: a chunk of rows as the per-pixel head hands
    it over while it is in the cache (``PixelHead.forward_chunks``), so that no pixel's
    parameters are written out whole and transposed back (``render_cells``' input: 190 values
    a pixel for `default`, 69 MB at 260 x 346). The same values as ``render_cells`` on the
    same parameters; one thread."""
    if not AVAILABLE:
        raise InputError('the fused CPU renderer needs numba (pip install numba)')
    if normalization not in NORMALIZATION_CODES:
        raise InputError(
            f'normalization must be one of {tuple(NORMALIZATION_CODES)}, got {normalization!r}'
        )
    expected = n_segments + 2 * n_segments * kernel_size * kernel_size
    height, width = blurry.shape
    if (
        planes.ndim != 3
        or planes.shape[0] != expected
        or planes.shape[2] != width
        or not 0 <= row0 <= height - planes.shape[1]
    ):
        raise InputError(
            f'planes must be (P={expected}, R, W={width}) for n={n_segments}, k={kernel_size} '
            f'with rows {row0} .. {row0} + R inside the {height}-row frame, got {planes.shape}'
        )
    if out.shape != (tau.shape[0], height, width) or out.dtype != np.float32:
        raise InputError(f'out must be float32 {(tau.shape[0], height, width)}, got {out.shape}')
    _planes_kernel(
        np.ascontiguousarray(planes, dtype=np.float32),
        int(row0),
        np.ascontiguousarray(blurry, dtype=np.float32),
        np.ascontiguousarray(tau, dtype=np.float32),
        n_segments,
        kernel_size,
        NORMALIZATION_CODES[normalization],
        out,
    )
