"""The compiled kernels (numba) of the fast contrast-threshold estimate (``threshold.py``).

Everything is per pixel or per event, float32 where the values allow it, and written so that
the inner loops vectorize: views rather than offset indices (numba checks ``a[i + r]`` for a
negative index, which stops LLVM from vectorizing: 10x slower), contiguous rows, no BLAS (its
threads spin after each call, beside numba's and torch's). The events are visited in time
order, twice, as contiguous arrays (``events_scan.event_fields``): pass 1 (``pixel_pass``)
finds each pixel's level range, count and reference windows; pass 2 (``level_pass``) fills the
level histogram. ``test/core/test_threshold.py``
checks the kernels against numpy and scipy.
"""

from __future__ import annotations

import numpy as np

from deblursr_core.compiled import numba
from deblursr_core.vector_math import log_in_place

__all__ = [
    'AVAILABLE',
    'basis_stack',
    'basis_values',
    'box_tables',
    'count_positive',
    'dilated_masks',
    'eigenvectors',
    'energy',
    'gradients_at',
    'interpolate',
    'log_level_sums',
    'pixel_pass',
    'polarity_keep',
    'reference_indices',
    'reference_stack',
]

AVAILABLE = numba is not None


def gradients_at(stack, weights, at, out):
    """np.gradient(gaussian_filter(image, sigma)) (scipy's 'reflect' mode) at the flat indices
    ``at`` of the padded image (H + 2, W + 2), for each image of a (C, H, W) float32 stack, into
    out (2, C, M) (x, then y). One compiled call for the stack (``_gradients``): each image
    smoothed by the separable ``weights`` into the middle of one (H + 2, W + 2) buffer (the rows'
    pass, then the columns', each a multiply-add of whole rows that LLVM vectorizes: 9 images at
    260 x 346 in 0.55 ms against 0.59 for OpenCV's filter called per image), then its rows and
    columns continued linearly and the differences taken while the buffer is in cache, along the
    runs of consecutive indices in ``at`` (``_runs``: the moving pixels come in stretches of
    rows, and a stretch's differences vectorize where a gather per index does not). Images
    smaller than the Gaussian's radius take OpenCV's filter (its borders reflect repeatedly)."""
    channels, h, w = stack.shape
    taps = weights.size
    runs = _runs(at)
    if 4 * (runs.size - 1) > at.size:  # runs of under 4 on average (every 2nd column): a gather
        runs = runs[:0]
    if min(h, w) < taps // 2:  # reflected more than once: OpenCV's filter, then the differences
        import cv2  # opencv-python-headless: a requirement

        smooth = np.empty((h + 2, w + 2), np.float32)
        kernel = np.ascontiguousarray(weights, dtype=np.float32)
        for c in range(channels):
            cv2.sepFilter2D(
                np.ascontiguousarray(stack[c], dtype=np.float32), cv2.CV_32F, kernel, kernel,
                dst=smooth[1 : h + 1, 1 : w + 1], borderType=cv2.BORDER_REFLECT,
            )  # fmt: skip
            _border_gradients(smooth, at, runs, out[0, c], out[1, c])
        return
    _gradients(
        np.ascontiguousarray(stack, dtype=np.float32),
        np.ascontiguousarray(weights, dtype=np.float32),
        at, runs, out,
        np.empty((h + 2, w + 2), np.float32),  # the smoothed image, padded by one pixel
        np.empty((h, w), np.float32),  # the rows' pass
        np.empty(w + taps, np.float32),  # a row with its reflected ends
    )  # fmt: skip


def _reflected(i, n):  # pragma: no cover - compiled
    """scipy.ndimage's 'reflect' index (d c b a | a b c d) for -n <= i < 2n (the general,
    periodic one, with its division, cost the smoothing 20 %: ``gradients_at`` takes OpenCV's
    filter for images that a reflection does not cover)."""
    if i < 0:
        i = -i - 1
    if i >= n:
        i = 2 * n - i - 1
    return min(max(i, 0), n - 1)


def _row_taps_kernel(weights, line, dst, w):  # pragma: no cover - compiled
    """The rows' pass: dst[x] = sum_k weights[k] line[x + k] (``line``: the row with its
    reflected ends); five taps (the estimates' Gaussians) in one pass, any other count a pass a
    tap."""
    if weights.size == 5:
        w0, w1, w2, w3, w4 = weights[0], weights[1], weights[2], weights[3], weights[4]
        a, b, c, d, e = (
            line[0:w],
            line[1 : w + 1],
            line[2 : w + 2],
            line[3 : w + 3],
            line[4 : w + 4],
        )
        for x in range(w):
            dst[x] = w0 * a[x] + w1 * b[x] + w2 * c[x] + w3 * d[x] + w4 * e[x]
        return
    w0 = weights[0]
    for x in range(w):
        dst[x] = w0 * line[x]
    for k in range(1, weights.size):
        src = line[k : k + w]
        wk = weights[k]
        for x in range(w):
            dst[x] += wk * src[x]


def _column_taps_kernel(weights, rows, y, dst):  # pragma: no cover - compiled
    """The columns' pass for output row y: dst = sum_k weights[k] rows[y - r + k] (rows
    reflected at the image's ends), as ``_row_taps``."""
    h, w = rows.shape
    r = weights.size // 2
    if weights.size == 5:
        w0, w1, w2, w3, w4 = weights[0], weights[1], weights[2], weights[3], weights[4]
        a, b = rows[_reflected(y - 2, h)], rows[_reflected(y - 1, h)]
        c, d, e = rows[_reflected(y, h)], rows[_reflected(y + 1, h)], rows[_reflected(y + 2, h)]
        for x in range(w):
            dst[x] = w0 * a[x] + w1 * b[x] + w2 * c[x] + w3 * d[x] + w4 * e[x]
        return
    first = rows[_reflected(y - r, h)]
    w0 = weights[0]
    for x in range(w):
        dst[x] = w0 * first[x]
    for k in range(1, weights.size):
        src = rows[_reflected(y - r + k, h)]
        wk = weights[k]
        for x in range(w):
            dst[x] += wk * src[x]


def _gradients_kernel(stack, weights, at, runs, out, smooth, rows, line):  # pragma: no cover
    """gradients_at's compiled part: per image the separable smoothing (scipy's 'reflect'
    borders) into the middle of ``smooth``, then ``_border_gradients``."""
    channels, h, w = stack.shape
    r = weights.size // 2
    for c in range(channels):
        image = stack[c]
        for y in range(h):
            src = image[y]
            middle = line[r : r + w]
            for x in range(w):
                middle[x] = src[x]
            for i in range(r):
                line[r - 1 - i] = src[_reflected(-1 - i, w)]
                line[r + w + i] = src[_reflected(w + i, w)]
            _row_taps(weights, line, rows[y], w)
        for y in range(h):
            _column_taps(weights, rows, y, smooth[y + 1][1 : w + 1])
        _border_gradients(smooth, at, runs, out[0, c], out[1, c])


def _runs_kernel(at):  # pragma: no cover - compiled
    """The first position of each run of consecutive values in ``at`` (at[k + 1] = at[k] + 1),
    and at.size after the last."""
    starts = np.empty(at.size + 1, np.int64)
    n = 0
    for k in range(at.size):
        if k == 0 or at[k] != at[k - 1] + 1:
            starts[n] = k
            n += 1
    starts[n] = at.size
    return starts[: n + 1]


def _border_gradients_kernel(image, at, runs, out_x, out_y):  # pragma: no cover - compiled
    """The (H + 2, W + 2) buffer's border continues its rows and columns linearly
    (f[-1] = 2 f[0] - f[1]), so that np.gradient's one-sided differences at the image's borders
    are central ones there too; then the central differences at ``at``, a run of consecutive
    indices at a time (``runs``: each run's first position in ``at``, then at.size), over
    views from index 0, which LLVM vectorizes; with ``runs`` empty, a gather per index."""
    h, w = image.shape[0] - 2, image.shape[1] - 2
    two = np.float32(2.0)
    half = np.float32(0.5)
    stride = w + 2
    for yy in range(1, h + 1):
        row = image[yy]
        if w == 1:
            row[0] = row[2] = row[1]
        else:
            row[0] = two * row[1] - row[2]
            row[w + 1] = two * row[w] - row[w - 1]
    if h == 1:
        image[0] = image[1]
        image[2] = image[1]
    else:
        top, first, second = image[0], image[1], image[2]
        bottom, last, before = image[h + 1], image[h], image[h - 1]
        for xx in range(w + 2):
            top[xx] = two * first[xx] - second[xx]
            bottom[xx] = two * last[xx] - before[xx]
    flat = image.reshape(-1)
    if runs.size == 0:  # no runs given: a gather per index
        for k in range(at.size):
            i = at[k]
            out_x[k] = half * (flat[i + 1] - flat[i - 1])
            out_y[k] = half * (flat[i + stride] - flat[i - stride])
        return
    for r in range(runs.size - 1):
        k0, k1 = runs[r], runs[r + 1]
        i = np.int64(at[k0])
        n = k1 - k0
        left, right = flat[i - 1 : i - 1 + n], flat[i + 1 : i + 1 + n]
        up, down = flat[i - stride : i - stride + n], flat[i + stride : i + stride + n]
        gx, gy = out_x[k0:k1], out_y[k0:k1]
        for k in range(n):
            gx[k] = half * (right[k] - left[k])
            gy[k] = half * (down[k] - up[k])


def _reference_indices_kernel(t, references):  # pragma: no cover - compiled
    """edi.reference_windows' windows as event indices: window j holds the j-th
    ``references``-quantile of the events by count, its reference time the middle of its first
    and last event's; returns, per reference, the number of events up to its time (ascending:
    the windows follow each other) and the first and end index of the events in its window's
    time span (ties at its ends included; an empty window is (0, 0))."""
    n = t.size
    step = n / references  # np.linspace(0, n, R + 1).astype(np.int64): j * step, then n
    snap = np.empty(references, np.int64)
    win_lo = np.zeros(references, np.int64)
    win_hi = np.zeros(references, np.int64)
    for j in range(references):
        lo = np.int64(j * step)
        hi = n if j + 1 == references else np.int64((j + 1) * step)
        if hi <= lo:  # fewer events than windows
            time = t[min(lo, n - 1)]
        else:
            first, last = t[lo], t[hi - 1]
            time = (first + last) // 2
            win_lo[j] = _search(t, first, False, 0)
            win_hi[j] = _search(t, last + 1, True, win_lo[j])
        snap[j] = _search(t, time, True, 0)
    return snap, win_lo, win_hi


def _search_kernel(t, value, right, lo):  # pragma: no cover - compiled
    """np.searchsorted(t[lo:], value, 'right' if right else 'left') + lo, on a strided field."""
    hi = t.size
    while lo < hi:
        mid = (lo + hi) // 2
        if t[mid] < value or (right and t[mid] == value):
            lo = mid + 1
        else:
            hi = mid
    return lo


def _count_positive_kernel(p):  # pragma: no cover - compiled
    """The number of ON events (p > 0): numpy's comparison on the strided field costs 0.1 ms at
    90 k events."""
    count = 0
    for i in range(p.size):
        count += p[i] > 0
    return count


def _eigenvectors_kernel(gram):  # pragma: no cover - compiled
    """The eigenvectors of a small symmetric matrix as columns, by descending eigenvalue
    (cyclic Jacobi rotations to machine precision): numpy's LAPACK call costs 30-100 us for
    the 8 x 8 Gram matrix, this a few."""
    n = gram.shape[0]
    a = gram.copy()
    v = np.eye(n)
    for _ in range(100):
        off = 0.0
        scale = 0.0
        for i in range(n):
            scale += a[i, i] * a[i, i]
            for j in range(i + 1, n):
                off += a[i, j] * a[i, j]
        if off <= 1e-30 * scale or off == 0.0:
            break
        for i in range(n - 1):
            for j in range(i + 1, n):
                if a[i, j] == 0.0:
                    continue
                theta = (a[j, j] - a[i, i]) / (2.0 * a[i, j])
                tan = np.sign(theta) / (abs(theta) + np.sqrt(theta * theta + 1.0))
                if theta == 0.0:
                    tan = 1.0
                cos = 1.0 / np.sqrt(tan * tan + 1.0)
                sin = tan * cos
                for k in range(n):  # columns i, j of a R
                    aki, akj = a[k, i], a[k, j]
                    a[k, i] = cos * aki - sin * akj
                    a[k, j] = sin * aki + cos * akj
                for k in range(n):  # rows i, j of R^T a R
                    aik, ajk = a[i, k], a[j, k]
                    a[i, k] = cos * aik - sin * ajk
                    a[j, k] = sin * aik + cos * ajk
                for k in range(n):
                    vki, vkj = v[k, i], v[k, j]
                    v[k, i] = cos * vki - sin * vkj
                    v[k, j] = sin * vki + cos * vkj
    values = np.empty(n)
    for i in range(n):
        values[i] = a[i, i]
    order = np.argsort(-values)
    out = np.empty((n, n))
    for q in range(n):
        out[:, q] = v[:, order[q]]
    return out


def _pixel_pass_kernel(pixel, p, size, win_lo, win_hi):  # pragma: no cover - compiled
    """Pass 1 over the events (flat ``pixel``, polarity ``p``): per pixel (level, lowest
    level, highest level, flags), flags = events (saturating at 2) | bit (2 + j) where the
    pixel fires among events win_lo[j]: win_hi[j] (the reference windows, in order; empty ones
    are (0, 0))."""
    refs = win_lo.size
    n = pixel.size
    state = np.zeros((size, 4), np.int32)
    # The events cut where a window starts or ends: each stretch lies wholly inside or outside
    # every window, so its bits are found once, not per event (windows may share tied events).
    cuts = np.empty(2 * refs + 2, np.int64)
    cuts[0], cuts[1] = 0, n
    for j in range(refs):
        cuts[2 + 2 * j] = min(max(win_lo[j], 0), n)
        cuts[3 + 2 * j] = min(max(win_hi[j], 0), n)
    cuts.sort()
    for s in range(cuts.size - 1):
        lo, hi = cuts[s], cuts[s + 1]
        if hi <= lo:
            continue
        bits = 0
        for j in range(refs):
            if win_lo[j] < win_hi[j] and win_lo[j] <= lo and hi <= win_hi[j]:
                bits |= 1 << (j + 2)
        stretch, polarity = pixel[lo:hi], p[lo:hi]  # views: LLVM's loop from 0 is 15 % faster
        for i in range(stretch.size):
            row = state[stretch[i]]
            level = row[0] + polarity[i]
            row[0] = level
            row[1] = min(row[1], level)
            row[2] = max(row[2], level)
            row[3] = (row[3] | bits) + (1 if (row[3] & 3) < 2 else 0)
    return state


def _masks_kernel(state, height, width, margin):  # pragma: no cover - compiled
    """(H, W) uint16: bit 15 where a pixel with >= 2 events is within ``margin`` (the moving
    mask), bit j where reference window j's events are (edi.reference_windows' dilations:
    (2 margin + 1)^2 maximum filters); and the moving mask's bounding box (y0, y1, x0, x1),
    (0, 0, 0, 0) where nothing moves (numpy's reductions over the mask took 0.09 ms)."""
    flags = np.empty((height, width), np.uint16)
    y0, y1, x0, x1 = height, -1, width, -1
    for yy in range(height):
        for xx in range(width):
            value = state[yy * width + xx, 3]
            flags[yy, xx] = np.uint16(((value >> 2) & 0x7FFF) | ((value & 2) << 14))
            if value & 2:  # two events or more: moving, and within the margin of it too
                y0, y1 = min(y0, yy), max(y1, yy)
                x0, x1 = min(x0, xx), max(x1, xx)
    box = np.zeros(4, np.int64)
    if y1 >= 0:
        box[0], box[1] = max(y0 - margin, 0), min(y1 + margin + 1, height)
        box[2], box[3] = max(x0 - margin, 0), min(x1 + margin + 1, width)
    rows = np.zeros((height, width), np.uint16)
    line = np.zeros(width + 2 * margin, np.uint16)
    middle = line[margin : margin + width]
    for yy in range(height):
        middle[:] = flags[yy]
        out = rows[yy]
        for k in range(2 * margin + 1):
            shifted = line[k : k + width]
            for xx in range(width):
                out[xx] |= shifted[xx]
    grown = np.zeros((height, width), np.uint16)
    for yy in range(height):
        out = grown[yy]
        for src in range(max(0, yy - margin), min(height, yy + margin + 1)):
            row = rows[src]
            for xx in range(width):
                out[xx] |= row[xx]
    return grown, box


def _box_tables_kernel(state, grown, frame, box, eps, step, screen):  # pragma: no cover
    """Inside the box (y0, y1, x0, x1): the moving pixels on the frame's lattice of every
    ``step``-th row and column (flat indices in the box padded by one pixel) and their window
    bits, those on every ``screen``-th row of the lattice first (``screened``: how many; the
    search's grid sums its energy over them), each part in row order; the pixels with events
    (box-flat and frame-flat indices),
    their beta = B / (B + eps), top level, histogram slots (``offset``) and the slot of level
    0; the frame-wide ``cursor`` (that slot; -1 outside the box). One pass over the box into
    arrays of its size, returned as their filled heads (a counting pass first cost 0.15 ms),
    then ``screened``."""
    h, w = frame.shape
    y0, y1, x0, x1 = box[0], box[1], box[2], box[3]
    bw = x1 - x0
    size = (y1 - y0) * bw
    padded = np.empty(size, np.int32)  # moving pixels, flat in the (bh + 2, bw + 2) padded box
    bits = np.empty(size, np.uint16)
    local = np.empty(size, np.int64)
    pixel_of = np.empty(size, np.int64)
    beta = np.empty(size, np.float32)
    top = np.empty(size, np.int32)
    start = np.empty(size, np.int32)
    offset = np.empty(size + 1, np.int64)
    cursor = np.full(h * w, -1, np.int32)  # 4 bytes: the pass over the events stays in cache
    offset[0] = 0
    first_column = x0 + (step - x0 % step) % step  # the lattice's first column in the box
    e = np.float32(eps)
    i = 0
    screened = 0
    for part in range(2):  # the screened rows, then the others
        for yy in range(y0 + (step - y0 % step) % step, y1, step):
            if (((yy // step) % screen) == 0) != (part == 0):
                continue
            flags = grown[yy]
            for xx in range(first_column, x1, step):
                if flags[xx] >> 15:
                    bits[i] = flags[xx] & np.uint16(0x7FFF)
                    padded[i] = (yy - y0 + 1) * (bw + 2) + (xx - x0 + 1)
                    i += 1
        if part == 0:
            screened = i
    k = 0
    for yy in range(y0, y1):
        row = frame[yy]
        for xx in range(x0, x1):
            pixel = yy * w + xx
            if state[pixel, 3] & 3:
                local[k] = (yy - y0) * bw + (xx - x0)
                pixel_of[k] = pixel
                b = row[xx]
                beta[k] = b / (b + e)
                top[k] = state[pixel, 2]
                offset[k + 1] = offset[k] + state[pixel, 2] - state[pixel, 1] + 1
                start[k] = offset[k] - state[pixel, 1]
                cursor[pixel] = start[k]
                k += 1
    return (
        padded[:i], bits[:i], local[:k], pixel_of[:k], beta[:k], top[:k], start[:k],
        offset[: k + 1], cursor, screened,
    )  # fmt: skip


def _level_pass_kernel(share, pixel, p, start, stop, cursor, hist):  # pragma: no cover
    """Pass 2, events ``start:stop``: each ends its pixel's piece at the current level (+ its
    time, ``share``: in exposures) and starts one at the next (- its time), so no per-pixel
    "last event time" is kept; pixels outside the box (cursor -1) are skipped. float32: the
    histogram and the cursors stay in cache; the shares are exact to about 1e-7."""
    times, pixels, polarity = share[start:stop], pixel[start:stop], p[start:stop]
    for i in range(pixels.size):  # from 0 over views: 30 % faster than range(start, stop)
        here = pixels[i]
        slot = cursor[here]
        if slot < 0:
            continue
        now = times[i]
        hist[slot] += now
        slot += polarity[i]
        cursor[here] = slot
        hist[slot] -= now


def _reference_stack_kernel(share, pixel, p, snap, tables, log_frame):  # pragma: no cover
    """Pass 2, taking the levels S_r at the reference times on the way; the histogram (shares
    of the exposure). Returns it and the (R + 1, H, W) stack beta S_r | log(B + eps) on the box,
    whose smoothed gradients are D_r and A."""
    local, pixel_of, beta, start, offset, cursor = tables
    bh, bw = log_frame.shape
    refs = snap.size
    hist = np.zeros(offset[-1], np.float32)
    stack = np.zeros((refs + 1, bh, bw), np.float32)
    done = 0
    for j in range(refs):
        _level_pass(share, pixel, p, done, snap[j], cursor, hist)
        done = snap[j]
        flat = stack[j].reshape(-1)  # each pixel's level now, into the stack at once
        for k in range(local.size):
            flat[local[k]] = beta[k] * np.float32(cursor[pixel_of[k]] - start[k])
    _level_pass(share, pixel, p, done, pixel.size, cursor, hist)
    for k in range(local.size):
        hist[cursor[pixel_of[k]]] += np.float32(1.0)  # the last piece ends with the exposure
    stack[refs] = log_frame
    return hist, stack


def _log_sums_kernel(hist, offset, cs):  # pragma: no cover - compiled
    """(C, P): the log of the sum over pixel k's levels l of h_l exp(c (l - top_k)) for each c,
    log m_c without its largest term c top (every term of the sum is <= 1). Horner's rule in
    x = exp(-c) from the lowest level up, float32, eight candidates at a time in scalars
    (LLVM keeps them in one vector register: 0.6 against 0.77 ms for an array of them; a
    float64 table of powers, 0.9): every term is positive, the sums agree to about 5e-7."""
    count = cs.size
    pixels = offset.size - 1
    sums = np.empty((count, pixels), np.float32)
    tiny = np.float32(1e-37)
    x = np.zeros(count + 8, np.float32)  # past the candidates: x = 0, rows not written
    for i in range(count):
        x[i] = np.float32(np.exp(-cs[i]))
    for first in range(0, count, 8):
        x0, x1, x2, x3 = x[first], x[first + 1], x[first + 2], x[first + 3]
        x4, x5, x6, x7 = x[first + 4], x[first + 5], x[first + 6], x[first + 7]
        block = min(count - first, 8)
        for k in range(pixels):
            a0 = a1 = a2 = a3 = a4 = a5 = a6 = a7 = np.float32(0.0)
            for j in range(offset[k], offset[k + 1]):
                h = hist[j]
                a0, a1, a2, a3 = a0 * x0 + h, a1 * x1 + h, a2 * x2 + h, a3 * x3 + h
                a4, a5, a6, a7 = a4 * x4 + h, a5 * x5 + h, a6 * x6 + h, a7 * x7 + h
            sums[first, k] = max(a0, tiny)
            if block == 8:
                sums[first + 1, k] = max(a1, tiny)
                sums[first + 2, k] = max(a2, tiny)
                sums[first + 3, k] = max(a3, tiny)
                sums[first + 4, k] = max(a4, tiny)
                sums[first + 5, k] = max(a5, tiny)
                sums[first + 6, k] = max(a6, tiny)
                sums[first + 7, k] = max(a7, tiny)
            else:
                values = (a1, a2, a3, a4, a5, a6, a7)
                for i in range(block - 1):
                    sums[first + 1 + i, k] = max(values[i], tiny)
    for i in range(count):
        log_in_place(sums[i])
    return sums


def _values_kernel(log_sums, cs, beta, top):  # pragma: no cover - compiled
    """(C, P) beta log m_c = beta (c top + log sums) and its (C, C) Gram matrix (float64)."""
    count, pixels = log_sums.shape
    values = np.empty((count, pixels), np.float32)
    level = top.astype(np.float32)
    for i in range(count):
        c = np.float32(cs[i])
        row = values[i]
        src = log_sums[i]
        for k in range(pixels):
            row[k] = beta[k] * (c * level[k] + src[k])
    gram = np.zeros((count, count))
    for i in range(count):
        for j in range(i, count):
            a = values[i]
            b = values[j]
            total = 0.0
            for k in range(pixels):
                total += a[k] * b[k]
            gram[i, j] = gram[j, i] = total
    return values, gram


def _project_kernel(values, weights, local, shape):  # pragma: no cover - compiled
    """The (Q, H, W) stack of the pixels' coordinates weights^T values, zero without events."""
    count, pixels = values.shape
    rank = weights.shape[1]
    stack = np.zeros((rank, shape[0], shape[1]), np.float32)
    coordinates = np.zeros(pixels, np.float32)
    for q in range(rank):
        coordinates[:] = 0
        for i in range(count):
            wq = np.float32(weights[i, q])
            src = values[i]
            for k in range(pixels):
                coordinates[k] += wq * src[k]
        flat = stack[q].reshape(-1)
        for k in range(pixels):
            flat[local[k]] = coordinates[k]
    return stack


def _interpolate_kernel(grid, values, u, points):  # pragma: no cover - compiled
    """The Lagrange interpolation at u of the rows ``values`` (C, Q) given at the ascending
    ``grid`` (C,), on the ``points`` nodes around u (numpy's searchsorted, then the window
    clipped to the grid): about 1 us, where the same in numpy took 15."""
    count = grid.size
    points = min(points, count)
    right = np.searchsorted(grid, u)
    first = min(max(right - points // 2, 0), count - points)
    out = np.zeros(values.shape[1])
    for i in range(points):
        weight = 1.0
        for j in range(points):
            if i != j:
                weight *= (u - grid[first + j]) / (grid[first + i] - grid[first + j])
        for q in range(values.shape[1]):
            out[q] += weight * values[first + i, q]
    return out


def _energy_kernel(ax, ay, basis, phi, dx, dy, bits, c, count):  # pragma: no cover - compiled
    """The energy on the first ``count`` moving pixels: per reference r, the gradient magnitude
    |A - U_c + c D_r| (U_c = sum_q phi_q basis_q) off events (bit r of ``bits`` clear) over the
    square root of all of it, averaged over r. float32 sums (vectorized; they agree with
    float64 ones to about 1e-7). One thread: split over two, the references measured no
    faster."""
    refs = dx.shape[0]
    m = count
    bx = ax[:m].copy()
    by = ay[:m].copy()
    for q in range(phi.size):
        wq = np.float32(phi[q])
        ux = basis[0, q]
        uy = basis[1, q]
        for k in range(m):
            bx[k] -= wq * ux[k]
            by[k] -= wq * uy[k]
    parts = np.zeros(refs)
    cf = np.float32(c)
    for r in range(refs):
        drx = dx[r]
        dry = dy[r]
        off = np.float32(0.0)
        total = np.float32(0.0)
        for k in range(m):
            gx = bx[k] + cf * drx[k]
            gy = by[k] + cf * dry[k]
            e = np.sqrt(gx * gx + gy * gy)
            total += e
            off += e * np.float32(((bits[k] >> r) & 1) ^ 1)
        parts[r] = off / np.sqrt(max(total, np.float32(1e-12)))
    return parts.sum() / refs


def polarity_keep(x, y, p, width, height, thin_on, fraction):  # pragma: no cover - compiled
    """threshold.balance_polarities' mask in one pass over the events (time order): the k-th
    event of the thinned polarity at a pixel is kept where floor(k * fraction) steps up."""
    counts = np.zeros(width * height, np.int64)
    keep = np.ones(x.size, np.bool_)
    for i in range(x.size):
        if (p[i] > 0) == thin_on:
            pixel = np.int64(y[i]) * width + np.int64(x[i])
            k = counts[pixel] + 1
            counts[pixel] = k
            keep[i] = np.floor(k * fraction) > np.floor((k - 1) * fraction)
    return keep


if AVAILABLE:
    _jit = numba.njit(cache=True, nogil=True)
    _fast = numba.njit(cache=True, nogil=True, fastmath=True)
    _runs = _jit(_runs_kernel)
    _border_gradients = _fast(_border_gradients_kernel)
    # inlined into the rows' loops: a call per row cost about 20 % of the smoothing
    _inline = numba.njit(cache=True, nogil=True, fastmath=True, inline='always')
    _reflected = _inline(_reflected)
    _row_taps = _inline(_row_taps_kernel)
    _column_taps = _inline(_column_taps_kernel)
    _gradients = _fast(_gradients_kernel)
    _search = _jit(_search_kernel)
    reference_indices = _jit(_reference_indices_kernel)
    count_positive = _jit(_count_positive_kernel)
    eigenvectors = _jit(_eigenvectors_kernel)
    pixel_pass = _jit(_pixel_pass_kernel)
    polarity_keep = _jit(polarity_keep)
    dilated_masks = _fast(_masks_kernel)
    box_tables = _jit(_box_tables_kernel)
    _level_pass = _jit(_level_pass_kernel)
    reference_stack = _jit(_reference_stack_kernel)
    log_level_sums = _fast(_log_sums_kernel)
    basis_values = _fast(_values_kernel)
    basis_stack = _fast(_project_kernel)
    energy = _fast(_energy_kernel)
    interpolate = _jit(_interpolate_kernel)
