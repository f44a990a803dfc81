from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from deblursr_core import events_scan
from deblursr_core.errors import EventError
from deblursr_core.events import (
    EVENT_DTYPE,
    empty_events,
    make_events,
    normalized_time,
    slice_window,
    time_index,
    validate_events,
)


def test_event_dtype_is_the_shared_layout() -> None:
    assert EVENT_DTYPE.descr == [('t', '<i8'), ('x', '<u2'), ('y', '<u2'), ('p', '|i1')]
    assert empty_events().dtype == EVENT_DTYPE and empty_events().size == 0


def test_make_events_sorts_by_time_stably_and_reads_zero_polarity_as_negative() -> None:
    events = make_events([30, 10, 10], [1, 2, 3], [0, 0, 0], [1, 0, 1])
    assert events['t'].tolist() == [10, 10, 30]
    assert events['x'].tolist() == [2, 3, 1]
    assert events['p'].tolist() == [-1, 1, 1]


def test_make_events_without_sort_rejects_unsorted_times() -> None:
    with pytest.raises(EventError, match=r'sorted by t, but event 1 \(t=5\) precedes event 0'):
        make_events([9, 5], [0, 0], [0, 0], [1, 1], sort=False)


@pytest.mark.parametrize(
    ('columns', 'message'),
    [
        (([1, 2], [0], [0, 0], [1, 1]), r'one length, got t=2, x=1'),
        (([1], [70000], [0], [1]), r'x must be in \[0, 65535\]'),
        (([1], [0], [0], [2]), r'polarity must be \+1/-1 \(or 1/0\), found \[2\]'),
        (([1.5], [0], [0], [1]), r't must hold integers, got dtype float64'),
    ],
)
def test_make_events_names_the_bad_column(columns: tuple, message: str) -> None:
    with pytest.raises(EventError, match=message):
        make_events(*columns)


def test_validate_events_rejects_events_outside_the_image() -> None:
    events = make_events([1, 2], [5, 9], [3, 4], [1, -1])
    validate_events(events, height=5, width=10)
    with pytest.raises(EventError, match=r'event x=9 is outside the image \(width 9\)'):
        validate_events(events, height=5, width=9)
    with pytest.raises(EventError, match=r'event y=4 is outside the image \(height 4\)'):
        validate_events(events, height=4, width=10)


def test_validate_events_rejects_other_dtypes() -> None:
    with pytest.raises(EventError, match='must have dtype EVENT_DTYPE'):
        validate_events(np.zeros(3, dtype=[('t', '<f8'), ('x', '<u2'), ('y', '<u2'), ('p', 'i1')]))
    with pytest.raises(EventError, match='must be a numpy array of EVENT_DTYPE, got list'):
        validate_events([1, 2])  # type: ignore[arg-type]


def test_slice_window_is_closed_and_returns_a_view() -> None:
    events = make_events([0, 10, 10, 20, 30], [0] * 5, [0] * 5, [1] * 5)
    window = slice_window(events, 10, 20)
    assert window['t'].tolist() == [10, 10, 20]
    assert np.shares_memory(window, events)
    assert slice_window(events, 11, 19).size == 0
    with pytest.raises(EventError, match='before its start'):
        slice_window(events, 5, 4)


@given(
    st.lists(st.integers(-1000, 1000), max_size=60),
    st.integers(-1100, 1100),
    st.integers(0, 300),
)
def test_slice_window_matches_a_mask(times: list[int], t0: int, length: int) -> None:
    times = sorted(times)
    events = make_events(times, [0] * len(times), [0] * len(times), [1] * len(times))
    expected = [t for t in times if t0 <= t <= t0 + length]
    assert slice_window(events, t0, t0 + length)['t'].tolist() == expected


def test_normalized_time_maps_the_exposure_ends_exactly() -> None:
    t0, t1 = 1_700_000_000_123_456_789, 1_700_000_000_163_456_790
    tau = normalized_time(np.array([t0, t1, (t0 + t1) // 2]), t0, t1)
    assert tau[0] == -1.0 and tau[1] == 1.0
    assert abs(tau[2]) < 1e-7


@pytest.mark.skipif(not events_scan.AVAILABLE, reason='numba is not installed')
@pytest.mark.parametrize('seed', range(30))
def test_the_compiled_scan_finds_what_the_numpy_checks_find(seed: int) -> None:
    rng = np.random.default_rng(seed)
    n = int(rng.integers(1, 2000))
    events = np.zeros(n, dtype=EVENT_DTYPE)
    events['t'] = np.sort(rng.integers(0, 10**6, n))
    events['x'] = rng.integers(0, 1 << 16, n)
    events['y'] = rng.integers(0, 1 << 16, n)
    events['p'] = rng.choice([-1, 1], n)
    if seed % 3 == 1 and n > 1:  # one step back in time
        i = int(rng.integers(1, n))
        events['t'][i] = events['t'][i - 1] - 1
    if seed % 2 == 1:
        events['p'][rng.integers(0, n)] = rng.choice([0, 2, -5])
    t, p = events['t'], events['p']
    expected = (
        not np.any(t[1:] < t[:-1]),
        not np.any((p != 1) & (p != -1)),
        int(events['x'].max()),
        int(events['y'].max()),
    )
    assert events_scan.scan_events(events) == expected


@given(st.lists(st.integers(-50, 50), max_size=60), st.integers(-60, 60))
def test_time_index_is_searchsorted_on_the_strided_field(times: list[int], value: int) -> None:
    events = make_events(sorted(times), [0] * len(times), [0] * len(times), [1] * len(times))
    t = events['t']
    assert not t.flags.c_contiguous or t.size < 2  # a strided view: what numpy would copy
    for side in ('left', 'right'):
        assert time_index(t, value, side) == int(np.searchsorted(t, value, side))
    with pytest.raises(ValueError, match="side must be 'left' or 'right'"):
        time_index(t, value, 'middle')


@pytest.mark.skipif(not events_scan.AVAILABLE, reason='numba is not installed')
@pytest.mark.parametrize('time_dtype', [np.float32, np.float64])
def test_the_event_fields_are_the_records_fields(time_dtype) -> None:
    # the compiled passes read these instead of the packed records: pixel, time share, polarity
    rng = np.random.default_rng(5)
    n, h, w, t0, t1 = 500, 260, 346, 10_000, 50_010_000
    events = make_events(
        np.sort(rng.integers(t0, t1 + 1, n)), rng.integers(0, w, n), rng.integers(0, h, n),
        rng.choice([-1, 1], n),
    )  # fmt: skip
    pixel, time, p = events_scan.event_fields(events, w, t0, t1, time_dtype)
    assert pixel.dtype == np.int32 and time.dtype == time_dtype and p.dtype == np.int8
    np.testing.assert_array_equal(pixel, events['y'].astype(np.int64) * w + events['x'])
    expected = ((events['t'] - t0) * (1.0 / (t1 - t0))).astype(time_dtype)
    np.testing.assert_array_equal(time, expected)
    np.testing.assert_array_equal(p, events['p'])
    assert time[0] >= 0 and time[-1] <= 1
