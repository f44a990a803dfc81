"""Compiled CPU passes (numba) for the layout changes around the real-time network's GEMMs.

At inference on a CPU the `fast` model's full-resolution work is memory traffic and
transcendentals, not arithmetic. The sub-pixel head lays the (H, W, 2m) event tensor out as
(H/s, W/s, s*s*2m) cells (a strided copy, 2.3 M values at 260 x 346) and takes log1p of every
cell. numpy's float32 log1p is vectorized only on AVX-512 CPUs (about 0.4 ns a value there, about
20 on an AVX2 one, measured over 200 k values), numba's calls libm once a value (about 11 ns), so
the log1p is ``vector_math.log1p_in_place`` (about 2 ns on AVX2). ``space_to_depth_log1p``
copies in one compiled pass and takes it in place.

``sparse_log1p_product`` goes further for the head's event group: most cells are empty, so
instead of the laid-out copy and a dense GEMM over it (K = s*s*2m = 104 columns per backbone
pixel), one compiled pass gathers each backbone pixel's non-empty cells (column, value), their
log1p is taken, and a second pass adds value * weight row for each of them to the pixel's
hidden vector: the work follows the events, not the tensor. Above ``SPARSE_LIMIT`` non-empty
cells (a dense window) it answers None and the dense path runs.

``pooled_backbone_input`` makes the backbone's input the same way: one compiled pass for the
s x s mean of the blurry frame and of every event channel (``avg_pool2d(ceil_mode=True)``: a block
cut by the border is the mean of its pixels inside), concatenated pixel-last and replicate-padded
to the backbone's multiple, with log1p(max(mean, 0)) of the event channels taken in the same pass
for the non-empty means only; torch makes a pooled copy of each, a clamp, a log1p, a
concatenation and a padded copy. ``pooled_input_and_cells`` also lays out the sub-pixel head's
non-empty event cells in that pass (``EventCells``, in the gather's order, so the head's sums are
the same): a second pass over the event tensor, the head's own gather, cost what the pooling did
(`fast` at 260 x 346: the whole deblur 0.96x, paired).

The pooling pass also takes the window's events binned instead of the tensor
(``voxel.BinnedEvents``: sorted by band of s rows, each with its cell and weight): band by band
it adds them into s rows of the tensor held in the cache, marks each pixel's channels with
events in a bit mask, and visits only those pixels and channels (``_binned_kernel``). The
tensor (9 MB at 260 x 346 x 26, 89 k events) is then never written, scaled nor read, and the
input and cells are the tensor's bit for bit: at 260 x 346, 0.6 ms for the sort and 2.4 for the
pass against 1.0 + 0.3 + 4.1 for the voxelizer, the threshold scaling and the pooling over the
tensor (one thread; the whole `fast` deblur 0.89x, paired). At scale 1 (`default`) the laid-out
input comes from the events binned by row the same way (``_binned_laid_out_kernel``; 0.98x).

At several torch threads the pooling pass and the sparse product run in bands of backbone-pixel
rows at once (``compiled.run_parallel``): each band of the pooling lays out its cells in its own
stretch of the buffers (in proportion to its rows), and the bands are joined into one CSR after;
the cells, their order and the sums are one thread's exactly.

``space_to_depth`` is the frame group's layout (no log1p; zero or replicate padding), and
``interleave_phases`` assembles the UNet decoder's upsampled map from its four phase outputs
(``unet._Up``), with the ReLU and the skip concatenation in the same pass.

All give what the torch ops give up to float32 rounding (``test/core/network/test_layout_cpu.py``
and ``test_unet.py`` compare them). The torch path stays for training, CUDA and tensors in other layouts.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from deblursr_core.compiled import numba, run_parallel, thread_bands
from deblursr_core.vector_math import log1p_in_place
from deblursr_core.voxel import BinnedEvents

__all__ = [
    'AVAILABLE',
    'SPARSE_LIMIT',
    'EventCells',
    'interleave_phases',
    'pooled_backbone_input',
    'pooled_input_and_cells',
    'space_to_depth',
    'space_to_depth_log1p',
    'sparse_log1p_product',
    'usable',
]

AVAILABLE = numba is not None

# Above this fraction of non-empty cells the dense GEMM is cheaper than one update per cell.
SPARSE_LIMIT = 0.2
# The fewest rows of backbone pixels a band of the pooling pass or the sparse product takes on a
# thread of its own: each band's cells need room for a pixel's worth in its stretch of the
# buffers, and a thread's start costs tens of microseconds.
BAND_ROWS = 8


def _s2d_kernel(src, s, replicate, out):  # pragma: no cover (compiled)
    height, width, channels = src.shape
    hb_count, wb_count = out.shape[0], out.shape[1]
    for hb in range(hb_count):
        for dy in range(s):
            y = hb * s + dy
            for wb in range(wb_count):
                for dx in range(s):
                    x = wb * s + dx
                    base = (dy * s + dx) * channels
                    if y < height and x < width:
                        for c in range(channels):
                            out[hb, wb, base + c] = src[y, x, c]
                    elif replicate:  # the padding at the bottom and right: the edge pixel
                        edge = src[min(y, height - 1), min(x, width - 1)]
                        for c in range(channels):
                            out[hb, wb, base + c] = edge[c]
                    else:  # zeros
                        for c in range(channels):
                            out[hb, wb, base + c] = 0.0


def _log1p_scatter(values, places, n, scratch, bits, flat):  # pragma: no cover (compiled)
    # flat[places[k]] = log1p(values[k]) for the first n compacted values
    log1p_in_place(values[:n], scratch[:n], bits[:n])
    for k in range(n):
        flat[places[k]] = values[k]


def _row_buffers(size):  # pragma: no cover (compiled)
    # a row of cells' compacted means: their places, values and log1p_in_place's scratch
    return (
        np.empty(size, np.int64),
        np.empty(size, np.float32),
        np.empty(size, np.float32),
        np.empty(size, np.int32),
    )


def _start_cell(cell, gather, n, pointers, index, most, capacity):  # pragma: no cover (compiled)
    # a backbone pixel's cell zeroed and, gathering, the first slot of its event cells recorded;
    # returns the slot, or -1 where ``most`` more might not fit in ``capacity`` (too dense: the
    # pooling goes on, the cells are dropped)
    cell[:] = np.float32(0.0)
    if not gather:
        return n
    pointers[index] = n
    return -1 if n + most > capacity else n


def _replicate_padding(out, rows, cols):  # pragma: no cover (compiled)
    # out's rows and columns past the first (rows, cols) copied from the last ones written
    for y in range(rows):
        row_out = out[y]
        for x in range(cols, out.shape[1]):
            row_out[x] = row_out[cols - 1]
    for y in range(rows, out.shape[0]):
        out[y] = out[rows - 1]


def _pooled_kernel(
    blurry, src, bits, s, gather, out, pointers, columns, values, first, last
):  # pragma: no cover (compiled)
    # A row of cells at a time: the block sums (float32, at most s * s terms each) as loops over
    # the channels that LLVM vectorizes, then log1p(max(mean, 0)) of the non-empty means only
    # (about 1 in 10), compacted and taken by vector_math's log1p: a libm log1p per mean, in
    # the loop, took longer than the sums. A cell's pixels are visited row by row (the block
    # sums' order); a pixel whose event bits are all zero (most of them) adds nothing and is
    # skipped after an OR over its bits. With ``gather`` the same visit lays out the sparse
    # event input (``_gather_kernel``'s cells, in its order) and returns their count, -1 past
    # the capacity of ``values`` (then the dense path runs); a separate pass over the event
    # tensor cost what the pooling does. Rows of cells first to last - 1 (a band: bands run on
    # several threads at once, each laying out its cells in its own stretch of the buffers and
    # counting from 0; the caller joins them and pads the border).
    height, width, channels = src.shape
    wb_count = (width + s - 1) // s
    zero = np.float32(0.0)
    stride = out.shape[2]
    places, means, scratch, scratch_bits = _row_buffers(wb_count * channels)
    capacity = values.shape[0]
    n = 0
    for hb in range(first, last):
        y0 = hb * s
        y1 = min(y0 + s, height)
        row_out = out[hb]
        flat = row_out.reshape(-1)
        for wb in range(wb_count):
            cell = row_out[wb]
            n = _start_cell(
                cell, gather, n, pointers, hb * wb_count + wb, s * s * channels, capacity
            )
            gather = gather and n >= 0
            for y in range(y0, y1):
                src_row = src[y]
                bits_row = bits[y]
                frame_row = blurry[y]
                for x in range(wb * s, min(wb * s + s, width)):
                    cell[0] += frame_row[x]
                    pixel_bits = bits_row[x]
                    any_set = np.uint32(0)
                    for c in range(channels):
                        any_set |= pixel_bits[c]
                    if any_set == 0:
                        continue
                    pixel = src_row[x]
                    for c in range(channels):
                        cell[1 + c] += pixel[c]
                    if gather:
                        base = ((y - y0) * s + x - wb * s) * channels
                        for c in range(channels):
                            value = pixel[c]
                            columns[n] = base + c
                            values[n] = value
                            n += value != 0.0
        k = 0
        for wb in range(wb_count):
            cell = row_out[wb]
            inv = np.float32(1.0) / np.float32((y1 - y0) * (min(wb * s + s, width) - wb * s))
            cell[0] *= inv
            for c in range(1, channels + 1):
                mean = max(cell[c] * inv, zero)
                cell[c] = mean  # log1p(0) = 0
                places[k] = wb * stride + c  # written at k, kept where the mean is not 0
                means[k] = mean
                k += mean > zero
        _log1p_scatter(means, places, k, scratch, scratch_bits, flat)
    return n


# The index of a 32-bit word's lowest set bit from its isolated bit (de Bruijn's multiply: the
# sequence 0x077CB531 puts a distinct 5-bit pattern in the top bits for each power of two).
_DE_BRUIJN = np.uint32(0x077CB531)
_LOW_BIT = np.array(
    [0, 1, 28, 2, 29, 14, 24, 3, 30, 22, 20, 15, 25, 17, 4, 8, 31, 27, 13, 23, 21, 19, 16, 7, 26,
     12, 18, 6, 11, 5, 10, 9],
    np.int64,
)  # fmt: skip


def _add_band(starts, cells, uppers, bilinear, band, offset, flat, masks):  # pragma: no cover
    # band ``band``'s sorted events (``voxel_cpu.band_sort``) added into ``flat``, the band's rows
    # of the tensor (its cell 0 is the tensor's ``offset``), in the slots' order, which is the
    # one-pass voxelizer's for every cell (bitwise the same sums), and each pixel's channels
    # with events marked in ``masks`` (a bit a channel)
    channels = flat.size // masks.size
    inv_channels = 1.0 / channels
    mask_flat = masks.reshape(-1)
    one = np.float32(1.0)
    lo, hi = starts[band], starts[band + 1]
    band_cells, band_uppers = cells[lo:hi], uppers[lo:hi]  # from 0 over views: LLVM's loop
    for q in range(band_cells.size):  # is about 10 % faster than range(lo, hi)'s
        cell = np.int64(band_cells[q]) - offset
        # the pixel by a float product, not an int64 division per event: exact for a cell
        # index far below 2**40 ((cell + 0.5) / channels is 0.5 / channels from an integer)
        pixel = np.int64((cell + 0.5) * inv_channels)
        bit = np.uint32(1) << np.uint32(cell - pixel * channels)
        if not bilinear:
            flat[cell] += one
            mask_flat[pixel] |= bit
            continue
        upper = band_uppers[q]
        flat[cell] += one - upper
        if upper != 0:  # as the banded pass: adding +0.0 would not change the cell
            flat[cell + 2] += upper
            bit |= bit << np.uint32(2)
        mask_flat[pixel] |= bit


def _low_bit(word):  # pragma: no cover (compiled)
    # the index of the lowest set bit of a non-zero uint32 and the word without it
    low = word & (np.uint32(0) - word)
    return _LOW_BIT[np.uint32(low * _DE_BRUIJN) >> np.uint32(27)], word ^ low


def _take(flat, pixel_at, c, pattern):  # pragma: no cover (compiled)
    # a marked value of the band's tensor, scaled by ``pattern`` (as ``voxel_cpu.scale_channels``
    # scales a tensor, None: unscaled), and its cell zeroed for the next band
    value = flat[pixel_at + c]
    if pattern is not None:
        value *= pattern[c]
    flat[pixel_at + c] = np.float32(0.0)
    return value


def _binned_kernel(
    blurry,
    starts,
    cells,
    uppers,
    bilinear,
    pattern,
    local,
    masks,
    gather,
    out,
    pointers,
    columns,
    values,
    first,
    last,
):  # pragma: no cover (compiled)
    # ``_pooled_kernel`` from the events sorted by band of s rows (``voxel_cpu.band_sort``, one
    # band a row of cells) instead of a laid-out tensor, rows of cells first to last - 1. Each
    # band's slots are added into ``local`` (the band's s rows of the tensor, zero, in the
    # cache) in the slots' order, which is the one-pass voxelizer's for every cell (bitwise the
    # same sums), and each pixel's channels with events are marked in ``masks`` (a bit a
    # channel, at most 32). The pooling then visits only the marked pixels and, lowest bit
    # first, their marked channels: each value scaled by ``pattern`` (as
    # ``voxel_cpu.scale_channels`` scales the tensor), added to its cell's sum, laid out as an
    # event cell (the gather's order) and zeroed for the next band; then the cells' marked
    # means. Skipped additions would have added +0.0 and skipped means are the zeros the cell
    # starts as, so the input and the cells are ``_pooled_kernel``'s bit for bit. The tensor
    # (9 MB at 260 x 346 x 26) is never written, scaled nor read, and a pixel costs in
    # proportion to its events, not to its 26 channels.
    height = blurry.shape[0]
    s, width, channels = local.shape
    wb_count = (width + s - 1) // s
    zero = np.float32(0.0)
    stride = out.shape[2]
    flat = local.reshape(-1)
    mask_flat = masks.reshape(-1)
    capacity = values.shape[0]
    places, means, scratch, scratch_bits = _row_buffers(wb_count * channels)
    n = 0
    for hb in range(first, last):
        y0 = hb * s
        y1 = min(y0 + s, height)
        _add_band(
            starts, cells, uppers, bilinear, hb, np.int64(y0) * width * channels, flat, masks
        )
        row_out = out[hb]
        k = 0
        for wb in range(wb_count):
            cell_out = row_out[wb]
            n = _start_cell(
                cell_out, gather, n, pointers, hb * wb_count + wb, s * s * channels, capacity
            )
            gather = gather and n >= 0
            marked = np.uint32(0)
            for y in range(y0, y1):
                frame_row = blurry[y]
                for x in range(wb * s, min(wb * s + s, width)):
                    cell_out[0] += frame_row[x]
                    at = (y - y0) * width + x
                    mask = mask_flat[at]
                    if mask == 0:
                        continue
                    marked |= mask
                    mask_flat[at] = np.uint32(0)
                    pixel_at = at * channels
                    base = ((y - y0) * s + x - wb * s) * channels
                    while mask:
                        c, mask = _low_bit(mask)
                        value = _take(flat, pixel_at, c, pattern)
                        cell_out[1 + c] += value
                        if gather:
                            columns[n] = base + c
                            values[n] = value
                            n += value != 0.0
            inv = np.float32(1.0) / np.float32((y1 - y0) * (min(wb * s + s, width) - wb * s))
            cell_out[0] *= inv
            while marked:
                c, marked = _low_bit(marked)
                c += 1
                mean = max(cell_out[c] * inv, zero)
                cell_out[c] = mean  # log1p(0) = 0
                places[k] = wb * stride + c  # written at k, kept where the mean is not 0
                means[k] = mean
                k += mean > zero
        _log1p_scatter(means, places, k, scratch, scratch_bits, row_out.reshape(-1))
    return n


def _binned_laid_out_kernel(
    blurry, starts, cells, uppers, bilinear, pattern, local, masks, out
):  # pragma: no cover (compiled)
    # ``_laid_out_kernel`` from the events binned by row (``voxel_cpu.band_sort`` at shift 0):
    # each row's events added into ``local`` (one row of the tensor, zero) and marked in
    # ``masks`` (``_add_band``), then the row laid out, [blurry, zeros], with log1p(max(value,
    # 0)) of the marked channels only, each value scaled by ``pattern`` first and zeroed for
    # the next row: the input ``_laid_out_kernel`` makes of the scaled tensor, bit for bit.
    height = blurry.shape[0]
    width, channels = local.shape[1], local.shape[2]
    zero = np.float32(0.0)
    stride = out.shape[2]
    flat = local.reshape(-1)
    mask_flat = masks.reshape(-1)
    places, values, scratch, bits = _row_buffers(width * channels)
    for y in range(height):
        _add_band(starts, cells, uppers, bilinear, y, np.int64(y) * width * channels, flat, masks)
        row_out = out[y]
        frame_row = blurry[y]
        n = 0
        for x in range(width):
            pixel_out = row_out[x]
            pixel_out[0] = frame_row[x]
            for c in range(channels):
                pixel_out[1 + c] = zero
            mask = mask_flat[x]
            if mask == 0:
                continue
            mask_flat[x] = np.uint32(0)
            pixel_at = x * channels
            while mask:
                c, mask = _low_bit(mask)
                value = max(_take(flat, pixel_at, c, pattern), zero)
                places[n] = x * stride + 1 + c  # written at n, kept where the value is not 0
                values[n] = value
                n += value > zero
        _log1p_scatter(values, places, n, scratch, bits, row_out.reshape(-1))
    _replicate_padding(out, height, width)


def _laid_out_kernel(blurry, src, out):  # pragma: no cover (compiled)
    # _pooled_kernel at scale 1: [blurry, log1p(max(events, 0))] a row at a time, the log1p of
    # the row's non-zero values only, compacted (the general kernel's per-cell loops over one
    # pixel each took 8 ms at 260 x 346 with 26 channels)
    height, width, channels = src.shape
    zero = np.float32(0.0)
    places = np.empty(width * channels, np.int64)
    values = np.empty(width * channels, np.float32)
    scratch = np.empty(width * channels, np.float32)
    bits = np.empty(width * channels, np.int32)
    for y in range(height):
        row_out = out[y]
        flat = row_out.reshape(-1)
        src_row = src[y].reshape(-1)
        frame_row = blurry[y]
        stride = out.shape[2]
        for x in range(width):
            row_out[x, 0] = frame_row[x]
        n = 0
        for x in range(width):
            base = x * channels
            place = x * stride + 1
            for c in range(channels):
                v = max(src_row[base + c], zero)
                flat[place + c] = v  # log1p(0) = 0
                places[n] = place + c  # written at n, kept where the value is not 0
                values[n] = v
                n += v > zero
        _log1p_scatter(values, places, n, scratch, bits, flat)
    _replicate_padding(out, height, width)


def _phases_kernel(grid, skip, cout, out):  # pragma: no cover (compiled)
    # out[y, x] = [relu(grid[y // 2 + a, x // 2 + b, phase (a, b)]), skip[y, x]], a = y % 2, b = x % 2
    height, width, total = out.shape
    zero = np.float32(0.0)
    for y in range(height):
        a = y & 1
        src_row = grid[(y >> 1) + a]
        out_row = out[y]
        skip_row = skip[y]
        for x in range(width):
            b = x & 1
            start = (2 * a + b) * cout
            src = src_row[(x >> 1) + b]
            dst = out_row[x]
            for c in range(cout):
                dst[c] = max(src[start + c], zero)
            near = skip_row[x]
            for c in range(total - cout):
                dst[cout + c] = near[c]


def _gather_kernel(
    src, bits, s, hb_count, wb_count, pointers, columns, values
):  # pragma: no cover
    # ``bits``: ``src`` seen as uint32. A pixel whose cells are all zero (most of them) is
    # skipped after an OR over its bits (vectorized); the others are compacted branch-free:
    # every cell is written at n, and n moves on only past a non-empty one.
    height, width, channels = src.shape
    capacity = values.shape[0]
    n = 0
    for hb in range(hb_count):
        for wb in range(wb_count):
            pointers[hb * wb_count + wb] = n
            if n + s * s * channels > capacity:
                return -1  # too dense: the caller takes the dense path
            for dy in range(s):
                y = hb * s + dy
                if y >= height:
                    break
                for dx in range(s):
                    x = wb * s + dx
                    if x >= width:
                        break
                    pixel_bits = bits[y, x]
                    any_set = np.uint32(0)
                    for c in range(channels):
                        any_set |= pixel_bits[c]
                    if any_set == 0:
                        continue
                    base = (dy * s + dx) * channels
                    for c in range(channels):
                        value = src[y, x, c]
                        columns[n] = base + c
                        values[n] = value
                        n += value != 0.0
    pointers[hb_count * wb_count] = n
    return n


def _accumulate_kernel(pointers, columns, values, weight_t, relu, x):  # pragma: no cover
    # Each pixel's hidden vector summed in a scratch row, two cells a pass (one load and store of
    # the row per two weight rows): 1.6 -> 0.8 ms for `fast`'s 122 k cells. Row views, not
    # x[p, d] / weight_t[row, d]: numba checks an index computed from data for a negative value,
    # and that check per element kept LLVM from vectorizing the inner loops.
    pixels, hidden = x.shape
    acc = np.empty(hidden, np.float32)
    zero = np.float32(0.0)
    for p in range(pixels):
        lo = pointers[p]
        hi = pointers[p + 1]
        if lo == hi and not relu:
            continue
        out = x[p]
        for d in range(hidden):
            acc[d] = out[d]
        j = lo
        while j + 1 < hi:
            v0 = values[j]
            v1 = values[j + 1]
            r0 = weight_t[columns[j]]
            r1 = weight_t[columns[j + 1]]
            for d in range(hidden):
                acc[d] += v0 * r0[d] + v1 * r1[d]
            j += 2
        if j < hi:
            v0 = values[j]
            r0 = weight_t[columns[j]]
            for d in range(hidden):
                acc[d] += v0 * r0[d]
        if relu:
            for d in range(hidden):
                out[d] = max(acc[d], zero)
        else:
            for d in range(hidden):
                out[d] = acc[d]


if AVAILABLE:
    _log1p_scatter = numba.njit(cache=True, nogil=True, inline='always')(_log1p_scatter)
    _replicate_padding = numba.njit(cache=True, nogil=True, inline='always')(_replicate_padding)
    _row_buffers = numba.njit(cache=True, nogil=True, inline='always')(_row_buffers)
    _start_cell = numba.njit(cache=True, nogil=True, inline='always')(_start_cell)
    _gather = numba.njit(cache=True, nogil=True)(_gather_kernel)
    _accumulate = numba.njit(cache=True, nogil=True, error_model='numpy')(_accumulate_kernel)
    _s2d = numba.njit(cache=True, nogil=True)(_s2d_kernel)
    _phases = numba.njit(cache=True, nogil=True)(_phases_kernel)
    _pooled = numba.njit(cache=True, nogil=True, error_model='numpy')(_pooled_kernel)
    _add_band = numba.njit(cache=True, nogil=True, inline='always')(_add_band)
    _low_bit = numba.njit(cache=True, nogil=True, inline='always')(_low_bit)
    _take = numba.njit(cache=True, nogil=True, inline='always')(_take)
    _binned = numba.njit(cache=True, nogil=True, error_model='numpy')(_binned_kernel)
    _binned_laid_out = numba.njit(cache=True, nogil=True, error_model='numpy')(
        _binned_laid_out_kernel
    )
    _laid_out = numba.njit(cache=True, nogil=True, error_model='numpy')(_laid_out_kernel)


def _pixel_last(x: torch.Tensor) -> np.ndarray | None:
    """A (1, C, H, W) CPU float32 tensor stored channels-last, as an (H, W, C) array view."""
    last = x[0].permute(1, 2, 0)
    return last.numpy() if last.is_contiguous() else None


def usable(*tensors: torch.Tensor) -> bool:
    """Whether the compiled passes apply: numba, CPU float32 batch-1 tensors, no autograd."""
    return (
        AVAILABLE
        and not torch.is_grad_enabled()
        and all(
            t.device.type == 'cpu'
            and t.dtype == torch.float32
            and t.dim() == 4
            and t.shape[0] == 1
            and not t.requires_grad
            for t in tensors
        )
    )


def space_to_depth(x: torch.Tensor, scale: int, mode: str) -> torch.Tensor | None:
    """``subpixel.space_to_depth_last(x, scale, mode)`` ('constant' or 'replicate') for a
    channels-last (1, C, H, W) tensor in one compiled pass (torch's copy through the 6-d
    permutation took 0.6 ms for a 260 x 346 frame); None where the layout does not apply."""
    src = _pixel_last(x) if usable(x) else None
    if src is None or mode not in ('constant', 'replicate'):
        return None
    h, w, c = src.shape
    out = np.empty((-(-h // scale), -(-w // scale), scale * scale * c), np.float32)
    _s2d(src, scale, mode == 'replicate', out)
    return torch.from_numpy(out)[None]


def space_to_depth_log1p(x: torch.Tensor, scale: int) -> torch.Tensor | None:
    """log1p of ``space_to_depth_last(x, scale)`` (zero padding) for a channels-last (1, C, H, W)
    tensor, as (1, ceil(H/s), ceil(W/s), s*s*C); None where the layout does not apply."""
    cells = space_to_depth(x, scale, 'constant')
    if cells is None:
        return None
    flat = cells.numpy().reshape(-1)
    # log1p(0) = 0: the padding stays zero
    log1p_in_place(flat, np.empty(flat.size, np.float32), np.empty(flat.size, np.int32))
    return cells


def interleave_phases(
    grid: torch.Tensor, skip: torch.Tensor | None, cout: int
) -> torch.Tensor | None:
    """The upsampled map from the four phase outputs of ``unet._Up`` (``grid``: (1, 4 cout,
    H + 1, W + 1), phase 2a + b's channels at [(2a + b) cout, (2a + b + 1) cout)), after ReLU,
    with ``skip`` (1, C_s, 2H, 2W) after it in the channels: (1, cout + C_s, 2H, 2W) stored
    channels-last, in one compiled pass; None where the layout does not apply."""
    if not usable(*((grid,) if skip is None else (grid, skip))):
        return None
    src = _pixel_last(grid)
    near = None if skip is None else _pixel_last(skip)
    if src is None or (skip is not None and near is None):
        return None
    h, w = src.shape[0] - 1, src.shape[1] - 1
    if near is None:
        near = np.empty((2 * h, 2 * w, 0), np.float32)
    out = np.empty((2 * h, 2 * w, cout + near.shape[2]), np.float32)
    _phases(src, near, cout, out)
    return torch.from_numpy(out)[None].permute(0, 3, 1, 2)


@dataclass(frozen=True)
class EventCells:
    """An event tensor's non-empty space-to-depth cells (``sparse_log1p_product``'s layout):
    backbone pixel p's cells are ``columns[pointers[p]:pointers[p + 1]]`` (index
    (dy * s + dx) * C + c) with log1p(value) in ``values``; ``source``: the (1, C, H, W) tensor
    (or ``BinnedEvents``) they were read from, ``scale``: s."""

    pointers: np.ndarray
    columns: np.ndarray
    values: np.ndarray
    source: torch.Tensor | BinnedEvents
    scale: int
    shape: tuple[int, int, int]  # the source's (H, W, C)

    def belong_to(self, x_in: torch.Tensor | BinnedEvents, scale: int) -> bool:
        """Whether these are the cells of ``x_in`` at ``scale``: the same tensor object. They are
        made and used within one forward pass (``DeblurSRNet._backbone`` to its head), where
        nothing writes the event tensor; an inference-mode tensor keeps no version counter to
        tell a change by."""
        return x_in is self.source and scale == self.scale


def pooled_backbone_input(
    blurry: torch.Tensor, voxel: torch.Tensor, scale: int, multiple: int
) -> torch.Tensor | None:
    """[avg_pool(blurry), log1p(avg_pool(voxel).clamp_min(0))] (``avg_pool2d(scale,
    ceil_mode=True)``), replicate-padded at the bottom and right to a multiple of ``multiple``:
    (1, 1 + C, Hp, Wp) stored channels-last; None where the layout does not apply."""
    made = pooled_input_and_cells(blurry, voxel, scale, multiple, cells=False)
    return None if made is None else made[0]


def pooled_input_and_cells(
    blurry: torch.Tensor,
    voxel: torch.Tensor | BinnedEvents,
    scale: int,
    multiple: int,
    cells: bool = True,
) -> tuple[torch.Tensor, EventCells | None] | None:
    """``pooled_backbone_input`` and, with ``cells`` at scale > 1, from the same pass over the
    event tensor its non-empty cells at ``scale`` for the sub-pixel head's event input
    (``EventCells``; None above ``SPARSE_LIMIT`` or without ``cells``); None where the layout
    does not apply. ``voxel``: the tensor, or its events binned by band of ``scale`` rows
    (``BinnedEvents``, scaled by its factors), which the pass adds up band by band instead of
    reading a written tensor."""
    binned = isinstance(voxel, BinnedEvents)
    if binned:
        # a band a row of cells; a bit a channel in the pass's masks
        if not usable(blurry) or 1 << voxel.shift != scale or voxel.bins > 16:
            return None
        src = None
        h, w, c = voxel.height, voxel.width, 2 * voxel.bins
    else:
        src = _pixel_last(voxel) if usable(blurry, voxel) else None
        if src is None:
            return None
        h, w, c = src.shape
    if not blurry[0, 0].is_contiguous() or tuple(blurry.shape[-2:]) != (h, w):
        return None
    hb, wb = -(-h // scale), -(-w // scale)
    hp, wp = hb + (-hb % multiple), wb + (-wb % multiple)
    out = np.empty((hp, wp, 1 + c), np.float32)
    padded = torch.from_numpy(out)[None].permute(0, 3, 1, 2)
    if scale == 1 and binned:
        slots = voxel.slots
        _binned_laid_out(
            blurry[0, 0].numpy(), slots.starts, slots.cells, slots.uppers, voxel.bilinear,
            voxel.factors, np.zeros((1, w, c), np.float32), np.zeros((1, w), np.uint32), out,
        )  # fmt: skip
        return padded, None
    if scale == 1:
        _laid_out(blurry[0, 0].numpy(), src, out)
        return padded, None
    gather = cells
    pointers, columns, values = _cell_buffers(hb * wb, h * w * c if gather else 0)
    threads = torch.get_num_threads()
    bands = thread_bands(hb, threads, BAND_ROWS)
    # each band's cells in its own stretch of the buffers, in proportion to its rows
    starts = [len(values) * lo // hb for lo, _ in bands] + [len(values)]
    counts = [-1] * len(bands)
    frame = blurry[0, 0].numpy()

    def band(k: int) -> None:
        lo, hi = bands[k]
        region = slice(starts[k], starts[k + 1])
        if binned:
            slots = voxel.slots
            local = np.zeros((scale, w, c), np.float32)  # the band's s rows of the tensor
            masks = np.zeros((scale, w), np.uint32)  # their pixels' channels with events
            counts[k] = _binned(
                frame, slots.starts, slots.cells, slots.uppers, voxel.bilinear, voxel.factors,
                local, masks, gather, out, pointers, columns[region], values[region], lo, hi,
            )  # fmt: skip
        else:
            counts[k] = _pooled(
                frame, src, src.view(np.uint32), scale, gather, out, pointers, columns[region],
                values[region], lo, hi,
            )  # fmt: skip
        if gather and counts[k] > 0:  # the cells' log1p on the band's thread too
            _logged_cells(columns[region], values[region], counts[k])

    run_parallel([(band, (k,)) for k in range(len(bands))], threads)
    _replicate_padding(out, hb, wb)
    if not gather or min(counts) < 0:
        return padded, None
    count = _join_bands(bands, wb, starts, counts, pointers, columns, values)
    cells_out = EventCells(pointers, columns[:count], values[:count], voxel, scale, (h, w, c))
    return padded, cells_out


def _join_bands(bands, wb, starts, counts, pointers, columns, values) -> int:
    """The bands' cells moved to follow each other from the buffers' start and their pointers
    offset to match (CSR over every backbone pixel); returns the cells' count."""
    total = counts[0]
    for k in range(1, len(bands)):
        lo, hi = bands[k]
        n = counts[k]
        if starts[k] != total:  # numpy copies overlapping slices as if through a buffer
            columns[total : total + n] = columns[starts[k] : starts[k] + n]
            values[total : total + n] = values[starts[k] : starts[k] + n]
        pointers[lo * wb : hi * wb] += total
        total += n
    pointers[-1] = total
    return total


def _cell_buffers(pixels: int, values: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """CSR buffers for the non-empty cells of an event tensor of ``values`` values over
    ``pixels`` backbone pixels: room for ``SPARSE_LIMIT`` of them (no room for none)."""
    capacity = max(1, int(SPARSE_LIMIT * values)) if values else 0
    pointers = np.empty(pixels + 1 if values else 0, np.int64)
    return pointers, np.empty(capacity, np.int32), np.empty(capacity, np.float32)


def _logged_cells(
    columns: np.ndarray, values: np.ndarray, count: int
) -> tuple[np.ndarray, np.ndarray]:
    """The first ``count`` cells, their values replaced by their log1p."""
    values = values[:count]
    log1p_in_place(values, np.empty(count, np.float32), np.empty(count, np.int32))
    return columns[:count], values


def sparse_log1p_product(
    x_in: torch.Tensor | BinnedEvents,
    scale: int,
    weight: torch.Tensor,
    add: torch.Tensor,
    relu: bool,
    cells: EventCells | None = None,
) -> torch.Tensor | None:
    """relu?(log1p(space_to_depth_last(x_in, scale)) @ weight.T + add) for a channels-last
    (1, C, H, W) ``x_in`` and a (D, s*s*C) ``weight``, ``add`` (1, Hb, Wb, D) contiguous: updated
    in place and returned; None where the layout does not apply or the cells are dense.
    ``cells``: ``x_in``'s cells already laid out (``pooled_input_and_cells``), else gathered."""
    own = cells is not None and cells.belong_to(x_in, scale)
    src = None if own or not usable(x_in) else _pixel_last(x_in)
    if (
        (src is None and not own)
        or add.dtype != torch.float32
        or add.requires_grad
        or not add.is_contiguous()
        or weight.requires_grad
    ):
        return None
    h, w, c = cells.shape if own else src.shape
    hb, wb = -(-h // scale), -(-w // scale)
    hidden = add.shape[-1]
    if tuple(add.shape) != (1, hb, wb, hidden) or tuple(weight.shape) != (
        hidden,
        scale * scale * c,
    ):
        return None
    if own:
        pointers, columns, values = cells.pointers, cells.columns, cells.values
    else:
        pointers, columns, values = _cell_buffers(hb * wb, h * w * c)
        count = _gather(src, src.view(np.uint32), scale, hb, wb, pointers, columns, values)
        if count < 0:
            return None
        columns, values = _logged_cells(columns, values, count)
    weight_t = weight.detach().t().contiguous().numpy()
    x = add.numpy().reshape(hb * wb, hidden)
    threads = torch.get_num_threads()
    bands = thread_bands(hb, threads, BAND_ROWS)  # bands of backbone-pixel rows
    run_parallel(
        [
            (
                _accumulate,
                (
                    pointers[lo * wb : hi * wb + 1],
                    columns,
                    values,
                    weight_t,
                    relu,
                    x[lo * wb : hi * wb],
                ),
            )
            for lo, hi in bands
        ],
        threads,
    )
    return add
