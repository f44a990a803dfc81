"""The network of a config: DeblurSRNet (the spiking model and the polynomial head) or ESLNet
(the eSL-Net baseline), both with the same predict / render / forward call."""

from __future__ import annotations

from deblursr_core.network.config import ModelConfig
from deblursr_core.network.esl import ESLNet
from deblursr_core.network.model import DeblurSRNet

__all__ = ['Network', 'build_network']

Network = DeblurSRNet | ESLNet


def build_network(cfg: ModelConfig) -> Network:
    """A fresh network for ``cfg``: ESLNet for representation='esl', else DeblurSRNet."""
    return ESLNet(cfg) if cfg.representation == 'esl' else DeblurSRNet(cfg)
