from __future__ import annotations

import pytest
import torch
import torch.nn.functional as F

from deblursr_core.errors import ConfigError, InputError
from deblursr_core.network import DeblurSRNet, ModelConfig, coordinate_grid
from deblursr_core.voxel import voxelize_events

TINY = dict(feature_dim=16, unet_widths=(8, 16), decoder_out=8, head_depth=1, unet_res_blocks=1)


def _inputs(h: int, w: int, bins: int = 13, batch: int = 1):
    blurry = torch.rand(batch, 1, h, w)
    voxel = torch.poisson(torch.full((batch, 2 * bins, h, w), 0.4))
    return blurry, voxel


def _perturb_output_layer(net: DeblurSRNet, std: float = 0.05) -> None:
    with torch.no_grad():
        net.head.out.weight.normal_(0.0, std)
        net.head.out.bias.normal_(0.0, std)


@pytest.mark.parametrize('preset', ['base', 'fast'])
@pytest.mark.parametrize('size', [(181, 239), (260, 346)])
def test_any_size_runs_and_at_init_renders_the_blurry_frame_at_every_time(preset, size) -> None:
    net = DeblurSRNet(ModelConfig.preset(preset)).eval()
    blurry, voxel = _inputs(*size)
    with torch.no_grad():
        video = net(blurry, voxel, torch.tensor([-1.0, -0.3, 0.5, 1.0]))
    assert video.shape == (1, 4, *size)
    torch.testing.assert_close(video, blurry.expand(-1, 4, -1, -1), atol=1e-6, rtol=0)


def test_paper_preset_runs_on_an_odd_size() -> None:
    net = DeblurSRNet(ModelConfig.preset('paper')).eval()
    blurry, voxel = _inputs(45, 61)
    with torch.no_grad():
        assert net(blurry, voxel, torch.zeros(2)).shape == (1, 2, 45, 61)


@pytest.mark.parametrize(
    'changes',
    [
        {},
        {'kernel_size': 1},
        {'normalization': 'none'},
        {'backbone_scale': 2, 'head_grid': 'output'},
        {'backbone_scale': 2, 'head_grid': 'output', 'input_skip': True},
        {'backbone_scale': 2, 'head_grid': 'subpixel', 'kernel_size': 1},
        {'backbone_scale': 2, 'head_grid': 'subpixel', 'kernel_size': 1, 'sr_scale': 2},
        {'representation': 'poly', 'poly_degree': 6},
    ],
)
def test_gradients_reach_every_network_parameter(changes) -> None:
    net = DeblurSRNet(ModelConfig(**TINY, n_segments=4, **changes)).train()
    _perturb_output_layer(net)
    blurry, voxel = _inputs(19, 23, batch=2)
    tau = torch.rand(2, 5) * 2 - 1
    s = net.cfg.sr_scale
    loss = (net(blurry, voxel, tau, s) - torch.rand(2, 5, 19 * s, 23 * s)).abs().mean()
    loss.backward()
    cfg = net.cfg
    # The offsets are all zero when the head runs on its feature grid: no coordinate signal.
    coords_vanish = cfg.head_grid == 'output' and cfg.backbone_scale == 1
    for name, parameter in net.named_parameters():
        assert parameter.grad is not None, name
        if name == 'head.coords.weight' and coords_vanish:
            assert parameter.grad.abs().sum() == 0
        else:
            assert parameter.grad.abs().sum() > 0, name


@pytest.mark.parametrize('representation', ['spike', 'poly'])
@pytest.mark.parametrize('scale', [1, 2, 4])
def test_the_exposure_mean_of_the_output_is_the_blurry_frame_on_the_output_grid(
    representation, scale
) -> None:
    cfg = ModelConfig(**TINY, representation=representation, backbone_scale=2 if scale == 1 else 1)
    net = DeblurSRNet(cfg).eval()
    _perturb_output_layer(net, 0.3)
    blurry, voxel = _inputs(11, 13)
    samples = 4000
    tau = -1.0 + (torch.arange(samples, dtype=torch.float32) + 0.5) * (2.0 / samples)
    with torch.no_grad():
        rep = net.predict(blurry, voxel, scale=scale)
        video = net.render(rep, tau)
    assert video.shape == (1, samples, 11 * scale, 13 * scale)
    expected = (
        blurry
        if scale == 1
        else F.interpolate(blurry, scale_factor=scale, mode='bicubic', align_corners=False).clamp(
            0, 1
        )
    )
    torch.testing.assert_close(rep.blurry, expected)
    torch.testing.assert_close(video.mean(1, keepdim=True), expected, atol=2e-3, rtol=0)


def test_super_resolution_predicts_distinct_parameters_between_pixels() -> None:
    net = DeblurSRNet(ModelConfig(**TINY)).eval()
    _perturb_output_layer(net, 0.3)
    with torch.no_grad():
        torch.nn.init.normal_(net.head.coords.weight, std=1.0)
        rep = net.predict(*_inputs(8, 8), scale=2)
    slopes = rep.slopes[0, 0, 4]
    assert not torch.allclose(slopes[0::2, 0::2], slopes[1::2, 1::2])


def test_coordinates_are_sub_pixel_offsets_and_vanish_on_the_feature_grid() -> None:
    like = torch.zeros(1)
    assert coordinate_grid((5, 7), (5, 7), like).abs().max() == 0
    fine = coordinate_grid((4, 4), (2, 2), like)
    torch.testing.assert_close(fine[0, 1, 0], torch.tensor([-0.5, 0.5, -0.5, 0.5]))


def test_heuristic_keypoints_are_required_and_used(scene) -> None:
    cfg = ModelConfig(**TINY, keypoints='heuristic', n_segments=4)
    net = DeblurSRNet(cfg).eval()
    blurry = torch.from_numpy(scene.blurry)[None, None]
    voxel = torch.from_numpy(voxelize_events(scene.events, *scene.exposure, 40, 48))[None]
    with pytest.raises(InputError, match="keypoints='heuristic' needs keypoints"):
        net(blurry, voxel, torch.zeros(1))
    keypoints = torch.linspace(-1, 1, 5).view(1, 5, 1, 1).expand(1, 5, 40, 48)
    with torch.no_grad():
        rep = net.predict(blurry, voxel, scale=2, keypoints=keypoints)
    assert rep.keypoints.shape == (1, 5, 80, 96)


def test_bad_input_shapes_are_named() -> None:
    net = DeblurSRNet(ModelConfig(**TINY))
    blurry, voxel = _inputs(8, 8)
    with pytest.raises(InputError, match=r'voxel must be \(1, 26, 8, 8\)'):
        net(blurry, voxel[:, :10], torch.zeros(1))
    with pytest.raises(InputError, match=r'blurry must be \(B, 1, H, W\)'):
        net(blurry[0], voxel, torch.zeros(1))


def test_keypoints_interpolated_from_the_input_grid_stay_monotone_and_spanning() -> None:
    cfg = ModelConfig(**TINY, backbone_scale=2, head_grid='subpixel', n_segments=5)
    net = DeblurSRNet(cfg).eval()
    _perturb_output_layer(net, 2.0)
    with torch.no_grad():
        rep = net.predict(*_inputs(13, 17), scale=2)
    kp = rep.keypoints
    assert kp.shape == (1, 6, 26, 34)
    assert torch.all(kp[:, 0] == -1) and torch.all(kp[:, -1] == 1)
    assert torch.all(kp[:, 1:] >= kp[:, :-1])


def test_the_head_s_channel_first_planes_equal_its_pixel_last_output_and_gradients() -> None:
    # predict() takes the per-pixel head's output as (B, P, H, W) planes computed channel-first
    # (training: no transposing copy); the fused CPU renderer reads the pixel-last cells. Same
    # numbers, same gradients.
    torch.manual_seed(0)
    cfg = ModelConfig.preset('base', **TINY)
    net = DeblurSRNet(cfg).double()
    _perturb_output_layer(net)
    features = torch.randn(2, cfg.feature_dim, 5, 7, dtype=torch.float64)
    coords = coordinate_grid((5, 7), (5, 7), features)
    outputs, grads = [], []
    for planes in (False, True):
        net.zero_grad()
        out = net.head(features, coords, planes=planes)
        out = out if planes else out.permute(0, 3, 1, 2)
        weight = torch.linspace(-1.0, 1.0, out.numel(), dtype=torch.float64).view_as(out)
        (out * weight).sum().backward()
        outputs.append(out.detach())
        grads.append([p.grad.clone() for p in net.head.parameters()])
    torch.testing.assert_close(outputs[0], outputs[1], rtol=1e-12, atol=1e-12)
    for a, b in zip(*grads, strict=True):
        torch.testing.assert_close(a, b, rtol=1e-10, atol=1e-12)


def test_a_model_with_the_input_skip_starts_as_the_identity_on_any_size() -> None:
    cfg = ModelConfig.preset('fast', head_grid='output', input_skip=True)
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


def test_the_input_skip_needs_the_head_per_output_pixel() -> None:
    with pytest.raises(ConfigError, match="input_skip=True needs head_grid='output'"):
        ModelConfig.preset('fast', input_skip=True)


@pytest.mark.parametrize('name', ['default', 'fast'])
def test_the_shipped_checkpoints_load_and_use_no_retired_switch(name: str) -> None:
    from deblursr_core.checkpoint import load_checkpoint
    from deblursr_core.deblurrer import MODELS_DIR

    stored = torch.load(MODELS_DIR / f'{name}.pt', weights_only=True)['config']
    _, cfg, _ = load_checkpoint(MODELS_DIR / f'{name}.pt')
    kept = cfg.to_dict()  # fields added since the checkpoint was written take their defaults
    assert {k: v for k, v in stored.items() if k in kept} == {
        k: v for k, v in kept.items() if k in stored
    }


@pytest.mark.parametrize(
    ('key', 'value'),
    [('coords', 'global'), ('event_transform', 'none'), ('integral_thresholds', [0.2])],
)
def test_a_retired_switch_loads_at_its_kept_value_and_is_refused_at_another(key, value) -> None:
    kept = {'coords': 'local', 'event_transform': 'log1p', 'integral_thresholds': []}[key]
    assert ModelConfig.from_dict({key: kept}) == ModelConfig()
    with pytest.raises(ConfigError, match=rf'ModelConfig.{key}=.* no longer has .*retrain'):
        ModelConfig.from_dict({key: value})
    with pytest.raises(ConfigError, match=r"head_grid must be one of \('output', 'subpixel'\)"):
        ModelConfig(head_grid='backbone')


SR_X2 = dict(TINY, backbone_scale=2, head_grid='subpixel', kernel_size=1, n_segments=3)


@pytest.mark.parametrize('sr_scale', [2, 4])
@pytest.mark.parametrize('size', [(11, 13), (16, 20)])
def test_a_super_resolution_head_adds_residuals_per_output_pixel_and_on_the_frame(
    sr_scale, size
) -> None:
    cfg = ModelConfig(**SR_X2, sr_scale=sr_scale)
    net = DeblurSRNet(cfg).eval()
    blurry, voxel = _inputs(*size)
    out_hw = (size[0] * sr_scale, size[1] * sr_scale)
    bicubic = F.interpolate(blurry, out_hw, mode='bicubic', align_corners=False).clamp(0, 1)
    with torch.no_grad():
        rep = net.predict(blurry, voxel, sr_scale)
    # at init (zero output layers): the bicubic frame at every time, no residual
    assert rep.detail.shape == (1, 1, *out_hw) and float(rep.detail.abs().max()) == 0.0
    torch.testing.assert_close(
        net.render(rep, torch.tensor([-1.0, 0.2])), bicubic.expand(-1, 2, -1, -1)
    )
    # the input grid's parameters only: interpolated to the output grid
    _perturb_output_layer(net, 0.3)
    plain = DeblurSRNet(cfg.replace(sr_scale=1)).eval()  # the same weights, no residuals
    plain.load_state_dict(
        {k: v for k, v in net.state_dict().items() if not k.startswith('head.fine.')}
    )
    with torch.no_grad():
        coarse = net.predict(blurry, voxel, sr_scale)
        low = plain.predict(blurry, voxel, 1)
    interpolated = F.interpolate(low.slopes[:, :, 0], out_hw, mode='bilinear', align_corners=False)
    torch.testing.assert_close(coarse.slopes[:, :, 0], interpolated)
    # the residuals: each output pixel's own parameters, and an exposure mean that is the bicubic
    # frame plus the frame's residual
    with torch.no_grad():
        net.head.fine.weight.normal_(0.0, 0.3)
        net.head.fine.bias.normal_(0.0, 0.3)
    samples = 4000
    tau = -1.0 + (torch.arange(samples, dtype=torch.float32) + 0.5) * (2.0 / samples)
    with torch.no_grad():
        rep = net.predict(blurry, voxel, sr_scale)
        video = net.render(rep, tau)
    assert not torch.allclose(rep.slopes[:, :, 0], interpolated, atol=1e-3)
    assert float(rep.detail.abs().mean()) > 0.01
    torch.testing.assert_close(rep.blurry, bicubic + rep.detail)
    torch.testing.assert_close(video.mean(1, keepdim=True), rep.blurry, atol=3e-3, rtol=0)


def test_super_resolution_by_its_own_head_needs_the_sub_pixel_head() -> None:
    with pytest.raises(ConfigError, match=r"sr_scale=2 needs head_grid='subpixel'"):
        ModelConfig(sr_scale=2)
    with pytest.raises(ConfigError, match='sr_scale must be a positive integer, got 0'):
        ModelConfig(**SR_X2, sr_scale=0)
    net = DeblurSRNet(ModelConfig(**SR_X2, sr_scale=2))
    with pytest.raises(InputError, match='x2 super-resolution model: use predict'):
        net.predict_cells(*_inputs(8, 8))
