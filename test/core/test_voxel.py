from __future__ import annotations

import numpy as np
import pytest
import torch

from deblursr_core import voxel_cpu
from deblursr_core.errors import EventError, InputError
from deblursr_core.events import make_events
from deblursr_core.voxel import Voxelizer, bin_events, voxelize_events, voxelize_events_torch


def _random_events(n: int, t0: int, t1: int, h: int, w: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return make_events(
        rng.integers(t0 - 50, t1 + 50, n),
        rng.integers(0, w, n),
        rng.integers(0, h, n),
        rng.choice([-1, 1], n),
    )


def _reference_counts(events, t0, t1, h, w, bins):
    grid = np.zeros((2 * bins, h, w), np.float32)
    for e in events:
        if t0 <= e['t'] <= t1:
            b = min(int((e['t'] - t0) * bins // (t1 - t0)), bins - 1)
            grid[2 * b + (0 if e['p'] > 0 else 1), e['y'], e['x']] += 1
    return grid


def test_count_voxel_matches_a_per_event_loop() -> None:
    t0, t1, h, w = 1000, 2300, 7, 9
    events = _random_events(500, t0, t1, h, w)
    grid = voxelize_events(events, t0, t1, h, w, bins=13)
    assert grid.shape == (26, 7, 9) and grid.dtype == np.float32
    np.testing.assert_array_equal(grid, _reference_counts(events, t0, t1, h, w, 13))


def test_exposure_ends_fall_in_the_first_and_last_bins_and_outside_events_are_ignored() -> None:
    events = make_events([99, 100, 150, 200, 201], [0, 1, 2, 3, 0], [0] * 5, [1, -1, 1, -1, 1])
    grid = voxelize_events(events, 100, 200, 1, 4, bins=2)
    assert grid.sum() == 3
    assert grid[1, 0, 1] == 1  # t0, negative: bin 0, channel 1
    assert grid[2, 0, 2] == 1  # the bin edge goes to the later bin
    assert grid[3, 0, 3] == 1  # t1, negative: the last bin


def test_bilinear_voxel_keeps_the_count_and_splits_between_neighbouring_bins() -> None:
    t0, t1 = 0, 400  # 4 bins of 100 ns: centres 50, 150, 250, 350
    events = make_events([100, 10, 390], [0, 0, 0], [0, 0, 0], [1, 1, -1])
    grid = voxelize_events(events, t0, t1, 1, 1, bins=4, mode='bilinear')
    positive, negative = grid[0::2, 0, 0], grid[1::2, 0, 0]
    np.testing.assert_allclose(positive, [1.5, 0.5, 0, 0])  # t=100 halves; t=10 all in bin 0
    np.testing.assert_allclose(negative, [0, 0, 0, 1])
    many = _random_events(300, t0, t1, 3, 3)
    inside = ((many['t'] >= t0) & (many['t'] <= t1)).sum()
    assert voxelize_events(many, t0, t1, 3, 3, 4, 'bilinear').sum() == pytest.approx(inside)


@pytest.mark.parametrize('mode', ['count', 'bilinear'])
def test_torch_voxel_equals_numpy_voxel(mode: str) -> None:
    events = _random_events(400, 0, 1000, 5, 6, seed=3)
    expected = voxelize_events(events, 0, 1000, 5, 6, 5, mode)
    got = voxelize_events_torch(events, 0, 1000, 5, 6, 5, mode, device='cpu')
    torch.testing.assert_close(got, torch.from_numpy(expected), atol=1e-5, rtol=0)
    hwc = voxelize_events_torch(events, 0, 1000, 5, 6, 5, mode, layout='hwc')
    torch.testing.assert_close(hwc.permute(2, 0, 1), got)


@pytest.mark.parametrize('mode', ['count', 'bilinear'])
@pytest.mark.parametrize('layout', ['chw', 'hwc'])
def test_the_torch_scatter_that_runs_off_the_cpu_equals_the_numpy_voxel(mode, layout) -> None:
    """``voxelize_events_torch`` on a GPU scatters with torch (on the CPU it takes the numpy
    path): the same scatter, run here on the CPU device, against the numpy tensor; events on
    every bin edge and at both ends of the exposure."""
    from deblursr_core.voxel import _torch_scatter

    t0, t1, h, w, bins = 1000, 41_000, 7, 9, 5
    events = _random_events(3000, t0, t1, h, w, seed=4)
    edges = t0 + np.arange(bins + 1) * (t1 - t0) // bins
    on_edges = make_events(edges, np.zeros_like(edges), np.ones_like(edges), np.ones_like(edges))
    events = np.sort(np.concatenate([events, on_edges]), order='t', kind='stable')
    window = events[(events['t'] >= t0) & (events['t'] <= t1)]
    expected = voxelize_events(events, t0, t1, h, w, bins, mode, compiled=False)
    got = _torch_scatter(window, t0, t1, h, w, bins, mode, torch.device('cpu'), layout)
    if layout == 'hwc':
        assert got.shape == (h, w, 2 * bins)
        got = got.permute(2, 0, 1)
    if mode == 'count':  # integer counts: exact
        torch.testing.assert_close(got, torch.from_numpy(expected), atol=0, rtol=0)
    else:  # float32 sums in another order
        torch.testing.assert_close(got, torch.from_numpy(expected), atol=1e-4, rtol=1e-6)
    assert float(got.sum()) == pytest.approx(len(window), rel=1e-6)


def test_voxel_rejects_bad_exposure_mode_and_events_outside_the_image() -> None:
    events = make_events([5], [10], [0], [1])
    with pytest.raises(InputError, match='must be after its start'):
        voxelize_events(events, 10, 10, 4, 4)
    with pytest.raises(InputError, match=r"voxel mode must be one of .* got 'linear'"):
        voxelize_events(events, 0, 10, 4, 20, mode='linear')
    with pytest.raises(EventError, match='x=10 is outside the image'):
        voxelize_events(events, 0, 10, 4, 4)


@pytest.mark.parametrize('mode', ['count', 'bilinear'])
def test_channels_last_voxel_is_the_same_tensor_in_hwc_memory(mode: str) -> None:
    events = _random_events(300, 0, 1000, 5, 6, seed=4)
    plain = voxelize_events(events, 0, 1000, 5, 6, 3, mode)
    hwc = voxelize_events(events, 0, 1000, 5, 6, 3, mode, channels_last=True)
    np.testing.assert_array_equal(hwc, plain)
    assert torch.from_numpy(hwc)[None].is_contiguous(memory_format=torch.channels_last)


@pytest.mark.skipif(not voxel_cpu.AVAILABLE, reason='numba is not installed')
@pytest.mark.parametrize('mode', ['count', 'bilinear'])
@pytest.mark.parametrize('channels_last', [False, True])
@pytest.mark.parametrize('seed', range(4))
def test_the_compiled_voxelizer_equals_the_numpy_one_bitwise(mode, channels_last, seed) -> None:
    rng = np.random.default_rng(seed)
    t0, t1, h, w, bins = 10**9, 10**9 + 40_000_000, 13, 17, int(rng.integers(1, 16))
    events = _random_events(20_000, t0, t1, h, w, seed)  # ~90 per pixel: float32 order matters
    edges = t0 + np.arange(bins + 1) * (t1 - t0) // bins  # events exactly on bin edges and ends
    on_edges = make_events(edges, np.zeros_like(edges), np.ones_like(edges), np.ones_like(edges))
    events = np.sort(np.concatenate([events, on_edges]), order='t', kind='stable')
    args = (events, t0, t1, h, w, bins, mode, channels_last)
    compiled = voxelize_events(*args, compiled=True)
    reference = voxelize_events(*args, compiled=False)
    assert compiled.strides == reference.strides
    np.testing.assert_array_equal(compiled, reference)
    assert compiled.sum() == pytest.approx(((events['t'] >= t0) & (events['t'] <= t1)).sum())


@pytest.mark.skipif(not voxel_cpu.AVAILABLE, reason='numba is not installed')
@pytest.mark.parametrize('mode', ['count', 'bilinear'])
@pytest.mark.parametrize('channels_last', [False, True])
@pytest.mark.parametrize('shift', [0, 1, 2, 6])
@pytest.mark.parametrize('threads', [1, 3])
def test_the_banded_pass_equals_the_numpy_voxelizer_bitwise(
    mode, channels_last, shift, threads, monkeypatch
) -> None:
    """Bands of 1, 2, 4 rows (13 rows: a short last band) and one band for the whole image; on a
    buffer full of garbage (``clear``) and on a zero one; on one thread and on three (uneven
    chunks of events, interleaved bands; one band: one thread)."""
    monkeypatch.setattr(voxel_cpu, 'MIN_EVENTS_PER_THREAD', 1)
    t0, t1, h, w, bins = 5_000, 45_000, 13, 17, 6
    events = _random_events(20_000, t0, t1, h, w, seed=shift)  # ~90 per pixel
    edges = t0 + np.arange(bins + 1) * (t1 - t0) // bins
    on_edges = make_events(edges, np.zeros_like(edges), np.ones_like(edges), np.ones_like(edges))
    events = np.sort(np.concatenate([events, on_edges]), order='t', kind='stable')
    window = events[(events['t'] >= t0) & (events['t'] <= t1)]
    reference = voxelize_events(events, t0, t1, h, w, bins, mode, channels_last, compiled=False)
    flat = reference.transpose(1, 2, 0) if channels_last else reference  # the memory order
    for clear in (True, False):
        grid = np.full(2 * bins * h * w, np.nan if clear else 0.0, dtype=np.float32)
        voxel_cpu.voxelize_banded_into(
            window, t0, t1, w, h * w, bins, mode == 'bilinear', channels_last, grid, clear, shift,
            threads=threads,
        )  # fmt: skip
        np.testing.assert_array_equal(grid, flat.ravel())


@pytest.mark.skipif(not voxel_cpu.AVAILABLE, reason='numba is not installed')
def test_band_rows_fit_the_band_bytes(monkeypatch) -> None:
    assert 1 << voxel_cpu.band_shift(1280, 26) == 8  # 133 kB a row: 8 rows in 1.5 MiB
    assert voxel_cpu.band_shift(10**6, 26) == 0  # a row over the budget: one row a band
    monkeypatch.setattr(voxel_cpu, 'BAND_BYTES', 4 * 31 * 14 * 2)
    assert voxel_cpu.band_shift(31, 14) == 1


@pytest.mark.parametrize('mode', ['count', 'bilinear'])
@pytest.mark.parametrize('channels_last', [False, True])
@pytest.mark.parametrize(('band_rows', 'threads'), [(2, 1), (64, 1), (2, 2)])
def test_a_reused_voxelizer_gives_each_window_its_own_tensor(
    mode, channels_last, band_rows, threads, monkeypatch
) -> None:
    """Windows of every size in a row, each cleared from the last: sparse clears (few events),
    banded passes (more weights than 1/32 of the cells) and whole-buffer clears after them, empty
    windows; the banded passes with 2-row bands and with one band, on one thread and on two."""
    t0, t1, h, w, bins = 0, 40_000, 23, 31, 7
    monkeypatch.setattr(voxel_cpu, 'BAND_BYTES', 4 * w * 2 * bins * band_rows)
    monkeypatch.setattr(voxel_cpu, 'MIN_EVENTS_PER_THREAD', 100)
    banded = []
    real_banded = voxel_cpu.voxelize_banded_into
    monkeypatch.setattr(
        voxel_cpu, 'voxelize_banded_into', lambda *a, **k: banded.append(1) or real_banded(*a, **k)
    )
    vox = Voxelizer(h, w, bins, mode, channels_last, threads=threads)
    for k, n in enumerate([40, 3000, 0, 150, 12_000, 5, 100, 0, 700]):
        events = np.sort(_random_events(n, t0, t1, h, w, seed=k), order='t', kind='stable')
        got = vox(events, t0, t1)
        reference = voxelize_events(events, t0, t1, h, w, bins, mode, channels_last, False)
        assert got.strides == reference.strides
        np.testing.assert_array_equal(got, reference)
    assert len(banded) >= 2 or not voxel_cpu.AVAILABLE


@pytest.mark.parametrize('threads', [0, -1, 1.5, True])
def test_bad_thread_counts_are_refused(threads) -> None:
    with pytest.raises(InputError, match='threads'):
        Voxelizer(4, 5, threads=threads)
    with pytest.raises(InputError, match='threads'):
        voxelize_events(make_events([1], [0], [0], [1]), 0, 2, 4, 5, threads=threads)


def test_a_checked_window_gives_the_same_tensor_without_the_second_check() -> None:
    # Deblurrer's prepare_inputs has sliced and validated the window: checked=True skips both
    t0, t1, h, w = 0, 1000, 5, 6
    events = np.sort(_random_events(60, t0, t1, h, w, seed=4), order='t', kind='stable')
    window = events[(events['t'] >= t0) & (events['t'] <= t1)]
    expected = voxelize_events(events, t0, t1, h, w, 3)
    vox = Voxelizer(h, w, bins=3)
    np.testing.assert_array_equal(vox(window, t0, t1, checked=True), expected)
    with pytest.raises(InputError):  # the arguments are still checked
        vox(window, t1, t0, checked=True)


def test_a_bad_window_leaves_a_reused_voxelizer_correct_for_the_next() -> None:
    t0, t1, h, w = 0, 1000, 5, 6
    vox = Voxelizer(h, w, bins=3)
    good = np.sort(_random_events(50, t0, t1, h, w, seed=1), order='t', kind='stable')
    vox(good, t0, t1)
    outside = make_events([10], [6], [0], [1])
    with pytest.raises(EventError, match='outside'):
        vox(outside, t0, t1)
    other = np.sort(_random_events(20, t0, t1, h, w, seed=2), order='t', kind='stable')
    np.testing.assert_array_equal(vox(other, t0, t1), voxelize_events(other, t0, t1, h, w, 3))


@pytest.mark.skipif(not voxel_cpu.AVAILABLE, reason='numba is not installed')
def test_the_threaded_banded_pass_works_in_a_forked_child(monkeypatch) -> None:
    """The pool's threads exist in the parent only; a child forked after they started (a
    multiprocessing worker) must get its own, not wait forever on the parent's."""
    import multiprocessing

    monkeypatch.setattr(voxel_cpu, 'MIN_EVENTS_PER_THREAD', 1)
    h, w, bins = 64, 64, 4
    monkeypatch.setattr(voxel_cpu, 'BAND_BYTES', 4 * w * 2 * bins * 4)  # 4 rows a band
    threaded = []
    real = voxel_cpu.run_parallel
    monkeypatch.setattr(voxel_cpu, 'run_parallel', lambda c: threaded.append(len(c)) or real(c))
    events = np.sort(_random_events(5000, 0, 1000, h, w, seed=3), order='t', kind='stable')
    reference = voxelize_events(events, 0, 1000, h, w, bins, 'bilinear', compiled=False)
    np.testing.assert_array_equal(
        voxelize_events(events, 0, 1000, h, w, bins, 'bilinear', threads=2), reference
    )
    assert threaded == [2, 2, 2]  # the banded pass ran on the pool: its thread runs now
    with multiprocessing.get_context('fork').Pool(1) as pool:
        got = pool.apply_async(
            voxelize_events, (events, 0, 1000, h, w, bins, 'bilinear', False, None, 2)
        ).get(timeout=30)
    np.testing.assert_array_equal(got, reference)


@pytest.mark.parametrize('mode', ['count', 'bilinear'])
def test_binned_events_written_out_are_the_tensor(mode) -> None:
    h, w = 21, 30
    # the exposure's events (``checked``, as the Deblurrer passes them)
    events = _random_events(3000, 50, 950, h, w, seed=3)
    binned = bin_events(events, 0, 1000, 1, h, w, 5, mode)
    want = voxelize_events(events, 0, 1000, h, w, 5, mode, channels_last=True)
    dense = binned.dense()
    assert binned.shape == tuple(dense.shape) == (1, 10, h, w)
    assert dense.is_contiguous(memory_format=torch.channels_last)
    np.testing.assert_array_equal(dense[0].numpy(), want)
    factors = np.linspace(0.5, 1.5, 10, dtype=np.float32)
    scaled = want.transpose(1, 2, 0).copy()
    voxel_cpu.scale_channels(scaled.reshape(h * w, 10), factors)
    np.testing.assert_array_equal(binned.scaled(factors).dense()[0].permute(1, 2, 0), scaled)
    with pytest.raises(InputError, match='10 channel factors'):
        binned.scaled(np.ones(4, np.float32))
    with pytest.raises(InputError, match='voxel mode'):
        bin_events(events, 0, 1000, 1, h, w, 5, 'nearest')
