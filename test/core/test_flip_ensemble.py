"""The flip self-ensemble (``Deblurrer(ensemble='flips')``, ``deblursr evaluate --model-flips``)
against a slow reference that mirrors the events and the frame and deblurs each mirror image: the
reference is exactly flip-equivariant (every flip of the input and of the output is undone the
right way) and not just the plain output, and the library's ensemble, which mirrors the event
tensor instead, gives the same frames."""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from numpy.typing import NDArray

from deblursr_core.deblurrer import Deblurrer
from deblursr_core.events import EVENT_DTYPE
from deblursr_core.network import DeblurSRNet, ModelConfig


def flipped_mean(deblurrer: Deblurrer, sample: dict[str, Any]) -> NDArray[np.float32]:
    """The reference: the mean over the four mirror images of the input, each deblurred with its
    events mirrored and its output mirrored back."""
    blurry = sample['blurry'].astype(np.float32) / 255.0
    exposure = tuple(int(v) for v in sample['exposure_ns'])
    events, ts = sample['events'], sample['gt_t_ns'].astype(np.int64)
    height, width = blurry.shape
    total = None
    for flip_y in (False, True):
        for flip_x in (False, True):
            ev, frame = events.copy(), blurry
            if flip_x:
                ev['x'] = width - 1 - ev['x']
                frame = frame[:, ::-1]
            if flip_y:
                ev['y'] = height - 1 - ev['y']
                frame = frame[::-1]
            out = deblurrer.deblur(np.ascontiguousarray(frame), ev, exposure, ts)
            if flip_x:
                out = out[:, :, ::-1]
            if flip_y:
                out = out[:, ::-1]
            total = out if total is None else total + out
    return total / 4.0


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
    mean = flipped_mean(deblurrer, sample)
    assert mean.shape == (5, 24, 32)
    for axis, flip in (('x', lambda v: v[:, :, ::-1]), ('y', lambda v: v[:, ::-1])):
        np.testing.assert_allclose(
            flipped_mean(deblurrer, _flipped(sample, axis)), flip(mean), atol=1e-5
        )
    blurry = sample['blurry'].astype(np.float32) / 255.0
    exposure = tuple(int(v) for v in sample['exposure_ns'])
    plain = deblurrer.deblur(blurry, sample['events'], exposure, sample['gt_t_ns'])
    assert np.abs(plain - mean).max() > 1e-3


def test_the_library_s_flip_ensemble_equals_the_reference_which_mirrors_the_events() -> None:
    # Deblurrer(ensemble='flips') mirrors the event tensor; the reference mirrors the events and
    # the frame and deblurs each: the same frames, on both renderers.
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
        expected = flipped_mean(plain, sample)
        got = flips.deblur(blurry, sample['events'], exposure, sample['gt_t_ns'])
        np.testing.assert_allclose(got, expected, atol=2e-6)
        assert (
            np.abs(got - plain.deblur(blurry, sample['events'], exposure, sample['gt_t_ns'])).max()
            > 1e-3
        )
