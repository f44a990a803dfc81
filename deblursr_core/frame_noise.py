"""The blurry frame's read noise, kept out of the rendered frames.

Integral normalization (the paper's IN, ``spiking.integral_constant``) makes the exposure mean of
every pixel's rendered signal equal the blurry frame, and the polynomial head does the same by
construction. So the frame's read noise is in every rendered frame, and no network can take it
out: measured on the test split with a `base` checkpoint, normalizing to the noise-free
exposure mean instead would lift it from 31.83 to 32.70 dB (docs/RESULTS.md, "The blurry frame's
read noise").

``denoise_frame`` gives the normalization a better target: the frame after an edge-preserving
(bilateral) filter set by the frame's noise level. The network still sees the frame as recorded.
The filter's settings were chosen on the training split (never the test split): a 5-pixel
window, a range sigma of 3 noise sigmas and a spatial sigma of 1 pixel.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from deblursr_core.errors import InputError

__all__ = ['BILATERAL_DIAMETER', 'RANGE_SIGMAS', 'SPATIAL_SIGMA_PX', 'check_frame_noise',
           'denoise_frame']  # fmt: skip

BILATERAL_DIAMETER = 5  # pixels
RANGE_SIGMAS = 3.0  # the filter's range sigma, in units of the frame's noise sigma
SPATIAL_SIGMA_PX = 1.0


def check_frame_noise(noise: object) -> float:
    """A read-noise std in [0, 1) (frame units; 0 = off), or an InputError naming the value."""
    if isinstance(noise, bool) or not isinstance(noise, (int, float)):
        raise InputError(f'frame_noise must be a number in [0, 1), got {noise!r}')
    if not (math.isfinite(noise) and 0.0 <= noise < 1.0):
        raise InputError(
            f'frame_noise must be the blurry frame read-noise std in [0, 1) (frame units, '
            f'0 = off), got {noise!r}'
        )
    return float(noise)


def denoise_frame(frame: NDArray[np.float32], noise: float) -> NDArray[np.float32]:
    """``frame`` (H, W) float32 in [0, 1] after a bilateral filter for read noise of std
    ``noise`` (frame units); ``noise`` = 0 returns ``frame`` itself."""
    noise = check_frame_noise(noise)
    if noise == 0.0:
        return frame
    import cv2  # opencv-python-headless: a requirement; imported only when used

    out = cv2.bilateralFilter(
        np.ascontiguousarray(frame, dtype=np.float32),
        BILATERAL_DIAMETER,
        RANGE_SIGMAS * noise,
        SPATIAL_SIGMA_PX,
    )
    return np.clip(out, 0.0, 1.0, out=out)
