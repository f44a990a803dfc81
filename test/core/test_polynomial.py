from __future__ import annotations

import numpy as np
import pytest
import torch

from deblursr_core.errors import InputError
from deblursr_core.polynomial import legendre_basis, render_polynomial


def test_legendre_basis_matches_numpy_and_has_zero_exposure_mean() -> None:
    tau = torch.linspace(-1, 1, 101, dtype=torch.float64)
    basis = legendre_basis(tau, 6)
    for j in range(1, 7):
        expected = np.polynomial.legendre.legval(tau.numpy(), [0] * j + [1])
        np.testing.assert_allclose(basis[:, j - 1].numpy(), expected, atol=1e-12)
        integral = np.polynomial.legendre.Legendre.basis(j).integ()
        assert integral(1) - integral(-1) == pytest.approx(0.0, abs=1e-12)


def test_polynomial_render_mean_equals_the_blurry_frame() -> None:
    coefficients = torch.randn(2, 10, 4, 5, dtype=torch.float64) * 0.2
    blurry = torch.rand(2, 1, 4, 5, dtype=torch.float64)
    samples = 5000
    tau = -1.0 + (torch.arange(samples, dtype=torch.float64) + 0.5) * (2.0 / samples)
    video = render_polynomial(coefficients, blurry, tau)
    torch.testing.assert_close(video.mean(1, keepdim=True), blurry, atol=1e-5, rtol=0)
    with pytest.raises(InputError, match=r'tau must be \(N,\) or \(B=2, N\)'):
        render_polynomial(coefficients, blurry, torch.zeros(3, 4))
