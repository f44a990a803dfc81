"""PSNR, SSIM and the paper's "MSE" column, per frame, on the paper's uint8 protocol.

The protocol (the authors' evaluation code): frames in [0, 1] are clipped and converted to uint8 by x * 255
truncated; PSNR and SSIM use data range 255 and SSIM scikit-image's defaults (7 x 7 uniform window,
K1 = 0.01, K2 = 0.03, sample covariance, the window-radius border excluded from the mean); "MSE"
is the normalized RMSE ||gt - pred|| / ||gt||. Our own implementation; the tests check it
against scikit-image.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.ndimage import uniform_filter

from deblursr_core.errors import InputError

__all__ = ['frame_metrics', 'paper_mse', 'psnr', 'ssim', 'to_uint8']

DATA_RANGE = 255.0
SSIM_WINDOW = 7


def to_uint8(frame: ArrayLike) -> NDArray[np.uint8]:
    """[0, 1] floats -> uint8 by x * 255 truncated (the authors' protocol); uint8 passes."""
    array = np.asarray(frame)
    if array.dtype == np.uint8:
        return array
    if not np.all(np.isfinite(array)):
        raise InputError('frame holds NaN/inf values: metrics need finite frames')
    return (np.clip(array.astype(np.float64), 0.0, 1.0) * 255.0).astype(np.uint8)


def _pair(gt: ArrayLike, pred: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    a, b = to_uint8(gt), to_uint8(pred)
    if a.shape != b.shape or a.ndim != 2:
        raise InputError(
            f'gt and pred must be two (H, W) frames of one shape, got {a.shape} and {b.shape}'
        )
    return a.astype(np.float64), b.astype(np.float64)


def psnr(gt: ArrayLike, pred: ArrayLike) -> float:
    """PSNR in dB of one frame (inf when identical)."""
    a, b = _pair(gt, pred)
    mse = float(np.mean((a - b) ** 2))
    return float('inf') if mse == 0 else 10.0 * np.log10(DATA_RANGE**2 / mse)


def ssim(gt: ArrayLike, pred: ArrayLike) -> float:
    """Mean SSIM of one frame (Wang et al. 2004 with scikit-image's defaults)."""
    a, b = _pair(gt, pred)
    if min(a.shape) < SSIM_WINDOW:
        raise InputError(
            f'SSIM needs frames of at least {SSIM_WINDOW} x {SSIM_WINDOW}, got {a.shape}'
        )
    n = SSIM_WINDOW * SSIM_WINDOW
    cov_norm = n / (n - 1.0)  # sample covariance
    mean_a = uniform_filter(a, SSIM_WINDOW)
    mean_b = uniform_filter(b, SSIM_WINDOW)
    var_a = cov_norm * (uniform_filter(a * a, SSIM_WINDOW) - mean_a * mean_a)
    var_b = cov_norm * (uniform_filter(b * b, SSIM_WINDOW) - mean_b * mean_b)
    cov = cov_norm * (uniform_filter(a * b, SSIM_WINDOW) - mean_a * mean_b)
    c1, c2 = (0.01 * DATA_RANGE) ** 2, (0.03 * DATA_RANGE) ** 2
    numerator = (2 * mean_a * mean_b + c1) * (2 * cov + c2)
    denominator = (mean_a**2 + mean_b**2 + c1) * (var_a + var_b + c2)
    pad = (SSIM_WINDOW - 1) // 2
    return float((numerator / denominator)[pad:-pad, pad:-pad].mean())


def paper_mse(gt: ArrayLike, pred: ArrayLike) -> float:
    """The tables' "MSE": normalized RMSE ||gt - pred|| / ||gt|| (inf for an all-black gt)."""
    a, b = _pair(gt, pred)
    norm = float(np.sqrt(np.sum(a * a)))
    return float(np.sqrt(np.sum((a - b) ** 2))) / norm if norm > 0 else float('inf')


def frame_metrics(gt_stack: ArrayLike, pred_stack: ArrayLike) -> dict[str, NDArray[np.float64]]:
    """Per-frame 'psnr', 'ssim' and 'mse' arrays (N,) for two (N, H, W) stacks."""
    gt_stack, pred_stack = np.asarray(gt_stack), np.asarray(pred_stack)
    if gt_stack.shape != pred_stack.shape or gt_stack.ndim != 3:
        raise InputError(
            f'gt and pred stacks must be (N, H, W) of one shape, got {gt_stack.shape} and '
            f'{pred_stack.shape}'
        )
    pairs = list(zip(gt_stack, pred_stack, strict=True))
    return {
        'psnr': np.array([psnr(g, p) for g, p in pairs]),
        'ssim': np.array([ssim(g, p) for g, p in pairs]),
        'mse': np.array([paper_mse(g, p) for g, p in pairs]),
    }
