"""ESIM-style event simulation: the simulator, its parameters and the threshold calibration."""

from __future__ import annotations

from deblursr_core.sim.calibrate import estimate_contrast_threshold, read_aedat4_frames_events
from deblursr_core.sim.config import DEFAULT_CONTRAST_THRESHOLD, SimConfig
from deblursr_core.sim.esim import EventSimulator, simulate_events

__all__ = [
    'DEFAULT_CONTRAST_THRESHOLD',
    'EventSimulator',
    'SimConfig',
    'estimate_contrast_threshold',
    'read_aedat4_frames_events',
    'simulate_events',
]
