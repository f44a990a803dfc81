"""The vectorizable exp, log and log1p (vector_math.py) against numpy's float64 functions."""

from __future__ import annotations

import numpy as np
import pytest

from deblursr_core import vector_math

pytestmark = pytest.mark.skipif(not vector_math.AVAILABLE, reason='numba is not installed')


def test_exp_shifted_is_within_float32_rounding_of_exp() -> None:
    values = np.linspace(-87.0, 0.0, 200_001, dtype=np.float32)
    shift = np.full_like(values, 3.5)
    out = np.empty_like(values)
    vector_math.exp_shifted(values + np.float32(3.5), shift, out, np.empty(values.size, np.int32))
    exact = np.exp((values + np.float32(3.5)).astype(np.float64) - 3.5)
    assert np.max(np.abs(out - exact) / exact) < 3e-7


def test_exp_shifted_holds_the_floor_below_float32s_normal_range() -> None:
    # a softmax term that small is 1e-38 of its sum, whose largest term is 1
    out = np.empty(2, np.float32)
    values = np.array([-200.0, -1e30], np.float32)
    vector_math.exp_shifted(values, np.zeros(2, np.float32), out, np.empty(2, np.int32))
    assert np.all((out > 0) & (out < 2e-38))


def test_log1p_in_place_is_within_float32_rounding_of_log1p() -> None:
    x = np.concatenate([
        [0.0, 1e-38, 1e-12, 6e-8, 1e-7],  # u = 1 + x rounds to 1 or nearly: log1p(x) = x
        np.linspace(0.0, 1e-3, 10_001)[1:],
        np.linspace(1e-3, 4.0, 100_001),  # bilinear event counts and their means
        np.geomspace(4.0, 3e38, 10_001),  # every exponent, past sqrt 2 in each octave
    ]).astype(np.float32)  # fmt: skip
    values = x.copy()
    vector_math.log1p_in_place(values, np.empty_like(values), np.empty(x.size, np.int32))
    exact = np.log1p(x.astype(np.float64))
    assert values[0] == 0.0
    assert np.max(np.abs(values[1:] - exact[1:]) / exact[1:]) < 3e-7


def test_log_in_place_is_within_float32_rounding_of_log() -> None:
    x = np.concatenate([
        np.geomspace(1.2e-38, 3e38, 20_001),  # every exponent, past sqrt 2 in each octave
        np.linspace(0.5, 2.0, 100_001),  # near 1, where log is near 0
    ]).astype(np.float32)  # fmt: skip
    values = x.copy()
    vector_math.log_in_place(values)
    exact = np.log(x.astype(np.float64))
    error = np.abs(values - exact)
    # relative where the log is away from 0, absolute near 1 (the float32 input's own rounding)
    assert np.max(error / np.maximum(np.abs(exact), 1.0)) < 3e-7
