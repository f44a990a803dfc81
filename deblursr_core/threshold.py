"""The contrast threshold of a sensor, estimated from one blurry frame and its events."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

__all__ = ['estimate_contrast_threshold']


def estimate_contrast_threshold(
    frame: NDArray[np.float32], window: NDArray, t0_ns: int, t1_ns: int
) -> float:
    """c (log units) that EDI's energy criterion chooses for this exposure (edi.EDI)."""
    from deblursr_core.edi import EDI, EventIntegrals

    h, w = frame.shape
    integrals = EventIntegrals.from_events(window, t0_ns, t1_ns, h, w)
    return EDI()._choose_c(frame.astype(np.float64), integrals)
