"""Output scales: a shipped model renders 2 and 4 itself (INTERPOLATED_SCALES), a
super-resolution checkpoint its own scale only, any other checkpoint any scale, and a scale no
shipped model renders is an InputError that names the shipped scales."""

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
    """A models directory with a 'fast' and a 'default', and an x2 checkpoint beside them."""
    for name, cfg, seed in (('fast', SUB, 1), ('default', SUB, 2), ('x2', SR, 3)):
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


def test_deblur_at_another_scale_runs_the_same_model(shipped, scene) -> None:
    d = Deblurrer.load('fast', contrast_threshold=0.3)
    low = _run(d, scene)
    high = _run(d, scene, 2)
    assert low.shape == (3, 40, 48) and high.shape == (3, 80, 96)
    assert d.for_scale(1) is d and d.for_scale(2) is d and d.for_scale(4) is d
    assert d.last_threshold == {'on': 0.2, 'off': 0.2, 'source': 'given'}
    np.testing.assert_allclose(
        high, _run(Deblurrer.load(shipped / 'fast.pt'), scene, 2), atol=1e-6
    )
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
        Deblurrer.load(shipped / 'x2.pt', scale=4)
    d = Deblurrer.load(shipped / 'x2.pt')
    assert d.scales == (2,) and d.for_scale(2) is d and _run(d, scene).shape == (3, 80, 96)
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
    assert float(target.head.fine.weight.detach().abs().max()) == 0.0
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


def _trained_with_hr_truth(meta: dict) -> bool:
    """Whether a checkpoint's training record, or any record it chains, had HR supervision."""
    while meta:
        if (meta.get('train_config') or {}).get('hr_supervision') or ' --hr-supervision' in str(
            meta.get('command', '')
        ):
            return True
        meta = meta.get('init_from') or {}
    return False


def test_the_shipped_default_was_trained_with_x2_truth_and_renders_x2_and_x4(scene) -> None:
    from deblursr_core.deblurrer import INTERPOLATED_SCALES, MODELS_DIR, SHIPPED_MODELS

    assert INTERPOLATED_SCALES == (2, 4) and set(SHIPPED_MODELS) == {'default', 'fast'}
    assert (MODELS_DIR / 'default.pt').stat().st_size <= 20 * 1024 * 1024  # the checkpoint limit
    d = Deblurrer.load('default')
    assert d.cfg.head_grid == 'output' and d.cfg.threshold_reference == 0.27
    assert _trained_with_hr_truth(d.meta)
    assert 'threshold_aware_from' in d.meta['init_from']  # the conversion's record, chained
    fast = Deblurrer.load('fast')
    assert not _trained_with_hr_truth(fast.meta)
    one = _run(d, scene)
    bicubic = torch.nn.functional.interpolate(
        torch.from_numpy(one)[:, None], scale_factor=2, mode='bicubic'
    )[:, 0]
    for scale in (2, 4):
        frames = _run(d, scene, scale)
        assert frames.shape == (3, 40 * scale, 48 * scale)
        assert frames.min() >= 0.0 and frames.max() <= 1.0
    # the x2 rendering is the head's own, not the scale-1 frames upsampled
    assert not np.allclose(_run(d, scene, 2), bicubic.clamp(0, 1).numpy(), atol=1e-3)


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
