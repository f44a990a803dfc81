"""The normalization target: the blurry frame after a bilateral filter for its read noise."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from deblursr_core import EVENT_DTYPE, Deblurrer, frame_noise
from deblursr_core.errors import InputError
from deblursr_core.frame_noise import (
    _quantile,
    check_frame_noise,
    denoise_frame,
    estimate_frame_noise,
)
from deblursr_core.network import DeblurSRNet, ModelConfig

TINY = ModelConfig(feature_dim=16, unet_widths=(8, 16), decoder_out=8, head_depth=1)


def _step_edge(noise: float, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    clean = np.full((40, 48), 0.3, np.float32)
    clean[:, 24:] = 0.7
    rng = np.random.default_rng(seed)
    return clean, (clean + rng.normal(0.0, noise, clean.shape)).astype(np.float32)


def test_the_filter_takes_out_most_of_the_read_noise_and_keeps_a_hard_edge() -> None:
    clean, noisy = _step_edge(0.01)
    out = denoise_frame(noisy, 0.01)
    assert out.dtype == np.float32 and out.shape == noisy.shape
    before = np.sqrt(np.mean((noisy - clean) ** 2))
    after = np.sqrt(np.mean((out - clean) ** 2))
    assert after < 0.5 * before  # the noise's std more than halved...
    assert np.abs(out[:, 22] - 0.3).max() < 0.05 and np.abs(out[:, 25] - 0.7).max() < 0.05
    assert denoise_frame(noisy, 0.0) is noisy  # ...and 0 is off


@pytest.mark.parametrize('noise', [-0.01, 1.5, float('nan'), '0.01', True])
def test_a_bad_noise_level_is_named(noise) -> None:
    with pytest.raises(InputError, match='frame_noise'):
        denoise_frame(np.zeros((4, 4), np.float32), noise)
    with pytest.raises(InputError, match='frame_noise'):
        Deblurrer.from_model(DeblurSRNet(TINY), TINY, frame_noise=noise)


@pytest.mark.parametrize('fused', [True, False])
def test_the_sharp_frames_exposure_mean_is_the_denoised_frame(fused) -> None:
    # Exact IN: the mean over the exposure of each pixel's signal is the normalization target.
    # With frame_noise it is the filtered frame, not the noisy one; the network input is unchanged.
    torch.manual_seed(0)
    net = DeblurSRNet(TINY)
    with torch.no_grad():
        net.head.out.weight.normal_(0.0, 0.02)
    _, noisy = _step_edge(0.02, seed=1)
    events = np.zeros(0, EVENT_DTYPE)
    ts = np.linspace(0, 1_000_000, 401).astype(np.int64)  # a dense grid: the mean ~ the integral
    means = {}
    for noise in (0.0, 0.02):
        d = Deblurrer.from_model(net, TINY, frame_noise=noise)
        d.fused_render = fused
        means[noise] = d.deblur(noisy, events, (0, 1_000_000), ts).mean(0)
    np.testing.assert_allclose(means[0.0], noisy, atol=5e-3)
    np.testing.assert_allclose(means[0.02], denoise_frame(noisy, 0.02), atol=5e-3)
    assert np.abs(means[0.02] - noisy).mean() > 0.01


def test_a_checkpoint_s_recorded_noise_is_the_default_and_an_argument_overrides_it(tmp_path):
    from deblursr_core.checkpoint import save_checkpoint

    path = save_checkpoint(tmp_path / 'm.pt', DeblurSRNet(TINY), TINY, frame_noise=0.01)
    assert Deblurrer.load(path).frame_noise == 0.01
    assert Deblurrer.load(path, frame_noise=0.0).frame_noise == 0.0
    bare = save_checkpoint(tmp_path / 'bare.pt', DeblurSRNet(TINY), TINY)
    assert Deblurrer.load(bare).frame_noise == 0.0  # older checkpoints: the paper's target


@pytest.mark.parametrize('noise', [0.003, 0.01, 0.02, 0.03])
def test_the_read_noise_is_estimated_from_the_frame_alone(noise) -> None:
    """Immerkaer's estimator on an 8-bit frame with edges and shading: within 20 %."""
    rng = np.random.default_rng(1)
    yy, xx = np.mgrid[0:96, 0:128].astype(np.float32)
    clean = 0.3 + 0.3 * (xx / 128) + 0.2 * ((yy // 24 + xx // 32) % 2)  # ramps and edges
    noisy = np.clip(np.rint((clean + rng.normal(0, noise, clean.shape)) * 255), 0, 255) / 255
    estimate = estimate_frame_noise(noisy.astype(np.float32))
    assert estimate == pytest.approx(noise, rel=0.2)


def test_auto_filters_with_the_estimated_noise() -> None:
    clean, noisy = _step_edge(0.02)
    assert check_frame_noise('auto') == 'auto'
    auto = denoise_frame(noisy, 'auto')
    fixed = denoise_frame(noisy, estimate_frame_noise(noisy))
    np.testing.assert_array_equal(auto, fixed)
    assert np.sqrt(np.mean((auto - clean) ** 2)) < 0.6 * 0.02
    with pytest.raises(InputError, match="'auto' or a number"):
        check_frame_noise('automatic')


def test_the_edge_quantile_is_numpys_linear_quantile() -> None:
    rng = np.random.default_rng(1)
    for i in range(100):
        values = np.abs(rng.standard_normal(int(rng.integers(1, 3000)))).astype(np.float32)
        if i % 2:
            values = np.round(values * 20) / 20  # ties, as 8-bit frames give
        for q in (0.0, 0.1, 0.5, 0.9, 1.0):
            # the same order statistics; the interpolation within float32 rounding of numpy's
            assert _quantile(values, q) == pytest.approx(float(np.quantile(values, q)), rel=1e-6)


@pytest.mark.skipif(frame_noise.numba is None, reason='needs numba')
@pytest.mark.parametrize('shape', [(3, 3), (5, 200), (37, 53), (96, 128)])
def test_the_compiled_estimate_is_the_numpy_one(shape, monkeypatch) -> None:
    """The compiled response is numpy's expression bit for bit; the kept mean, summed in
    float64 there, gives the estimate numpy's path gives to float32 rounding."""
    rng = np.random.default_rng(shape[0])
    f = np.clip(0.4 + 0.2 * rng.random(shape) + rng.normal(0, 0.02, shape), 0, 1).astype(
        np.float32
    )
    response = np.empty((shape[0] - 2) * (shape[1] - 2), np.float32)
    frame_noise._response(f, response)
    expected = np.abs(
        f[:-2, :-2] - 2 * f[:-2, 1:-1] + f[:-2, 2:]
        - 2 * f[1:-1, :-2] + 4 * f[1:-1, 1:-1] - 2 * f[1:-1, 2:]
        + f[2:, :-2] - 2 * f[2:, 1:-1] + f[2:, 2:]
    ).ravel()  # fmt: skip
    np.testing.assert_array_equal(response, expected)
    compiled = estimate_frame_noise(f)
    monkeypatch.setattr(frame_noise, 'numba', None)
    assert estimate_frame_noise(f) == pytest.approx(compiled, rel=1e-6)
