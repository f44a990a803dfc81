from __future__ import annotations

import pytest
import torch

from deblursr_core.errors import ConfigError
from deblursr_core.network import DeblurSRNet, ModelConfig


def test_presets_exist_and_round_trip_through_plain_dicts() -> None:
    for name in ('paper', 'base', 'mid', 'fast', 'esl'):
        cfg = ModelConfig.preset(name)
        data = cfg.to_dict()
        assert isinstance(data['unet_widths'], list)
        assert ModelConfig.from_dict(data) == cfg


def test_paper_preset_has_the_papers_sizes_and_about_20m_parameters() -> None:
    cfg = ModelConfig.preset('paper')
    assert (cfg.feature_dim, cfg.n_segments, cfg.kernel_size, cfg.bins) == (256, 10, 3, 13)
    with torch.device('meta'):
        count = DeblurSRNet(cfg).parameter_count
    assert 19_000_000 < count < 21_000_000


def test_unknown_keys_and_bad_values_are_errors() -> None:
    data = ModelConfig().to_dict() | {'dropout': 0.1}
    with pytest.raises(ConfigError, match=r"unknown ModelConfig keys \['dropout'\]"):
        ModelConfig.from_dict(data)
    with pytest.raises(ConfigError, match=r"normalization must be one of .* got 'analytic'"):
        ModelConfig(normalization='analytic')
    with pytest.raises(ConfigError, match='kernel_size must be odd, got 2'):
        ModelConfig(kernel_size=2)
    with pytest.raises(ConfigError, match='n_segments must be a positive integer, got 0'):
        ModelConfig(n_segments=0)
    with pytest.raises(ConfigError, match="unknown preset 'huge'"):
        ModelConfig.preset('huge')


def test_preset_accepts_overrides() -> None:
    cfg = ModelConfig.preset('fast', kernel_size=1, normalization='none')
    assert cfg.kernel_size == 1 and cfg.normalization == 'none' and cfg.backbone_scale == 2
