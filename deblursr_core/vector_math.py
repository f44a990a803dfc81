"""exp, log and log1p over float32 arrays, written for LLVM to vectorize inside numba kernels.

numba calls libm once per value for ``np.exp`` / ``math.log1p`` (10-20 ns each), and numpy's
float32 exp, log and log1p are vectorized only with AVX-512 (about 3 and 5 ns a value on an AVX2
CPU). These are Cephes' expf and logf (S. L. Moshier, Cephes Math Library: polynomial
coefficients from ``expf.c`` and ``logf.c``), relative error about 1e-7, each as plain loops of
arithmetic: the power of two and the exponent are made and read through an int32 view of float32
memory. ``test/core/test_vector_math.py`` checks them against numpy's float64 functions.

Compiled with ``inline='always'``: called inside a kernel, the loops are the caller's.
"""

from __future__ import annotations

import numpy as np

from deblursr_core.compiled import numba

__all__ = ['AVAILABLE', 'exp_shifted', 'log1p_in_place', 'log_in_place']

AVAILABLE = numba is not None

_LOG2E = np.float32(1.44269504088896341)
_LN2_HIGH = np.float32(0.693359375)  # ln 2 split so that whole * _LN2_HIGH is exact
_LN2_LOW = np.float32(-2.12194440e-4)
_EXP_POLY = tuple(
    np.float32(v)
    for v in (1.9875691500e-4, 1.3981999507e-3, 8.3334519073e-3, 4.1665795894e-2,
              1.6666665459e-1, 5.0000001201e-1)
)  # fmt: skip
_EXP_FLOOR = np.float32(-87.0)  # exp(-87) ~ 1.6e-38, near the smallest normal float32
_LOG_POLY = tuple(
    np.float32(v)
    for v in (7.0376836292e-2, -1.1514610310e-1, 1.1676998740e-1, -1.2420140846e-1,
              1.4249322787e-1, -1.6668057665e-1, 2.0000714765e-1, -2.4999993993e-1,
              3.3333331174e-1)
)  # fmt: skip
_SQRT_HALF = np.float32(0.707106781186547524)


def _exp_shifted(values, shift, out, bits):  # pragma: no cover - compiled
    """out = exp(values - shift), float32 rows of one length, for values <= shift (a softmax's
    terms: at most 1). Below exp(-87) it gives exp(-87), not a denormal or 0. ``bits``: int32
    scratch of that length."""
    p0, p1, p2, p3, p4, p5 = _EXP_POLY
    half = np.float32(0.5)
    one = np.float32(1.0)
    scales = bits.view(np.float32)  # 2^whole, built from its exponent bits
    for x in range(values.size):
        z = max(values[x] - shift[x], _EXP_FLOOR)
        whole = np.floor(z * _LOG2E + half)
        r = z - whole * _LN2_HIGH - whole * _LN2_LOW
        poly = ((((p0 * r + p1) * r + p2) * r + p3) * r + p4) * r + p5
        out[x] = poly * r * r + r + one
        bits[x] = (np.int32(whole) + np.int32(127)) << np.int32(23)
    for x in range(values.size):
        out[x] *= scales[x]


def _log_of_mantissa(m, e):  # pragma: no cover - compiled
    """log(m 2^e) for m in [1, 2): Cephes' logf after its range reduction."""
    q0, q1, q2, q3, q4, q5, q6, q7, q8 = _LOG_POLY
    one = np.float32(1.0)
    half = np.float32(0.5)
    low = m < _SQRT_HALF + _SQRT_HALF  # m in [1, sqrt 2): keep, else halve it
    m = m if low else m * half
    e = e if low else e + one
    f = m - one
    z = f * f
    y = (((((((q0 * f + q1) * f + q2) * f + q3) * f + q4) * f + q5) * f + q6) * f + q7) * f + q8
    y = y * f * z + e * _LN2_LOW - half * z
    return f + y + e * _LN2_HIGH


def _log_in_place(values):  # pragma: no cover - compiled
    """values = log(values) for positive normal float32 values (>= 1.2e-38), contiguous. One
    pass: each value's exponent read and its mantissa set to [1, 2) through an int32 view of
    the same memory, then the polynomial (0.6x the time of the pass a step through scratch that
    ``log1p_in_place`` takes, which needs x beside u = 1 + x)."""
    bits = values.view(np.int32)
    for i in range(values.size):
        word = bits[i]
        bits[i] = (word & np.int32(0x007FFFFF)) | np.int32(0x3F800000)
        values[i] = _log_of_mantissa(values[i], np.float32((word >> np.int32(23)) - np.int32(127)))


def _log_of_bits(bits, scratch):  # pragma: no cover - compiled
    """The float32 values that ``bits`` (int32) holds, positive and normal, replaced by their
    natural logs; ``scratch``: float32 of the same length."""
    mantissa = bits.view(np.float32)
    for i in range(bits.size):
        word = bits[i]
        scratch[i] = np.float32((word >> np.int32(23)) - np.int32(127))  # the exponent
        bits[i] = (word & np.int32(0x007FFFFF)) | np.int32(0x3F800000)  # mantissa in [1, 2)
    for i in range(bits.size):
        mantissa[i] = _log_of_mantissa(mantissa[i], scratch[i])


def _log1p_in_place(values, scratch, bits):  # pragma: no cover - compiled
    """values = log1p(values) for finite float32 values >= 0. ``scratch`` (float32) and ``bits``
    (int32) of the same length. Goldberg's form, log(u) x / (u - 1) with u = 1 + x rounded,
    keeps the small values' relative accuracy that log(1 + x) loses."""
    one = np.float32(1.0)
    logs = bits.view(np.float32)
    for i in range(values.size):
        logs[i] = values[i] + one  # u, read back as its bits
    _log_of_bits(bits, scratch)
    for i in range(values.size):
        x = values[i]
        u = x + one
        values[i] = x if u == one else logs[i] * (x / (u - one))


if AVAILABLE:
    _inline = numba.njit(cache=True, nogil=True, inline='always', error_model='numpy')
    exp_shifted = _inline(_exp_shifted)
    _log_of_mantissa = _inline(_log_of_mantissa)
    _log_of_bits = _inline(_log_of_bits)
    log1p_in_place = _inline(_log1p_in_place)
    # called from Python too: there its multiply-adds fused ('contract', within the tests'
    # float32 bounds); inside a kernel the kernel's own flags apply
    log_in_place = numba.njit(
        cache=True, nogil=True, inline='always', error_model='numpy', fastmath={'contract'}
    )(_log_in_place)
else:  # the callers are compiled kernels: without numba they are not called
    exp_shifted = _exp_shifted
    log_in_place = _log_in_place
    log1p_in_place = _log1p_in_place
