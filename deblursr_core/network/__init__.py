"""The DeblurSR network: config, backbone, head and the assembled model."""

from __future__ import annotations

from deblursr_core.network.config import PRESETS, ModelConfig
from deblursr_core.network.model import PRECISIONS, DeblurSRNet, Representation, coordinate_grid

__all__ = [
    'PRECISIONS',
    'PRESETS',
    'DeblurSRNet',
    'ModelConfig',
    'Representation',
    'coordinate_grid',
]
