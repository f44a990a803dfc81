"""Event double-integral features: the EDI latent frame (Pan et al., CVPR 2019) at each time bin.

With contrast threshold c, the events of a pixel say log L(t) = log L(t_ref) + c E(t), E the signed
event count since t_ref; the blurry frame is the exposure mean of L, so

    L_k = B * exp(c E_k) / mean_j exp(c E_j)        (EDI, Eq. 3-5, discretized on the m bins)

with E_k the signed count up to the centre of bin k. Handing these m frames to the network (for one
or a few plausible thresholds) gives it the physics prior in closed form; the network only has to
correct it (threshold mismatch, noise events, saturation) instead of learning exp and cumulative
sums from raw counts. The cost is a few element-wise passes over (m, H, W).
"""

from __future__ import annotations

import torch

__all__ = ['integral_features']

_MAX_LOG_GAIN = 8.0  # |c E| beyond this is noise or a hot pixel, not an intensity ratio of e^8


def integral_features(
    blurry: torch.Tensor, voxel: torch.Tensor, thresholds: tuple[float, ...]
) -> torch.Tensor:
    """(B, 1, H, W) blurry + (B, 2m, H, W) counts [bin0+, bin0-, ...] -> (B, m*len(thresholds), H, W).

    Each group of m channels is the EDI latent frame at the m bin centres for one threshold,
    clipped to [0, 2]; its mean over the bins equals the blurry frame wherever no clipping occurs.
    """
    b, channels, h, w = voxel.shape
    m = channels // 2
    counts = voxel.reshape(b, m, 2, h, w)
    signed = counts[:, :, 0] - counts[:, :, 1]  # (B, m, H, W)
    # Signed count from the exposure start to the centre of each bin (half of the bin itself).
    at_centre = torch.cumsum(signed, 1) - 0.5 * signed
    out = []
    for c in thresholds:
        log_gain = (c * at_centre).clamp(-_MAX_LOG_GAIN, _MAX_LOG_GAIN)
        # Subtracting the per-pixel max keeps exp() in range; the ratio is unchanged.
        gain = torch.exp(log_gain - log_gain.amax(1, keepdim=True))
        latent = blurry * gain / gain.mean(1, keepdim=True)
        out.append(latent.clamp(0.0, 2.0))
    return torch.cat(out, 1)
