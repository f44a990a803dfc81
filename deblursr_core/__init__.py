"""deblursr_core: event-based motion deblurring under the spiking representation (DeblurSR)."""

from __future__ import annotations

from deblursr_core.checkpoint import load_checkpoint, save_checkpoint
from deblursr_core.deblurrer import Deblurrer
from deblursr_core.edi import EDI
from deblursr_core.errors import (
    CheckpointError,
    ConfigError,
    DeblurSRError,
    EventError,
    InputError,
    ModelNotAvailableError,
)
from deblursr_core.events import (
    EVENT_DTYPE,
    empty_events,
    make_events,
    normalized_time,
    slice_window,
    validate_events,
)
from deblursr_core.network import DeblurSRNet, ModelConfig
from deblursr_core.voxel import voxelize_events

__all__ = [
    'EDI',
    'EVENT_DTYPE',
    'CheckpointError',
    'ConfigError',
    'DeblurSRError',
    'DeblurSRNet',
    'Deblurrer',
    'EventError',
    'InputError',
    'ModelConfig',
    'ModelNotAvailableError',
    'empty_events',
    'load_checkpoint',
    'make_events',
    'normalized_time',
    'save_checkpoint',
    'slice_window',
    'validate_events',
    'voxelize_events',
]
