"""The output scale picks the model: a shipped deblurring model renders 2 and 4 itself
(INTERPOLATED_SCALES), the shipped x2 checkpoint renders its own scale and hands the others to
'fast', any other super-resolution checkpoint renders its own scale only, and a scale no shipped
model renders is an InputError that names the shipped scales."""

from __future__ import annotations

import numpy as np
import pytest
import torch

import deblursr_core.deblurrer as deblurrer_module
from deblursr_core import Deblurrer
from deblursr_core.checkpoint import save_checkpoint
from deblursr_core.errors import InputError
from deblursr_core.network import DeblurSRNet, ModelConfig
from deblursr_core.train import _init_weights

SUB = ModelConfig(
    feature_dim=8,
    unet_widths=(8, 16),
    decoder_out=8,
    head_depth=1,
    n_segments=3,
    kernel_size=1,
    backbone_scale=2,
    head_grid='subpixel',
    voxel_mode='bilinear',
    threshold_reference=0.27,
)
SR = SUB.replace(sr_scale=2)


def _perturbed(cfg: ModelConfig, seed: int) -> DeblurSRNet:
    torch.manual_seed(seed)
    net = DeblurSRNet(cfg)
    with torch.no_grad():
        for layer in (net.head.out, getattr(net.head, 'fine', None)):
            if layer is not None:
                layer.weight.normal_(0, 0.05)
                layer.bias.normal_(0, 0.05)
    return net


@pytest.fixture
def shipped(tmp_path, monkeypatch):
    """A models directory with a deblurring 'fast' and 'default' and an x2 'sr_x2'."""
    for name, cfg, seed in (('fast', SUB, 1), ('default', SUB, 2), ('sr_x2', SR, 3)):
        save_checkpoint(tmp_path / f'{name}.pt', _perturbed(cfg, seed), cfg, note=name)
    monkeypatch.setattr(deblurrer_module, 'MODELS_DIR', tmp_path)
    return tmp_path


def _run(d: Deblurrer, scene, scale=None) -> np.ndarray:
    ts = np.linspace(*scene.exposure, 3).astype(np.int64)
    return d.deblur(
        scene.blurry, scene.events, scene.exposure, ts, scale=scale, contrast_threshold=0.2
    )


def test_a_shipped_name_loads_the_model_of_the_scale_asked_for(shipped, scene) -> None:
    # x2 and x4: a deblurring model itself, its parameters on the finer grid
    for name in ('default', 'fast'):
        for scale in (2, 4):
            d = Deblurrer.load(name, scale=scale)
            assert d.meta['note'] == name and d.scale == scale and d.scales == (1, 2, 4)
            frames = _run(d, scene)  # the load's scale by default
            assert frames.shape == (3, 40 * scale, 48 * scale)
            direct = _run(Deblurrer.load(shipped / f'{name}.pt'), scene, scale)
            np.testing.assert_allclose(frames, direct, atol=1e-6, rtol=0)
    assert Deblurrer.load('default').scale == 1
    # the x2 checkpoint, by its name: its own frames at x2, 'fast' at the other scales
    sr = Deblurrer.load('sr_x2')
    assert sr.meta['note'] == 'sr_x2' and sr.scale == 2 and sr.scales == (1, 2, 4)
    own = _run(sr, scene)
    np.testing.assert_allclose(own, _run(Deblurrer.load(shipped / 'sr_x2.pt'), scene), atol=1e-6)
    fast_x2 = _run(Deblurrer.load('fast'), scene, 2)
    assert not np.allclose(own, fast_x2, atol=1e-3)
    fast_x4 = _run(Deblurrer.load('fast'), scene, 4)
    np.testing.assert_allclose(_run(sr, scene, 4), fast_x4, atol=1e-6, rtol=0)
    assert Deblurrer.load('sr_x2', scale=1).meta['note'] == 'fast'


def test_deblur_at_another_scale_runs_that_scale_s_shipped_model(shipped, scene) -> None:
    d = Deblurrer.load('sr_x2', contrast_threshold=0.3)
    assert d.meta['note'] == 'sr_x2'
    high = _run(d, scene)
    low = _run(d, scene, 1)
    assert low.shape == (3, 40, 48) and high.shape == (3, 80, 96)
    fast = d.for_scale(1)
    assert fast is d.for_scale(1) and fast is d.for_scale(4) and fast.meta['note'] == 'fast'
    assert fast.contrast_threshold == (0.3, 0.3) and fast.threshold_tracker is d.threshold_tracker
    assert d.last_threshold == fast.last_threshold == {'on': 0.2, 'off': 0.2, 'source': 'given'}
    np.testing.assert_allclose(low, _run(Deblurrer.load('fast'), scene), atol=1e-6, rtol=0)
    # a deblurring model renders the other scales itself
    default = Deblurrer.load('default')
    assert default.for_scale(2) is default and default.for_scale(4) is default
    # (the fused and the torch renderer agree to float rounding)
    plain = Deblurrer.load('fast')
    plain.fused_render = False
    np.testing.assert_allclose(_run(plain, scene), low, atol=1e-6, rtol=0)


@pytest.mark.parametrize('scale', [3, 8])
def test_a_scale_no_shipped_model_renders_is_an_error_naming_the_shipped_scales(
    shipped, scene, scale
) -> None:
    message = rf'no shipped model renders scale {scale}: the shipped scales are 1, 2, 4'
    with pytest.raises(InputError, match=message):
        Deblurrer.load('fast', scale=scale)
    d = Deblurrer.load('default')
    with pytest.raises(InputError, match=message):
        _run(d, scene, scale)
    with pytest.raises(InputError, match=r'scale must be a positive integer \(1, 2, 4\), got 0'):
        _run(d, scene, 0)
    assert _run(d, scene).shape == (3, 40, 48)  # the Deblurrer still works


def test_a_super_resolution_checkpoint_renders_its_own_scale_only(shipped, scene) -> None:
    with pytest.raises(InputError, match='x2 super-resolution model: it renders scale 2 only'):
        Deblurrer.load(shipped / 'sr_x2.pt', scale=4)
    d = Deblurrer.load(shipped / 'sr_x2.pt')
    with pytest.raises(InputError, match='renders scale 2 only, asked for 1'):
        _run(d, scene, 1)
    # any other checkpoint renders any scale (its parameters interpolated), as before
    plain = Deblurrer.load(shipped / 'fast.pt')
    assert plain.scales is None and _run(plain, scene, 3).shape == (3, 120, 144)


def test_a_deblurring_checkpoint_starts_a_super_resolution_model_as_itself_interpolated(
    tmp_path, scene
) -> None:
    source = _perturbed(SUB, 4).eval()
    path = save_checkpoint(tmp_path / 'sub.pt', source, SUB)
    target = DeblurSRNet(SR)
    record = _init_weights(str(path), target, SR)
    assert record['changed'] == {'sr_scale': {'checkpoint': 1, 'run': 2}}
    assert float(target.head.fine.weight.abs().max()) == 0.0
    target.eval()
    blurry = torch.rand(1, 1, 10, 14)
    voxel = torch.poisson(torch.full((1, 26, 10, 14), 0.5))
    with torch.no_grad():
        low = source.predict(blurry, voxel, 1)
        high = target.predict(blurry, voxel, 2)
        video_low = source.render(source.predict(blurry, voxel, 2), torch.linspace(-1, 1, 5))
        video_high = target.render(high, torch.linspace(-1, 1, 5))

    def up(t: torch.Tensor) -> torch.Tensor:
        return torch.nn.functional.interpolate(
            t, scale_factor=2, mode='bilinear', align_corners=False
        )

    # the input grid's parameters interpolated, no residual on the frame yet: what the
    # deblurring model renders at scale 2 (up to interpolating keypoint logits rather than
    # keypoints)
    torch.testing.assert_close(high.slopes[:, :, 0], up(low.slopes[:, :, 0]))
    torch.testing.assert_close(high.intercepts[:, :, 0], up(low.intercepts[:, :, 0]))
    assert float(high.detail.abs().max()) == 0.0
    assert float((video_high - video_low).abs().mean()) < 2e-3


def test_the_shipped_x2_checkpoint_is_the_fast_design_trained_for_x2(scene) -> None:
    from deblursr_core.deblurrer import INTERPOLATED_SCALES, MODELS_DIR

    assert INTERPOLATED_SCALES == (2, 4)
    path = MODELS_DIR / 'sr_x2.pt'
    assert path.stat().st_size <= 20 * 1024 * 1024  # the checkpoint limit
    d = Deblurrer.load('sr_x2')
    fast = Deblurrer.load('fast')
    assert d.cfg == fast.cfg.replace(sr_scale=2)  # threshold-aware, reference 0.27
    assert d.meta['train_config']['hr_supervision'] and d.meta['init_from']['checkpoint'].endswith(
        'fast.pt'
    )
    frames = _run(d, scene)
    assert frames.shape == (3, 80, 96) and frames.min() >= 0.0 and frames.max() <= 1.0
    interpolated = _run(fast, scene, 2)  # what scale=2 runs
    assert interpolated.shape == (3, 80, 96)
    assert not np.allclose(frames, interpolated, atol=1e-3)
    bicubic = torch.nn.functional.interpolate(
        torch.from_numpy(_run(fast, scene))[:, None], scale_factor=2, mode='bicubic'
    )[:, 0]
    assert not np.allclose(interpolated, bicubic.clamp(0, 1).numpy(), atol=1e-3)
    x4 = _run(fast, scene, 4)
    assert x4.shape == (3, 160, 192) and x4.min() >= 0.0 and x4.max() <= 1.0


def test_a_subpixel_checkpoint_starts_a_coarser_backbone_grid_with_each_block_its_means(
    tmp_path,
) -> None:
    from deblursr_core.train import _coarser_grid_weights

    cfg2 = ModelConfig.preset('fast')
    cfg4 = ModelConfig.preset('fast', backbone_scale=4)
    source = _perturbed(cfg2, 5).eval()
    state = _coarser_grid_weights(source.state_dict(), cfg2, cfg4, 'fast')
    target = DeblurSRNet(cfg4)
    target.load_state_dict(state)  # every shape fits
    target.eval()
    # The heads alone, on an input whose 4 x 4 blocks are one 2 x 2 pattern repeated and on
    # backbone features equal over each 4 x 4 block: the coarse head gives each pixel what the
    # fine one gives the pixel at the same place in its 2 x 2 block.
    torch.manual_seed(3)
    feats4 = torch.randn(1, cfg4.feature_dim, 2, 3)
    feats2 = feats4.repeat_interleave(2, -2).repeat_interleave(2, -1)
    pattern = torch.rand(1, 1, 2, 2)
    blurry = pattern.repeat(1, 1, 4, 6)
    events = torch.poisson(torch.full((1, 26, 2, 2), 0.7)).repeat(1, 1, 4, 6)
    groups = [(blurry, 'replicate', False), (events, 'constant', True)]
    with torch.no_grad():
        fine = source.head(feats2, groups)  # (1, 4, 6, 2, 2, P)
        coarse = target.head(feats4, groups)  # (1, 2, 3, 4, 4, P)
    fine_px = fine.permute(0, 1, 3, 2, 4, 5).reshape(1, 8, 12, -1)
    coarse_px = coarse.permute(0, 1, 3, 2, 4, 5).reshape(1, 8, 12, -1)
    torch.testing.assert_close(coarse_px, fine_px, atol=1e-5, rtol=1e-5)
    with pytest.raises(Exception, match='multiple'):
        _coarser_grid_weights(
            source.state_dict(), cfg2, ModelConfig.preset('fast', backbone_scale=3), 'x'
        )
