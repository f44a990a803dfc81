"""The spiking representation (Section 3.3 of the paper): per-pixel piece-wise linear intensity.

For every pixel the network predicts n segment-width logits, n x k^2 slopes and n x k^2
intercepts. Time is normalized to tau in [-1, 1] (T = 2). With keypoints
-1 = t_0 <= ... <= t_n = +1,
the intensity at tau in segment i (t_i <= tau < t_{i+1}; the last segment is closed, so tau = +1
belongs to it) is

    L(tau) = c + sum_taps (m_i,tap * tau + b_i,tap) * N_tap(B)          (Eq. 4 + kernel, Eq. 6)

where N(B) is the k x k neighbourhood of the blurry frame (replicate padding) and c the integral
normalization constant (Eq. 5, with the paper's sign slip corrected):

    c = B - (1/T) sum_i sum_taps [m_i,tap (t_{i+1}^2 - t_i^2) / 2 + b_i,tap (t_{i+1} - t_i)] N_tap

so that (1/T) * integral of L over the exposure equals B at every pixel, whatever is rendered.

Shapes: width logits (B, n, H, W); slopes and intercepts (B, n, K, H, W) with K = k*k;
keypoints (B, n+1, H, W); blurry (B, 1, H, W); tau (B, N) or (N,); output (B, N, H, W).
"""

from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F
from numpy.typing import NDArray

from deblursr_core.errors import InputError
from deblursr_core.events import normalized_time, slice_window, validate_events

__all__ = [
    'NORMALIZATIONS',
    'blurry_neighbourhood',
    'heuristic_keypoints',
    'integral_constant',
    'keypoints_from_logits',
    'render_spikes',
    'render_spikes_reference',
    'segment_coefficients',
    'segment_index',
]

NORMALIZATIONS = ('exact', 'discrete', 'none')
EXPOSURE_LENGTH = 2.0  # T: the exposure is [-1, 1] in normalized time


def keypoints_from_logits(width_logits: torch.Tensor) -> torch.Tensor:
    """Keypoints (B, n+1, H, W) from width logits (B, n, H, W) (Eq. 3).

    The widths are a softmax over the segments scaled to T = 2, so they are positive and sum to
    the exposure; the cumulative sum is pinned to exactly -1 at the start and +1 at the end, and is
    monotone by construction. Equal logits give n equal segments.
    """
    widths = torch.softmax(width_logits, dim=1) * EXPOSURE_LENGTH
    inner = -1.0 + torch.cumsum(widths[:, :-1], dim=1)
    start = torch.full_like(width_logits[:, :1], -1.0)
    end = torch.full_like(width_logits[:, :1], 1.0)
    # Float cumsum can drift by an ulp past +1; clamping keeps the sequence monotone and spanning.
    return torch.cat([start, inner.clamp(-1.0, 1.0), end], dim=1)


def blurry_neighbourhood(blurry: torch.Tensor, kernel_size: int) -> torch.Tensor:
    """The k x k neighbourhood of every pixel, (B, 1, H, W) -> (B, k*k, H, W), replicate padding.

    Tap order is row-major; the centre tap is index k*k // 2.
    """
    if kernel_size % 2 != 1:
        raise InputError(f'kernel_size must be odd, got {kernel_size}')
    if kernel_size == 1:
        return blurry
    b, _, h, w = blurry.shape
    r = kernel_size // 2
    padded = F.pad(blurry, (r, r, r, r), mode='replicate')
    return F.unfold(padded, kernel_size).view(b, kernel_size * kernel_size, h, w)


def segment_coefficients(
    slopes: torch.Tensor, intercepts: torch.Tensor, neighbourhood: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """Contract the kernel taps with the neighbourhood once per segment: (B, n, H, W) each.

    L(tau) in segment i is then slope_i * tau + intercept_i + c, so rendering N timestamps costs
    O(N) per pixel instead of O(N k^2).
    """
    if torch.is_grad_enabled() and (slopes.requires_grad or intercepts.requires_grad):
        # Training: one product and one sum over the taps. The tap-by-tap loop below would make
        # autograd give each of its 2k^2 selections a zero-filled gradient as large as the whole
        # (B, n, K, H, W) input, then add them up: that zero-filling and adding was a third of a
        # `base` training step (docs/PERFORMANCE.md, "Training on the CPU").
        taps = neighbourhood.unsqueeze(1)  # (B, 1, K, H, W)
        return (slopes * taps).sum(2), (intercepts * taps).sum(2)
    slope = slopes[:, :, 0] * neighbourhood[:, 0:1]
    intercept = intercepts[:, :, 0] * neighbourhood[:, 0:1]
    for tap in range(1, slopes.shape[2]):  # accumulate tap by tap: no (B, n, K, H, W) temporary
        slope = slope.addcmul(slopes[:, :, tap], neighbourhood[:, tap : tap + 1])
        intercept = intercept.addcmul(intercepts[:, :, tap], neighbourhood[:, tap : tap + 1])
    return slope, intercept


def integral_constant(
    keypoints: torch.Tensor,
    slope: torch.Tensor,
    intercept: torch.Tensor,
    blurry: torch.Tensor,
) -> torch.Tensor:
    """The exact normalization constant c (B, 1, H, W) from contracted coefficients (Eq. 5).

    ``slope``/``intercept`` are the (B, n, H, W) outputs of ``segment_coefficients``.
    """
    start, end = keypoints[:, :-1], keypoints[:, 1:]
    integral = slope * (end * end - start * start) * 0.5 + intercept * (end - start)
    return blurry - integral.sum(1, keepdim=True) / EXPOSURE_LENGTH


def _tau_batch(tau: torch.Tensor, batch: int) -> torch.Tensor:
    if tau.dim() == 1:
        tau = tau.unsqueeze(0).expand(batch, -1)
    if tau.dim() != 2 or tau.shape[0] != batch:
        raise InputError(f'tau must be (N,) or (B={batch}, N), got shape {tuple(tau.shape)}')
    return tau


def segment_index(keypoints: torch.Tensor, tau: torch.Tensor) -> torch.Tensor:
    """Index (B, N, H, W) of the segment holding each timestamp: the number of interior keypoints
    <= tau. Segments are half-open [t_i, t_{i+1}) except the last, which is closed: tau = +1 falls
    in segment n-1 (the authors' t < end test left it in none)."""
    tau = _tau_batch(tau, keypoints.shape[0])
    t = tau[:, :, None, None].to(keypoints.dtype)  # (B, N, 1, 1)
    n_interior = keypoints.shape[1] - 2
    b, _, h, w = keypoints.shape
    if n_interior == 0:
        return torch.zeros((b, t.shape[1], h, w), dtype=torch.long, device=keypoints.device)
    # A loop over the n-1 interior keypoints, never over tau; each step is one vectorized compare
    # over (N, H*W) with the pixels innermost. Counting in uint8 (n <= 255 segments) and widening
    # once costs a fraction of int64 counting's memory traffic.
    index = (t >= keypoints[:, 1:2]).to(torch.uint8 if n_interior < 255 else torch.long)
    for i in range(2, n_interior + 1):
        index += t >= keypoints[:, i : i + 1]
    return index.long()


def render_spikes(
    keypoints: torch.Tensor,
    slopes: torch.Tensor,
    intercepts: torch.Tensor,
    blurry: torch.Tensor,
    tau: torch.Tensor,
    normalization: str = 'exact',
    keypoint_softness: float = 0.0,
) -> torch.Tensor:
    """Render L(tau) (B, N, H, W) for any batch of timestamps in the closed interval [-1, 1].

    One batched, differentiable pass: the kernel taps are contracted once per segment, then each
    (timestamp, pixel) gathers only its active segment. ``normalization``: 'exact' (the analytic
    integral, independent of the rendered timestamps), 'discrete' (the authors' variant: c makes
    the mean over the N rendered timestamps equal B) or 'none' (c = 0, the ablation).

    ``keypoint_softness`` > 0 (training): the frames stay exactly the hard rendering, but the
    keypoints also receive the gradient of a soft segment assignment of that width (a
    straight-through estimator, see ``_soft_keypoint_gradient``); otherwise they learn only
    through c, since moving a keypoint changes the hard frames discontinuously.

    Frame-major throughout: the per-segment coefficients are (B, n, H, W) planes and the video is
    gathered along the segment axis straight into (B, N, H, W), the layout callers return, so no
    transposing copy follows (measured faster than a pixel-last gather plus that copy).
    """
    if normalization not in NORMALIZATIONS:
        raise InputError(f'normalization must be one of {NORMALIZATIONS}, got {normalization!r}')
    kernel_size = round(slopes.shape[2] ** 0.5)
    neighbourhood = blurry_neighbourhood(blurry, kernel_size)
    slope, intercept = segment_coefficients(slopes, intercepts, neighbourhood)
    if normalization == 'exact':  # c is per pixel: fold it into every segment's intercept
        intercept = intercept + integral_constant(keypoints, slope, intercept, blurry)
    keypoints = keypoints.contiguous()
    slope = slope.contiguous()  # plane-major: each gather reads n planes, not strided pixels
    intercept = intercept.contiguous()
    tau = _tau_batch(tau.to(blurry.dtype), blurry.shape[0])
    t = tau[:, :, None, None]  # (B, N, 1, 1)
    index = segment_index(keypoints, tau)  # (B, N, H, W)
    video = torch.gather(intercept, 1, index)
    video = video.addcmul(torch.gather(slope, 1, index), t)
    if keypoint_softness > 0 and keypoints.requires_grad and torch.is_grad_enabled():
        soft = _soft_keypoint_gradient(
            keypoints, slope.detach(), intercept.detach(), t, keypoint_softness
        )
        video = video + (soft - soft.detach())  # the value is the hard video; the gradient not
    if normalization == 'discrete':
        video = video + (blurry - video.mean(1, keepdim=True))
    return video


def _soft_keypoint_gradient(
    keypoints: torch.Tensor,
    slope: torch.Tensor,
    intercept: torch.Tensor,
    t: torch.Tensor,
    softness: float,
) -> torch.Tensor:
    """The video under a soft segment assignment, (B, N, H, W), differentiable in the keypoints.

    Segment i holds sigmoid((tau - t_i) / s) - sigmoid((tau - t_{i+1}) / s) of each timestamp
    (with the fixed ends as hard steps), so the weights sum to 1; telescoping the sum gives
    V_0 + sum_j sigmoid((tau - t_j) / s) (V_j - V_{j-1}) over the interior keypoints, where
    V_i = slope_i * tau + intercept_i. As s -> 0 it is the hard rendering. ``t``: (B, N, 1, 1).
    """
    video = torch.addcmul(intercept[:, :1], slope[:, :1], t)
    # unbind, not slicing: autograd gathers the pieces' gradients in one stack instead of
    # zero-filling a whole-tensor gradient for every slice
    d_slopes = (slope[:, 1:] - slope[:, :-1]).unsqueeze(2).unbind(1)
    d_intercepts = (intercept[:, 1:] - intercept[:, :-1]).unsqueeze(2).unbind(1)
    interior = keypoints[:, 1:-1].unsqueeze(2).unbind(1)
    for knot, d_slope, d_intercept in zip(interior, d_slopes, d_intercepts, strict=True):
        step = torch.sigmoid((t - knot) / softness)
        video = video + step * torch.addcmul(d_intercept, d_slope, t)
    return video


def render_spikes_reference(
    keypoints: torch.Tensor,
    slopes: torch.Tensor,
    intercepts: torch.Tensor,
    blurry: torch.Tensor,
    tau: torch.Tensor,
    normalization: str = 'exact',
) -> torch.Tensor:
    """Plain reference renderer: a loop over timestamps, segments and taps, written straight from
    the equations. Slow; the tests check ``render_spikes`` against it."""
    kernel_size = round(slopes.shape[2] ** 0.5)
    neighbourhood = blurry_neighbourhood(blurry, kernel_size)  # (B, K, H, W)
    tau = _tau_batch(tau.to(blurry.dtype), blurry.shape[0])
    n = slopes.shape[1]
    constant = torch.zeros_like(blurry[:, 0])
    if normalization == 'exact':
        integral = torch.zeros_like(constant)
        for i in range(n):
            t_i, t_next = keypoints[:, i], keypoints[:, i + 1]
            for tap in range(slopes.shape[2]):
                m, b = slopes[:, i, tap], intercepts[:, i, tap]
                area = m * (t_next**2 - t_i**2) / 2 + b * (t_next - t_i)
                integral = integral + area * neighbourhood[:, tap]
        constant = blurry[:, 0] - integral / EXPOSURE_LENGTH
    frames = []
    for j in range(tau.shape[1]):
        t = tau[:, j, None, None]
        frame = torch.zeros_like(constant)
        for i in range(n):
            inside = (keypoints[:, i] <= t) & (
                (t <= keypoints[:, i + 1]) if i == n - 1 else (t < keypoints[:, i + 1])
            )
            for tap in range(slopes.shape[2]):
                value = (slopes[:, i, tap] * t + intercepts[:, i, tap]) * neighbourhood[:, tap]
                frame = frame + torch.where(inside, value, torch.zeros_like(value))
        frames.append(frame + constant)
    video = torch.stack(frames, 1)
    if normalization == 'discrete':
        video = video + (blurry - video.mean(1, keepdim=True))
    return video


def heuristic_keypoints(
    events: NDArray, t0_ns: int, t1_ns: int, height: int, width: int, n_segments: int
) -> NDArray[np.float32]:
    """E-CIR-style keypoints from event times (the ablation without automatic keypoints).

    n+1 uniform pivots over [-1, 1]; each interior pivot moves, per pixel, to the event time
    nearest to it within its window (half-way to the neighbouring pivots), or stays where the
    window holds no event. The end pivots stay at exactly -1 and +1 so that the keypoints span the
    exposure. Windows are disjoint and ordered, so the keypoints are monotone. Returns
    (n+1, H, W) float32.
    """
    if t1_ns <= t0_ns:
        raise InputError(f'exposure end t1={t1_ns} ns must be after its start t0={t0_ns} ns')
    if n_segments < 1:
        raise InputError(f'n_segments must be >= 1, got {n_segments}')
    pivots = np.linspace(-1.0, 1.0, n_segments + 1)
    keypoints = np.broadcast_to(pivots[:, None, None], (n_segments + 1, height, width)).copy()
    window = slice_window(events, t0_ns, t1_ns)
    validate_events(window, height, width)
    if window.size == 0 or n_segments == 1:
        return keypoints.astype(np.float32)
    tau = normalized_time(window['t'], t0_ns, t1_ns)
    nearest = np.rint((tau + 1.0) * n_segments / 2.0).astype(np.int64)
    interior = (nearest > 0) & (nearest < n_segments)
    tau, nearest = tau[interior], nearest[interior]
    pixel = window['y'][interior].astype(np.int64) * width + window['x'][interior]
    distance = np.abs(tau - pivots[nearest])
    key = nearest * (height * width) + pixel
    order = np.lexsort((distance, key))  # by key, then by distance
    key_sorted = key[order]
    first = np.ones(key_sorted.size, dtype=bool)
    first[1:] = key_sorted[1:] != key_sorted[:-1]
    keypoints.reshape(-1)[key_sorted[first]] = tau[order][first]
    return keypoints.astype(np.float32)
