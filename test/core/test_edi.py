from __future__ import annotations

import numpy as np
import pytest
from core_scenes import translating_scene

from deblursr_core import EDI
from deblursr_core.edi import EventIntegrals
from deblursr_core.errors import InputError
from deblursr_core.events import make_events


def test_edi_with_the_true_threshold_recovers_the_sharp_video_exactly(scene) -> None:
    t0, t1 = scene.exposure
    ts = np.linspace(t0, t1, 23).astype(np.int64)
    frames = EDI(c=scene.c).deblur(scene.blurry, scene.events, scene.exposure, ts)
    for frame, t in zip(frames, ts):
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
        InputError, match='threshold c must be a positive number or None, got -0.1'
    ):
        EDI(c=-0.1)
    with pytest.raises(InputError, match=r'c_range must be \(low, high\)'):
        EDI(c_range=(0.5, 0.1))
