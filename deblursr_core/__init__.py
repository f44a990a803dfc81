"""deblursr_core: event-based motion deblurring under the spiking representation (DeblurSR).

    from deblursr_core import Deblurrer, EDI, EVENT_DTYPE

Events and errors (numpy only) import eagerly; the names that need torch load on first use, so
that numpy-only users (the ROS decoders, the window buffer) do not pay for importing torch.
"""

from __future__ import annotations

import importlib
from typing import Any

from deblursr_core import openmp  # noqa: F401 - first, before anything loads torch (openmp.py)
from deblursr_core.allocator import tune_allocator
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

_LAZY = {
    'Deblurrer': 'deblursr_core.deblurrer',
    'EDI': 'deblursr_core.edi',
    'DeblurSRNet': 'deblursr_core.network',
    'ModelConfig': 'deblursr_core.network',
    'load_checkpoint': 'deblursr_core.checkpoint',
    'save_checkpoint': 'deblursr_core.checkpoint',
    'frame_metrics': 'deblursr_core.metrics',
    'paper_mse': 'deblursr_core.metrics',
    'psnr': 'deblursr_core.metrics',
    'ssim': 'deblursr_core.metrics',
    'voxelize_events': 'deblursr_core.voxel',
    'voxelize_events_torch': 'deblursr_core.voxel',
}

__all__ = [
    'EVENT_DTYPE',
    'CheckpointError',
    'ConfigError',
    'DeblurSRError',
    'EventError',
    'InputError',
    'ModelNotAvailableError',
    'empty_events',
    'make_events',
    'normalized_time',
    'slice_window',
    'tune_allocator',
    'validate_events',
    *sorted(_LAZY),
]


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        value = getattr(importlib.import_module(_LAZY[name]), name)
        globals()[name] = value
        return value
    raise AttributeError(f'module {__name__!r} has no attribute {name!r}')


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_LAZY))
