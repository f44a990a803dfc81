from __future__ import annotations

import dataclasses
import functools

import numpy as np
import pytest
from core_scenes import translating_scene
from scipy.ndimage import gaussian_filter

from deblursr_core import EDI, threshold, threshold_cpu
from deblursr_core.data.generate import generate_sample
from deblursr_core.data.synth import REALISTIC_SENSOR, SampleConfig
from deblursr_core.deblurrer import prepare_inputs
from deblursr_core.edi import (
    LOG_EPS,
    SMOOTHING,
    EventIntegrals,
    energy_threshold,
    reference_windows,
)
from deblursr_core.errors import InputError
from deblursr_core.events import make_events
from deblursr_core.threshold import (
    balance_polarities,
    estimate_contrast_threshold,
    estimate_thresholds,
    polarity_ratio,
)

pytestmark = pytest.mark.skipif(not threshold_cpu.AVAILABLE, reason='numba is not installed')


def _inputs(blurry, events, exposure):
    frame, window, (t0, t1) = prepare_inputs(blurry, events, exposure)
    return frame, window, t0, t1


@functools.cache
def _sample(c_pos: float, c_neg: float, index: int) -> tuple:
    """A 96 x 128 exposure of the data set's sensor (mismatch, noise events, hot pixels, read
    noise) with the given ON / OFF thresholds."""
    sensor = dataclasses.replace(REALISTIC_SENSOR, contrast_pos=c_pos, contrast_neg=c_neg)
    sample = generate_sample('test', index, 7, SampleConfig(internal_rate=4, sensor=sensor))
    return _inputs(sample['blurry'], sample['events'], tuple(sample['exposure_ns']))


@functools.cache
def _exact(c_pos: float, c_neg: float, index: int) -> float:
    """The exact energy search on ``_sample(c_pos, c_neg, index)`` (seconds: computed once)."""
    return energy_threshold(*_sample(c_pos, c_neg, index))


@pytest.mark.parametrize(
    ('sigma', 'truncate'),
    [
        (SMOOTHING, 4.0),
        (threshold.SENSOR_SMOOTHING, 4.0),
        (threshold.SENSOR_SMOOTHING, threshold.SENSOR_TRUNCATE),
    ],
)
@pytest.mark.parametrize('shape', [(1, 1), (1, 6), (5, 1), (2, 3), (9, 7), (40, 50)])
def test_the_smoothed_gradient_is_numpys_gradient_of_scipys_gaussian(shape, sigma, truncate):
    # the sensor's sigma reaches 5 pixels: past the border of the smaller images, reflected again
    rng = np.random.default_rng(0)
    image = rng.random(shape, dtype=np.float32)
    h, w = shape
    yy, xx = np.mgrid[:h, :w]
    at = ((yy + 1) * (w + 2) + xx + 1).ravel().astype(np.int32)  # the padded box's indices
    out = np.empty((2, 1, at.size), np.float32)
    weights = threshold.gaussian_weights(sigma, truncate).astype(np.float32)
    threshold_cpu.gradients_at(image[None], weights, at, out)
    smooth = gaussian_filter(image.astype(np.float64), sigma, truncate=truncate)
    gx = np.gradient(smooth, axis=1) if w > 1 else np.zeros_like(smooth)
    gy = np.gradient(smooth, axis=0) if h > 1 else np.zeros_like(smooth)
    np.testing.assert_allclose(out[0, 0], gx.ravel(), atol=1e-6)
    np.testing.assert_allclose(out[1, 0], gy.ravel(), atol=1e-6)


@pytest.mark.parametrize('pick', ['stretches', 'every 2nd column', 'scattered'])
def test_the_gradients_at_a_subset_are_the_full_images_there(pick: str) -> None:
    # runs of consecutive indices (stretches of rows) take the vectorized differences, short
    # runs (a lattice of every 2nd column, scattered pixels) a gather: the same values
    rng = np.random.default_rng(4)
    h, w = 30, 41
    stack = rng.random((3, h, w), dtype=np.float32)
    yy, xx = np.mgrid[:h, :w]
    every = ((yy + 1) * (w + 2) + xx + 1).astype(np.int32)
    if pick == 'stretches':
        chosen = (xx > rng.integers(0, w, (h, 1))) & (xx < rng.integers(0, w, (h, 1)) + 10)
    elif pick == 'every 2nd column':
        chosen = (yy % 2 == 0) & (xx % 2 == 0)
    else:
        chosen = rng.random((h, w)) < 0.2
    at = every[chosen]
    weights = threshold.gaussian_weights(threshold.SENSOR_SMOOTHING, 2.0).astype(np.float32)
    full = np.empty((2, 3, every.size), np.float32)
    threshold_cpu.gradients_at(stack, weights, every.ravel(), full)
    part = np.empty((2, 3, at.size), np.float32)
    threshold_cpu.gradients_at(stack, weights, at, part)
    np.testing.assert_array_equal(part, full[:, :, chosen.ravel()])


def _reference_indices(t: np.ndarray, references: int):
    """edi.reference_windows' windows as event indices, in numpy."""
    n, t = t.size, np.ascontiguousarray(t)
    bounds = np.linspace(0, n, references + 1).astype(np.int64)
    times, lo, hi = (
        np.empty(references, np.int64),
        np.zeros(references, np.int64),
        np.zeros(references, np.int64),
    )
    for j in range(references):
        if bounds[j + 1] <= bounds[j]:
            times[j] = t[min(bounds[j], n - 1)]
            continue
        first, last = t[bounds[j]], t[bounds[j + 1] - 1]
        times[j] = (first + last) // 2
        lo[j] = np.searchsorted(t, first, 'left')
        hi[j] = np.searchsorted(t, last + 1, 'right')
    return np.searchsorted(t, times, 'right'), lo, hi


@pytest.mark.parametrize(('n', 'references'), [(1, 8), (5, 8), (8, 8), (1000, 8), (997, 15)])
def test_the_reference_indices_are_numpys_on_the_strided_time_field(n: int, references: int):
    rng = np.random.default_rng(n)
    times = np.sort(rng.integers(0, 50, n))  # many ties, and events one ns after a window's
    events = make_events(times, np.zeros(n, int), np.zeros(n, int), np.ones(n, int))
    got = threshold_cpu.reference_indices(events['t'], references)
    for mine, theirs in zip(got, _reference_indices(events['t'], references), strict=True):
        np.testing.assert_array_equal(mine, theirs)


def test_the_eigenvectors_are_numpys_up_to_sign_by_descending_eigenvalue() -> None:
    rng = np.random.default_rng(2)
    for n in (1, 2, 5, 8):
        a = rng.standard_normal((n, 40))
        gram = a @ a.T
        vectors = threshold_cpu.eigenvectors(gram)
        values, expected = np.linalg.eigh(gram)
        expected = expected[:, ::-1]
        np.testing.assert_allclose(np.abs((vectors * expected).sum(0)), 1.0, atol=1e-9)
        np.testing.assert_allclose(vectors.T @ gram @ vectors, np.diag(values[::-1]), atol=1e-9)
    assert np.array_equal(threshold_cpu.eigenvectors(np.zeros((3, 3))), np.eye(3))


@pytest.mark.parametrize('u', [-3.1, -2.0, -1.37, -0.2, 0.0, 0.4])
def test_the_interpolation_is_exact_on_cubics_with_its_nodes_around_u(u: float) -> None:
    grid = np.linspace(np.log(0.05), 0.0, 8)
    rng = np.random.default_rng(2)
    coefficients = rng.normal(size=(4, 3))  # three cubics in log c, one per column
    values = np.stack([np.polyval(coefficients[:, q], grid) for q in range(3)], axis=1)
    expected = [np.polyval(coefficients[:, q], u) for q in range(3)]
    np.testing.assert_allclose(threshold_cpu.interpolate(grid, values, u, 4), expected, atol=1e-9)
    # on a quintic, only the four nodes around u count: the cubic through them
    quintic = grid**5
    right = int(np.searchsorted(grid, u))
    first = min(max(right - 2, 0), grid.size - 4)
    nodes = grid[first : first + 4]
    cubic = np.polyfit(nodes, nodes**5, 3)
    got = threshold_cpu.interpolate(grid, quintic[:, None], u, 4)[0]
    assert got == pytest.approx(np.polyval(cubic, u), abs=1e-9)


def test_the_on_count_is_numpys() -> None:
    p = np.random.default_rng(4).choice(np.array([-1, 1], np.int8), 1001)
    events = make_events(np.arange(p.size), np.zeros(p.size, int), np.zeros(p.size, int), p)
    assert threshold_cpu.count_positive(events['p']) == np.count_nonzero(p > 0)


@pytest.mark.skipif(not threshold_cpu.AVAILABLE, reason='needs numba')
def test_the_pixel_pass_equals_numpy_per_pixel_with_overlapping_and_empty_windows() -> None:
    # windows from tied timestamps share events; a window of no events is (0, 0)
    rng = np.random.default_rng(3)
    n, h, w = 400, 6, 7
    x, y = rng.integers(0, w, n), rng.integers(0, h, n)
    p = rng.choice(np.array([-1, 1], np.int8), n)
    win_lo = np.array([0, 40, 95, 0, 200, 260], np.int64)
    win_hi = np.array([50, 100, 180, 0, 270, 400], np.int64)
    state = threshold_cpu.pixel_pass((y * w + x).astype(np.int32), p, h * w, win_lo, win_hi)
    for pixel in range(h * w):
        mine = np.flatnonzero(y * w + x == pixel)
        levels = np.cumsum(p[mine].astype(np.int64))
        bits = 0
        for j, (lo, hi) in enumerate(zip(win_lo, win_hi, strict=True)):
            if np.any((mine >= lo) & (mine < hi)):
                bits |= 1 << (j + 2)
        expected = (
            [levels[-1], min(levels.min(), 0), max(levels.max(), 0), bits | min(mine.size, 2)]
            if mine.size
            else [0, 0, 0, 0]
        )
        assert state[pixel].tolist() == expected, pixel


@pytest.mark.parametrize('moving', [0, 1, 5, 60])
def test_the_masks_box_is_the_moving_masks_bounding_box(moving: int) -> None:
    rng = np.random.default_rng(moving)
    h, w = 13, 17
    state = np.zeros((h * w, 4), np.int32)
    state[rng.choice(h * w, 40, replace=False), 3] = 1  # one event: not moving
    state[rng.choice(h * w, moving, replace=False), 3] = 2 | 4
    grown, box = threshold_cpu.dilated_masks(state, h, w, 2)
    rows, cols = np.flatnonzero((grown >> 15).any(1)), np.flatnonzero((grown >> 15).any(0))
    expected = [rows[0], rows[-1] + 1, cols[0], cols[-1] + 1] if rows.size else [0, 0, 0, 0]
    assert box.tolist() == expected


@pytest.mark.parametrize(('step', 'screen'), [(1, 1), (2, 1), (3, 1), (1, 4), (2, 3)])
def test_the_box_tables_list_the_boxs_moving_and_event_pixels_in_row_order(
    step: int, screen: int
) -> None:
    rng = np.random.default_rng(9)
    h, w, n = 11, 13, 300
    x, y = rng.integers(0, w, n), rng.integers(0, h, n)
    p = rng.choice(np.array([-1, 1], np.int8), n)
    state = threshold_cpu.pixel_pass(
        (y * w + x).astype(np.int32), p, h * w, *([np.zeros(1, np.int64)] * 2)
    )
    state[rng.random(h * w) < 0.3] = 0  # pixels without events
    grown = rng.integers(0, 1 << 16, (h, w)).astype(np.uint16)
    frame = rng.random((h, w), dtype=np.float32)
    y0, y1, x0, x1 = 2, 10, 1, 12
    box = np.array([y0, y1, x0, x1])
    tables = threshold_cpu.box_tables(state, grown, frame, box, 0.01, step, screen)
    padded, bits, local, pixel_of, beta, top, start, offset, cursor, screened = tables
    ys, xs = np.mgrid[y0:y1, x0:x1]
    lattice = (ys % step == 0) & (xs % step == 0) & (grown[y0:y1, x0:x1] >> 15 == 1)
    chosen = (ys // step) % screen == 0  # the screened rows' pixels come first, in row order
    padded_index = (ys - y0 + 1) * (x1 - x0 + 2) + xs - x0 + 1
    order = np.r_[padded_index[lattice & chosen], padded_index[lattice & ~chosen]]
    np.testing.assert_array_equal(padded, order)
    assert screened == np.count_nonzero(lattice & chosen)
    flags = grown[y0:y1, x0:x1]
    expected_bits = np.r_[flags[lattice & chosen], flags[lattice & ~chosen]] & 0x7FFF
    np.testing.assert_array_equal(bits, expected_bits)
    fired = (state[:, 3] & 3 > 0).reshape(h, w)[y0:y1, x0:x1]
    np.testing.assert_array_equal(local, np.flatnonzero(fired))
    np.testing.assert_array_equal(pixel_of, (ys * w + xs)[fired])
    b = frame[y0:y1, x0:x1][fired]
    np.testing.assert_allclose(beta, b / (b + np.float32(0.01)), rtol=1e-6)
    np.testing.assert_array_equal(top, state[pixel_of, 2])
    extent = state[pixel_of, 2] - state[pixel_of, 1] + 1
    np.testing.assert_array_equal(offset, np.r_[0, np.cumsum(extent)])
    np.testing.assert_array_equal(start, offset[:-1] - state[pixel_of, 1])
    expected = np.full(h * w, -1, np.int32)
    expected[pixel_of] = start
    np.testing.assert_array_equal(cursor, expected)


def test_the_level_histogram_gives_the_exact_exposure_mean_of_exp_cs() -> None:
    # Random events on a small sensor, with ties in time, runs of one polarity and pixels that
    # come back to their start level: m_c from the histogram equals EventIntegrals' exact one.
    rng = np.random.default_rng(3)
    n, h, w, t0, t1 = 3000, 12, 10, 1_000, 901_000
    times = np.sort(rng.integers(t0, t1 + 1, n))
    times[100:110] = times[100]
    events = make_events(
        times, rng.integers(0, w, n), rng.integers(0, h, n), rng.choice([-1, 1], n)
    )
    frame = rng.random((h, w), dtype=np.float32)
    problem = threshold._Problem(frame, events, t0, t1, references=4)
    cs = np.array([0.05, 0.3, 1.0])
    log_sums = threshold_cpu.log_level_sums(problem.hist, problem.offset, cs)
    log_m = cs[:, None] * problem.top[None] + log_sums.astype(np.float64)
    integrals = EventIntegrals.from_events(events, t0, t1, h, w)
    assert problem.shape == (h, w)  # every pixel moves: the box is the frame
    for i, c in enumerate(cs):
        exact = np.log(integrals.mean_exp(c))[problem.local]
        np.testing.assert_allclose(log_m[i], exact, rtol=1e-5, atol=1e-5)


def _first_order_energy(
    frame, window, t0, t1, c, references, step=1, sigma=SMOOTHING, screen=1
) -> float:
    """The reference: edi_energy's formula on log(B + eps) + beta (c S_r - log m_c), float64,
    with scipy's filter and numpy's gradient on the whole frame, summed over the pixels on every
    ``step``-th row and column (of those rows every ``screen``-th only)."""
    h, w = frame.shape
    integrals = EventIntegrals.from_events(window, t0, t1, h, w)
    times, active, moving = reference_windows(integrals.events, references, h, w)
    counts = integrals.counts_at(times).reshape(-1, h, w)
    frame = frame.astype(np.float64)
    beta = frame / (frame + LOG_EPS)
    z = c * counts - np.log(integrals.mean_exp(c)).reshape(1, h, w)
    logs = gaussian_filter(np.log(frame + LOG_EPS) + beta * z, (0, sigma, sigma))
    _, gy, gx = np.gradient(logs)
    lattice = np.zeros((h, w), bool)
    lattice[:: step * screen, ::step] = True
    edges = np.hypot(gx, gy) * (moving & lattice)
    off = (edges * ~active).sum(axis=(1, 2))
    return float((off / np.sqrt(edges.sum(axis=(1, 2)))).mean())


def test_the_compiled_energy_equals_the_first_order_energy_in_numpy() -> None:
    frame, window, t0, t1 = _sample(0.2, 0.2, 1)
    references = 8
    problem = threshold._Problem(frame, window, t0, t1, references)
    cs = np.exp(np.linspace(np.log(0.05), 0.0, 6))
    phis, basis = problem.basis(cs, rank=cs.size)  # full rank: U_c exact on the grid
    for i, c in enumerate(cs):
        expected = _first_order_energy(frame, window, t0, t1, c, references)
        assert problem.energy(float(c), phis[i], basis) == pytest.approx(expected, rel=1e-4)


def test_on_a_box_inside_the_frame_the_energy_is_the_first_order_energy() -> None:
    # events in one corner of a larger frame: the box starts at a row and column past 0 and is
    # narrower than the frame, so the reference images are read from the frame-wide cursors
    rng = np.random.default_rng(12)
    h, w, n, t0, t1 = 48, 64, 4000, 0, 40_000_000
    frame = rng.uniform(0.05, 1.0, (h, w)).astype(np.float32)
    events = make_events(
        np.sort(rng.integers(t0, t1 + 1, n)),
        rng.integers(30, 55, n),
        rng.integers(18, 36, n),
        rng.choice([-1, 1], n),
    )
    problem = threshold._Problem(frame, events, t0, t1, references=8)
    assert problem.shape[0] < h and problem.shape[1] < w  # a box inside the frame
    cs = np.exp(np.linspace(np.log(0.05), 0.0, 6))
    phis, basis = problem.basis(cs, rank=cs.size)
    for i in (1, 4):
        expected = _first_order_energy(frame, events, t0, t1, cs[i], 8)
        assert problem.energy(float(cs[i]), phis[i], basis) == pytest.approx(expected, rel=1e-4)


@pytest.mark.parametrize('step', [2, 3])
def test_the_energy_on_a_lattice_sums_over_its_pixels_only(step: int) -> None:
    frame, window, t0, t1 = _sample(0.3, 0.3, 0)
    sigma = threshold.SENSOR_SMOOTHING
    every = threshold._Problem(frame, window, t0, t1, 8, sigma)
    problem = threshold._Problem(frame, window, t0, t1, 8, sigma, step)
    assert 0 < problem.padded.size < every.padded.size / (step * step) * 1.3
    cs = np.exp(np.linspace(np.log(0.05), 0.0, 6))
    phis, basis = problem.basis(cs, rank=cs.size)
    for i in (1, 4):
        expected = _first_order_energy(frame, window, t0, t1, cs[i], 8, step, sigma)
        assert problem.energy(float(cs[i]), phis[i], basis) == pytest.approx(expected, rel=1e-4)


@pytest.mark.parametrize(('step', 'screen'), [(1, 4), (2, 4), (1, 3)])
def test_the_screened_energy_sums_over_the_screened_rows_only(step: int, screen: int) -> None:
    frame, window, t0, t1 = _sample(0.3, 0.3, 0)
    sigma = threshold.SENSOR_SMOOTHING
    problem = threshold._Problem(frame, window, t0, t1, 8, sigma, step, screen=screen)
    lattice = threshold._Problem(frame, window, t0, t1, 8, sigma, step)
    assert 0 < problem.screened < problem.padded.size / screen * 1.5
    np.testing.assert_array_equal(np.sort(problem.padded), lattice.padded)  # only the order
    cs = np.exp(np.linspace(np.log(0.05), 0.0, 6))
    phis, basis = problem.basis(cs, rank=cs.size)
    for i in (1, 4):
        every = _first_order_energy(frame, window, t0, t1, cs[i], 8, step, sigma)
        assert problem.energy(float(cs[i]), phis[i], basis) == pytest.approx(every, rel=1e-4)
        screened = _first_order_energy(frame, window, t0, t1, cs[i], 8, step, sigma, screen)
        assert problem.energy(float(cs[i]), phis[i], basis, screened=True) == pytest.approx(
            screened, rel=1e-4
        )


@pytest.mark.parametrize(('c_pos', 'c_neg'), [(0.1, 0.1), (0.35, 0.35), (0.15, 0.3)])
def test_screening_the_grid_leaves_the_estimate_where_it_was(c_pos: float, c_neg: float):
    # the grid's energies on every 4th row only choose the bracket; the steps take every pixel
    for index in (0, 1):
        frame, window, t0, t1 = _sample(c_pos, c_neg, index)
        problem = threshold._Problem(
            frame, window, t0, t1, 8, truncate=threshold.TRUNCATE, screen=4
        )
        assert problem.screened >= threshold.SCREEN_MIN_PIXELS  # the grid is screened here
        every = estimate_contrast_threshold(frame, window, t0, t1, screen=1)
        screened = estimate_contrast_threshold(frame, window, t0, t1, screen=4)
        assert screened == pytest.approx(every, rel=0.01), index


@pytest.mark.parametrize(
    ('c', 'shifts', 'seed'), [(0.1, 30, 5), (0.2, 20, 1), (0.3, 8, 0), (0.5, 5, 2)]
)
def test_the_estimate_finds_the_threshold_of_exact_scenes(c: float, shifts: int, seed: int):
    scene = translating_scene(c=c, shifts=shifts, seed=seed)
    frame, window, t0, t1 = _inputs(scene.blurry, scene.events, scene.exposure)
    assert estimate_contrast_threshold(frame, window, t0, t1) == pytest.approx(c, rel=0.02)


# (ON, OFF) thresholds of the simulated sensor; two scenes each
SENSORS = [(0.1, 0.1), (0.2, 0.2), (0.35, 0.35), (0.5, 0.5), (0.15, 0.3), (0.3, 0.15)]


@pytest.mark.parametrize(('c_pos', 'c_neg'), SENSORS)
def test_the_estimate_agrees_with_the_exact_energy_search(c_pos: float, c_neg: float) -> None:
    for index in (0, 1):
        frame, window, t0, t1 = _sample(c_pos, c_neg, index)
        fast = estimate_contrast_threshold(frame, window, t0, t1)
        assert fast == pytest.approx(_exact(c_pos, c_neg, index), rel=0.05), index


def test_the_estimate_is_as_close_to_the_truth_as_the_exact_search() -> None:
    # Over thresholds 0.1 - 0.5, ON = OFF and ON != OFF (the truth: their geometric mean).
    fast_errors, exact_errors = [], []
    for c_pos, c_neg in SENSORS:
        truth = np.sqrt(c_pos * c_neg)
        for index in (0, 1, 3):
            frame, window, t0, t1 = _sample(c_pos, c_neg, index)
            fast = estimate_contrast_threshold(frame, window, t0, t1)
            fast_errors.append(abs(np.log(fast / truth)))
            exact_errors.append(abs(np.log(_exact(c_pos, c_neg, index) / truth)))
    assert np.median(fast_errors) <= np.median(exact_errors) + 0.02
    assert np.median(fast_errors) < 0.3  # within about 35 % of the truth for half the scenes


def test_without_events_or_motion_the_estimate_is_the_middle_of_the_range() -> None:
    frame = np.full((8, 8), 0.5, np.float32)
    empty = make_events([], [], [], [])
    middle = np.sqrt(0.05 * 1.0)
    assert estimate_contrast_threshold(frame, empty, 0, 100) == pytest.approx(middle)
    single = make_events([10, 20], [1, 5], [1, 5], [1, -1])  # one event per pixel: no motion
    assert estimate_contrast_threshold(frame, single, 0, 100) == pytest.approx(middle)


def test_the_estimate_rejects_bad_search_settings() -> None:
    frame, window, t0, t1 = _sample(0.2, 0.2, 0)
    for step in (0, 1.5):
        with pytest.raises(InputError, match='energy_step'):
            estimate_contrast_threshold(frame, window, t0, t1, energy_step=step)
    with pytest.raises(InputError, match='truncate'):
        estimate_contrast_threshold(frame, window, t0, t1, truncate=0.0)
    for screen in (0, 2.0):
        with pytest.raises(InputError, match='screen must be an integer >= 1'):
            estimate_contrast_threshold(frame, window, t0, t1, screen=screen)
    frame = np.zeros((4, 4), np.float32)
    empty = make_events([], [], [], [])
    with pytest.raises(InputError, match=r'c_range must be \(low, high\) with 0 < low < high'):
        estimate_contrast_threshold(frame, empty, 0, 100, c_range=(0.5, 0.1))
    with pytest.raises(InputError, match=r'need 1 <= references <= 15, candidates >= 2'):
        estimate_contrast_threshold(frame, empty, 0, 100, references=16)
    with pytest.raises(InputError, match=r'rank >= 1; got 8, 8, 4, 0'):
        estimate_contrast_threshold(frame, empty, 0, 100, rank=0)


def test_without_numba_the_estimate_is_the_exact_search(monkeypatch) -> None:
    frame, window, t0, t1 = _sample(0.2, 0.2, 0)
    monkeypatch.setattr(threshold_cpu, 'AVAILABLE', False)
    expected = energy_threshold(frame, window, t0, t1, candidates=8, references=8, refinements=4)
    assert estimate_contrast_threshold(frame, window, t0, t1) == expected


def test_edi_chooses_its_threshold_with_the_fast_estimate_unless_told_otherwise() -> None:
    frame, window, t0, t1 = _sample(0.2, 0.2, 0)
    mid = np.array([(t0 + t1) // 2])
    fast = EDI()
    fast.deblur(frame, window, (t0, t1), mid)
    assert fast.last_c == estimate_contrast_threshold(frame, window, t0, t1)
    assert fast.estimate_c(frame, window, (t0, t1)) == fast.last_c
    exact = EDI(estimator='energy')
    exact.deblur(frame, window, (t0, t1), mid)
    assert exact.last_c == energy_threshold(frame, window, t0, t1)
    with pytest.raises(InputError, match=r"estimator must be one of \['fast', 'energy'\]"):
        EDI(estimator='guess')


def _pixel_events(on_per_pixel: int, off_per_pixel: int, pixels: int = 4):
    t, x, y, p = [], [], [], []
    for k in range(pixels):
        for i in range(on_per_pixel):
            t.append(10 * i + k), x.append(k), y.append(1), p.append(1)
        for i in range(off_per_pixel):
            t.append(10 * i + k + 5), x.append(k), y.append(1), p.append(-1)
    order = np.argsort(t, kind='stable')
    return make_events(*(np.asarray(v)[order] for v in (t, x, y, p)))


def test_the_polarity_ratio_is_read_from_the_counts_outside_the_dead_zone() -> None:
    assert polarity_ratio(_pixel_events(60, 30)) == pytest.approx(2.0)
    assert polarity_ratio(_pixel_events(30, 75)) == pytest.approx(0.4)
    assert polarity_ratio(_pixel_events(36, 30)) == 1.0  # 1.2: a scene's brightening, not c
    assert polarity_ratio(_pixel_events(200, 25)) == pytest.approx(3.0)  # clipped
    assert polarity_ratio(_pixel_events(20, 2)) == 1.0  # too few OFF events to tell


def test_balancing_keeps_every_kth_event_of_the_more_frequent_polarity_per_pixel() -> None:
    window = _pixel_events(6, 3)
    balanced = balance_polarities(window, 2.0)
    on = balanced[balanced['p'] > 0]
    assert (balanced['p'] < 0).sum() == 12  # OFF untouched
    for k in range(4):
        kept = on[on['x'] == k]['t']
        assert kept.tolist() == [10 * i + k for i in (1, 3, 5)]  # the 2nd, 4th and 6th
    assert np.all(np.diff(balanced['t']) >= 0)  # still in time order
    off_thinned = balance_polarities(_pixel_events(3, 9), 1.0 / 3.0)
    assert (off_thinned['p'] < 0).sum() == 12 and (off_thinned['p'] > 0).sum() == 12
    assert balance_polarities(window, 1.0) is window


@pytest.mark.parametrize('ratio', [2.0, 1.7, 0.45])
def test_the_compiled_balancing_equals_numpys(monkeypatch, ratio: float) -> None:
    _, window, _, _ = _sample(0.15, 0.3, 0)
    compiled = balance_polarities(window, ratio, (96, 128))
    monkeypatch.setattr(threshold_cpu, 'AVAILABLE', False)
    assert np.array_equal(balance_polarities(window, ratio), compiled)
    assert 0 < compiled.size < window.size


@pytest.mark.parametrize(('c_pos', 'c_neg'), [(0.15, 0.3), (0.4, 0.2)])
def test_the_pair_estimate_separates_on_from_off(c_pos: float, c_neg: float) -> None:
    errors = []
    for index in (0, 1):
        frame, window, t0, t1 = _sample(c_pos, c_neg, index)
        on, off = estimate_thresholds(frame, window, t0, t1)
        assert (off / on > 1.4) == (c_neg > c_pos) and (on / off > 1.4) == (c_pos > c_neg)
        errors += [abs(np.log(on / c_pos)), abs(np.log(off / c_neg))]
    assert np.median(errors) < 0.3


def test_on_a_symmetric_sensor_the_pair_estimate_is_the_single_estimate() -> None:
    frame, window, t0, t1 = _sample(0.2, 0.2, 0)
    assert polarity_ratio(window) == 1.0
    c = estimate_contrast_threshold(
        frame,
        window,
        t0,
        t1,
        smoothing=threshold.SENSOR_SMOOTHING,
        energy_step=threshold.SENSOR_ENERGY_STEP,
        truncate=threshold.SENSOR_TRUNCATE,
        rank=threshold.SENSOR_RANK,
        refinements=threshold.SENSOR_REFINEMENTS,
    )
    assert estimate_thresholds(frame, window, t0, t1) == (c, c)


def test_the_sensor_smoothing_reads_c_closer_on_a_sensor_with_mismatch() -> None:
    from deblursr_core.grid import CONDITIONS

    mismatch = next(c for c in CONDITIONS if c.name == 'mismatch')  # sigma 0.08, c = 0.25
    config = dataclasses.replace(mismatch.sample_config(), height=120, width=160)
    edi_errors, sensor_errors = [], []
    for index in range(4):
        sample = generate_sample('test', index, 3, config)
        frame, window, t0, t1 = _inputs(
            sample['blurry'], sample['events'], tuple(sample['exposure_ns'])
        )
        edi_errors.append(abs(np.log(estimate_contrast_threshold(frame, window, t0, t1) / 0.25)))
        on, off = estimate_thresholds(frame, window, t0, t1)
        sensor_errors.append(abs(np.log(np.sqrt(on * off) / 0.25)))
    assert np.mean(sensor_errors) < 0.75 * np.mean(edi_errors)  # measured: 0.54 against 1.02
