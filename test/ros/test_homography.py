"""Events resampled into a frame camera's grid: each frame pixel takes the events of the event
pixel nearest to its centre's preimage (checked against a per-pixel loop), so a finer frame grid
repeats events and a coarser one samples; what falls outside the frame is counted."""

from __future__ import annotations

import numpy as np
import pytest

from deblursr_core.events import EVENT_DTYPE
from deblursr_ros.homography import IDENTITY, EventToFrameMap, HomographyError, check_homography


def random_events(n: int, width: int, height: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    events = np.empty(n, EVENT_DTYPE)
    events['t'] = np.sort(rng.integers(0, 10**7, n))
    events['x'], events['y'] = rng.integers(0, width, n), rng.integers(0, height, n)
    events['p'] = rng.choice(np.array([-1, 1], np.int8), n)
    return events


def reference_map(events, matrix, frame_shape, sensor_shape):
    """Per frame pixel, the event pixel nearest its centre under H^-1; then every event copied
    to the frame pixels that sample its pixel, in time order (slow and plain)."""
    inverse = np.linalg.inv(np.asarray(matrix).reshape(3, 3))
    samples: dict[tuple[int, int], list[tuple[int, int]]] = {}
    for v in range(frame_shape[0]):
        for u in range(frame_shape[1]):
            x, y, w = inverse @ np.array([u, v, 1.0])
            if w <= 0:
                continue
            sx, sy = int(np.rint(x / w)), int(np.rint(y / w))
            if 0 <= sx < sensor_shape[1] and 0 <= sy < sensor_shape[0]:
                samples.setdefault((sx, sy), []).append((u, v))
    out = []
    for e in events:
        for u, v in sorted(
            samples.get((int(e['x']), int(e['y'])), []), key=lambda p: (p[1], p[0])
        ):
            out.append((e['t'], u, v, e['p']))
    return np.array(out, dtype=EVENT_DTYPE)


@pytest.mark.parametrize(
    'matrix',
    [
        (2.0, 0.0, 0.0, 0.0, 2.0, 0.0, 0.0, 0.0, 1.0),  # frame camera at twice the resolution
        (0.5, 0.0, 0.0, 0.0, 0.5, 0.0, 0.0, 0.0, 1.0),  # at half
        (1.19, -0.04, -3.9, 0.04, 1.19, -10.0, 0.0, 0.0, 1.0),  # rotated, scaled, shifted
        (1.0, 0.05, 2.0, -0.03, 0.9, 1.0, 1e-4, -2e-4, 1.0),  # projective
    ],
)
def test_the_mapping_equals_a_per_pixel_reference(matrix) -> None:
    events = random_events(3000, 24, 18)
    mapped = EventToFrameMap(matrix).map(events, (20, 30), (18, 24))
    expected = reference_map(events, matrix, (20, 30), (18, 24))
    np.testing.assert_array_equal(mapped.events, expected)
    assert np.all(np.diff(mapped.events['t']) >= 0)


def test_a_finer_frame_grid_repeats_each_event_on_the_pixels_it_covers() -> None:
    events = random_events(100, 8, 6)
    mapped = EventToFrameMap((2, 0, 0.5, 0, 2, 0.5, 0, 0, 1)).map(events, (12, 16), (6, 8))
    assert len(mapped.events) == 4 * len(events) and mapped.n_outside == mapped.n_unsampled == 0
    np.testing.assert_array_equal(mapped.events['x'] // 2, np.repeat(events['x'], 4))
    np.testing.assert_array_equal(mapped.events['y'] // 2, np.repeat(events['y'], 4))


def test_a_coarser_frame_grid_samples_one_event_pixel_per_frame_pixel() -> None:
    events = random_events(2000, 16, 12)
    # frame pixel u looks at event pixel 2 u + 0.4: the even ones; every event pixel is in view
    half = (0.5, 0, -0.2, 0, 0.5, -0.2, 0, 0, 1)
    mapped = EventToFrameMap(half).map(events, (6, 8), (12, 16))
    kept = (events['x'] % 2 == 0) & (events['y'] % 2 == 0)
    assert len(mapped.events) == kept.sum() and mapped.n_unsampled == len(events) - kept.sum()
    assert mapped.n_outside == 0


def test_events_outside_the_frame_are_dropped_and_counted() -> None:
    events = random_events(1000, 20, 10)
    shift = (1, 0, -10, 0, 1, 0, 0, 0, 1)  # the left half of the event sensor is off the frame
    mapped = EventToFrameMap(shift).map(events, (10, 10), (10, 20))
    left = events['x'] < 10
    assert mapped.n_outside == left.sum() and len(mapped.events) == (~left).sum()
    np.testing.assert_array_equal(mapped.events['x'], events['x'][~left] - 10)


def test_the_identity_passes_events_through_untouched() -> None:
    events = random_events(50, 8, 6)
    mapper = EventToFrameMap(IDENTITY)
    assert mapper.is_identity and mapper.map(events, (6, 8)).events is events


def test_an_unknown_sensor_size_reaches_as_far_as_the_frame_looks() -> None:
    events = random_events(500, 8, 6)
    known = EventToFrameMap((2, 0, 0, 0, 2, 0, 0, 0, 1)).map(events, (12, 16), (6, 8))
    unknown = EventToFrameMap((2, 0, 0, 0, 2, 0, 0, 0, 1)).map(events, (12, 16))
    np.testing.assert_array_equal(known.events, unknown.events)


def test_a_singular_or_short_matrix_is_refused() -> None:
    with pytest.raises(HomographyError, match='expected 9 finite numbers'):
        check_homography([1.0, 0.0])
    with pytest.raises(HomographyError, match='is singular'):
        check_homography([1, 2, 0, 2, 4, 0, 0, 0, 1])
