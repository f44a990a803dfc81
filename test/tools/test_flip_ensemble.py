"""tools/flip_ensemble.py: the four-flip average is exactly flip-equivariant (so every flip of the input
and of the output is undone the right way), and it is not just the plain output."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import torch

from deblursr_core.deblurrer import Deblurrer
from deblursr_core.events import EVENT_DTYPE
from deblursr_core.network import DeblurSRNet, ModelConfig

TOOL = Path(__file__).resolve().parents[2] / 'tools' / 'flip_ensemble.py'


def _tool():
    spec = importlib.util.spec_from_file_location('flip_ensemble', TOOL)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _sample(rng: np.random.Generator, height: int = 24, width: int = 32) -> dict:
    n = 3000
    events = np.zeros(n, EVENT_DTYPE)
    events['t'] = np.sort(rng.integers(1_000_000, 41_000_000, n))
    events['x'] = rng.integers(0, width, n)
    events['y'] = rng.integers(0, height, n)
    events['p'] = rng.choice([-1, 1], n)
    return {
        'blurry': rng.integers(0, 256, (height, width)).astype(np.uint8),
        'events': events,
        'exposure_ns': np.array([1_000_000, 41_000_000]),
        'gt_t_ns': np.linspace(1_000_000, 41_000_000, 5).astype(np.int64),
    }


def _flipped(sample: dict, axis: str) -> dict:
    out = dict(sample)
    height, width = sample['blurry'].shape
    events = sample['events'].copy()
    if axis == 'x':
        events['x'] = width - 1 - events['x']
        out['blurry'] = np.ascontiguousarray(sample['blurry'][:, ::-1])
    else:
        events['y'] = height - 1 - events['y']
        out['blurry'] = np.ascontiguousarray(sample['blurry'][::-1])
    out['events'] = events
    return out


def test_the_flip_average_is_flip_equivariant_and_differs_from_one_pass() -> None:
    tool = _tool()
    torch.manual_seed(0)
    cfg = ModelConfig.preset('fast').replace(
        unet_widths=(8, 16), feature_dim=16, decoder_out=8, n_segments=3, unet_norm='none'
    )
    net = DeblurSRNet(cfg).eval()
    with (
        torch.no_grad()
    ):  # an untrained net returns the blurry frame: give it a flip-dependent output
        for param in net.parameters():
            param.add_(0.2 * torch.randn_like(param))
    deblurrer = Deblurrer(net, cfg)
    sample = _sample(np.random.default_rng(0))
    mean = tool.flipped_mean(deblurrer, sample)
    assert mean.shape == (5, 24, 32)
    for axis, flip in (('x', lambda v: v[:, :, ::-1]), ('y', lambda v: v[:, ::-1])):
        np.testing.assert_allclose(
            tool.flipped_mean(deblurrer, _flipped(sample, axis)), flip(mean), atol=1e-5
        )
    blurry = sample['blurry'].astype(np.float32) / 255.0
    exposure = tuple(int(v) for v in sample['exposure_ns'])
    plain = deblurrer.deblur(blurry, sample['events'], exposure, sample['gt_t_ns'])
    assert np.abs(plain - mean).max() > 1e-3


def test_the_library_s_flip_ensemble_equals_the_tool_s_which_mirrors_the_events() -> None:
    # Deblurrer(ensemble='flips') mirrors the event tensor; the tool mirrors the events and the
    # frame and deblurs each: the same frames, on both renderers.
    rng = np.random.default_rng(3)
    sample = _sample(rng)
    torch.manual_seed(0)
    cfg = ModelConfig(feature_dim=16, unet_widths=(8, 16), decoder_out=8, head_depth=1)
    net = DeblurSRNet(cfg)
    with torch.no_grad():
        net.head.out.weight.normal_(0.0, 0.05)
    plain = Deblurrer.from_model(net, cfg)
    flips = Deblurrer.from_model(net, cfg, ensemble='flips')
    blurry = sample['blurry'].astype(np.float32) / 255.0
    exposure = tuple(int(v) for v in sample['exposure_ns'])
    for fused in (True, False):
        plain.fused_render = flips.fused_render = fused
        expected = _tool().flipped_mean(plain, sample)
        got = flips.deblur(blurry, sample['events'], exposure, sample['gt_t_ns'])
        np.testing.assert_allclose(got, expected, atol=2e-6)
        assert (
            np.abs(got - plain.deblur(blurry, sample['events'], exposure, sample['gt_t_ns'])).max()
            > 1e-3
        )
