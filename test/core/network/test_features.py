"""Event double-integral features and the full-resolution input skip."""

from __future__ import annotations

import math

import pytest
import torch

from deblursr_core.errors import ConfigError
from deblursr_core.network.config import ModelConfig
from deblursr_core.network.features import integral_features
from deblursr_core.network.model import DeblurSRNet


def test_without_events_every_latent_frame_is_the_blurry_frame() -> None:
    blurry = torch.rand(2, 1, 5, 7)
    features = integral_features(blurry, torch.zeros(2, 26, 5, 7), (0.2, 0.35))
    assert features.shape == (2, 26, 5, 7)
    torch.testing.assert_close(features, blurry.expand(-1, 26, -1, -1))


def test_latent_frames_follow_the_events_and_average_to_the_blurry_frame() -> None:
    bins, c = 4, 0.3
    voxel = torch.zeros(1, 2 * bins, 1, 1)
    voxel[0, 2 * 1] = 1.0  # one positive event in bin 1: log intensity rises by c there
    blurry = torch.full((1, 1, 1, 1), 0.4)
    latent = integral_features(blurry, voxel, (c,))[0, :, 0, 0]
    gains = torch.tensor([0.0, 0.5, 1.0, 1.0]) * c  # count up to each bin centre
    expected = 0.4 * torch.exp(gains) / torch.exp(gains).mean()
    torch.testing.assert_close(latent, expected)
    assert math.isclose(float(latent.mean()), 0.4, rel_tol=1e-6)


def test_a_model_with_features_and_input_skip_starts_as_the_identity_on_any_size() -> None:
    cfg = ModelConfig.preset('fast', integral_thresholds=(0.2, 0.35))
    assert cfg.input_channels == 1 + 26 + 26
    assert ModelConfig.from_dict(cfg.to_dict()) == cfg
    model = DeblurSRNet(cfg).eval()
    blurry = torch.rand(1, 1, 37, 51)
    voxel = torch.poisson(torch.rand(1, 26, 37, 51))
    with torch.no_grad():
        frames = model(blurry, voxel, torch.linspace(-1, 1, 5))
    torch.testing.assert_close(frames, blurry.expand(-1, 5, -1, -1))


@pytest.mark.parametrize(
    'changes',
    [{}, {'head_grid': 'output', 'input_skip': True}],
    ids=['subpixel head', 'full-resolution input skip'],
)
def test_a_coarse_backbone_still_sees_every_pixel_of_its_input(changes: dict) -> None:
    cfg = ModelConfig.preset('fast', **changes)
    model = DeblurSRNet(cfg).eval()  # BatchNorm statistics need more than one value per channel
    for parameter in model.head.out.parameters():
        torch.nn.init.normal_(parameter, std=0.1)
    blurry = torch.rand(1, 1, 16, 16)
    voxel = torch.zeros(1, 26, 16, 16, requires_grad=True)
    frames = model(blurry, voxel, torch.tensor([0.5]))
    frames[0, 0, 5, 5].backward()
    # The output pixel depends on its own events at full resolution, not only through pooling.
    grad = voxel.grad.abs().sum(1)[0]
    assert grad[5, 5] > grad[4, 4] > 0


def test_bad_feature_settings_are_refused_with_the_reason() -> None:
    with pytest.raises(ConfigError, match='integral_thresholds'):
        ModelConfig.preset('fast', integral_thresholds=(0.0,))
    with pytest.raises(ConfigError, match="input_skip=True needs head_grid='output'"):
        ModelConfig.preset('fast', head_grid='backbone', input_skip=True)
