from __future__ import annotations

import numpy as np
import pytest
from core_scenes import translating_scene

from deblursr_core import EDI, edi_cpu
from deblursr_core.data.generate import generate_sample
from deblursr_core.data.synth import REALISTIC_SENSOR, SampleConfig
from deblursr_core.edi import EventIntegrals, _latent
from deblursr_core.errors import InputError
from deblursr_core.events import make_events
from deblursr_core.metrics import psnr
from deblursr_core.sim import DEFAULT_CONTRAST_THRESHOLD


def test_edi_with_the_true_threshold_recovers_the_sharp_video_exactly(scene) -> None:
    t0, t1 = scene.exposure
    ts = np.linspace(t0, t1, 23).astype(np.int64)
    frames = EDI(c=scene.c).deblur(scene.blurry, scene.events, scene.exposure, ts)
    for frame, t in zip(frames, ts, strict=True):
        np.testing.assert_allclose(frame, scene.sharp(int(t)), atol=2e-6)


@pytest.mark.parametrize(
    ('c', 'shifts', 'seed'), [(0.1, 30, 5), (0.2, 20, 1), (0.3, 8, 0), (0.5, 5, 2)]
)
def test_automatic_threshold_finds_the_true_one(c: float, shifts: int, seed: int) -> None:
    scene = translating_scene(c=c, shifts=shifts, seed=seed)
    edi = EDI()
    assert edi.estimate_c(scene.blurry, scene.events, scene.exposure) == pytest.approx(c, rel=0.02)
    mid = sum(scene.exposure) // 2
    frame = edi.deblur(scene.blurry, scene.events, scene.exposure, np.array([mid]))[0]
    assert edi.last_c == pytest.approx(c, rel=0.02)
    np.testing.assert_allclose(frame, scene.sharp(mid), atol=0.01)


def test_the_exposure_integral_is_exact_for_piecewise_constant_counts() -> None:
    # One pixel, events at 25% (+1) and 75% (-1) of the exposure: S = 0, 1, 0 over 1/4, 1/2, 1/4.
    events = make_events([25, 75], [0, 0], [0, 0], [1, -1])
    integrals = EventIntegrals.from_events(events, 0, 100, 1, 2)
    c = 0.4
    np.testing.assert_allclose(integrals.mean_exp(c), [0.5 + 0.5 * np.exp(c), 1.0])
    np.testing.assert_array_equal(
        integrals.counts_at(np.array([0, 25, 74, 100]))[:, 0], [0, 1, 1, 0]
    )


def test_edi_rejects_bad_thresholds() -> None:
    with pytest.raises(
        InputError, match=r'threshold c must be a positive number or None, got -0\.1'
    ):
        EDI(c=-0.1)
    with pytest.raises(InputError, match=r'c_range must be \(low, high\)'):
        EDI(c_range=(0.5, 0.1))


@pytest.mark.parametrize('index', [0, 1, 3])
def test_automatic_threshold_survives_mismatch_noise_events_and_read_noise(index: int) -> None:
    # The data set's sensor: mismatch sigma 0.03, background activity, hot pixels, refractory
    # period, read noise on the blurry frame. The old energy chose c at the top of its range here.
    cfg = SampleConfig(height=48, width=64, internal_rate=4)
    assert cfg.sensor == REALISTIC_SENSOR and cfg.sensor.threshold_sigma > 0
    sample = generate_sample('test', index, 7, cfg)
    exposure = tuple(int(t) for t in sample['exposure_ns'])
    edi = EDI()
    frames = edi.deblur(sample['blurry'], sample['events'], exposure, sample['gt_t_ns'])
    assert edi.last_c == pytest.approx(DEFAULT_CONTRAST_THRESHOLD, rel=0.25)
    deblurred = np.mean(
        [psnr(gt, frame) for gt, frame in zip(sample['sharp'], frames, strict=True)]
    )
    blurry = np.mean([psnr(gt, sample['blurry']) for gt in sample['sharp']])
    assert deblurred > blurry + 1.0


def test_automatic_threshold_of_an_exposure_without_events_is_finite() -> None:
    blurry = np.full((8, 8), 0.5, dtype=np.float32)
    events = make_events([], [], [], [])
    frame = EDI().deblur(blurry, events, (0, 100), np.array([50]))[0]
    np.testing.assert_allclose(frame, blurry, atol=1e-6)


@pytest.mark.skipif(not edi_cpu.AVAILABLE, reason='numba is not installed')
def test_the_compiled_latent_frames_equal_the_event_integrals_ones() -> None:
    # Ties in time, timestamps unsorted, repeated, at both ends and at an event's time (which
    # counts), pixels without events; c large enough that some latents clip at 1.
    rng = np.random.default_rng(4)
    n, h, w, t0, t1 = 4000, 9, 11, 500, 1_000_500
    times = np.sort(rng.integers(t0, t1 + 1, n))
    times[50:60] = times[50]
    x, y = rng.integers(0, w - 2, n), rng.integers(0, h, n)  # the last two columns stay still
    events = make_events(times, x, y, rng.choice([-1, 1], n))
    frame = rng.random((h, w), dtype=np.float32)
    timestamps = np.array([t1, t0, int(times[50]), 700_000, 700_000, int(times[-1]) - 1])
    for c in (0.05, 0.3, 0.9):
        compiled = edi_cpu.edi_frames(frame, events, t0, t1, timestamps, c)
        integrals = EventIntegrals.from_events(events, t0, t1, h, w)
        counts = integrals.counts_at(timestamps)
        reference = np.clip(_latent(frame.astype(np.float64), integrals, counts, c), 0.0, 1.0)
        np.testing.assert_allclose(compiled, reference.reshape(-1, h, w), rtol=1e-5, atol=1e-6)
        for threads in (2, 3, 20):  # bands of rows, each reading every event: the same frames
            banded = edi_cpu.edi_frames(frame, events, t0, t1, timestamps, c, threads=threads)
            assert np.array_equal(banded, compiled), threads
