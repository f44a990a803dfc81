"""E-CIR-style polynomial representation (the baseline head): per pixel, a polynomial in time
whose exposure mean equals the blurry frame by construction.

    L(tau) = B + sum_{j=1..D} a_j P_j(tau)

with P_j the Legendre polynomials: each has zero mean over [-1, 1], so (1/T) * integral of L is B
exactly, and |P_j| <= 1 on the exposure keeps the coefficients well conditioned (E-CIR fits the
same function space through Lagrange bases at keypoints). Coefficients (B, D, H, W); blurry
(B, 1, H, W); tau (B, N) or (N,); output (B, N, H, W).
"""

from __future__ import annotations

import torch

from deblursr_core.errors import InputError

__all__ = ['legendre_basis', 'render_polynomial']


def legendre_basis(tau: torch.Tensor, degree: int) -> torch.Tensor:
    """P_1(tau) .. P_degree(tau), stacked on a new last axis: (..., degree). Bonnet's recursion
    (j + 1) P_{j+1} = (2j + 1) tau P_j - j P_{j-1}."""
    if degree < 1:
        raise InputError(f'polynomial degree must be >= 1, got {degree}')
    previous, current = torch.ones_like(tau), tau
    basis = [current]
    for j in range(1, degree):
        previous, current = current, ((2 * j + 1) * tau * current - j * previous) / (j + 1)
        basis.append(current)
    return torch.stack(basis, -1)


def render_polynomial(
    coefficients: torch.Tensor, blurry: torch.Tensor, tau: torch.Tensor
) -> torch.Tensor:
    """Render L(tau) (B, N, H, W) at any timestamps in [-1, 1]."""
    batch = blurry.shape[0]
    if tau.dim() == 1:
        tau = tau.unsqueeze(0).expand(batch, -1)
    if tau.dim() != 2 or tau.shape[0] != batch:
        raise InputError(f'tau must be (N,) or (B={batch}, N), got shape {tuple(tau.shape)}')
    basis = legendre_basis(tau.to(blurry.dtype), coefficients.shape[1])  # (B, N, D)
    return blurry + torch.einsum('bnd,bdhw->bnhw', basis, coefficients)
