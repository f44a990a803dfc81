"""The DeblurSR network: config, backbone, head and the assembled model; the eSL-Net baseline."""

from __future__ import annotations

from deblursr_core.network.build import build_network
from deblursr_core.network.config import PRESETS, ModelConfig
from deblursr_core.network.esl import ESLNet
from deblursr_core.network.model import PRECISIONS, DeblurSRNet, Representation, coordinate_grid

__all__ = [
    'PRECISIONS',
    'PRESETS',
    'DeblurSRNet',
    'ESLNet',
    'ModelConfig',
    'Representation',
    'build_network',
    'coordinate_grid',
]
