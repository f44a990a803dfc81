"""The fused CPU renderer against the torch reference path (decode + render_spikes)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from deblursr_core import Deblurrer, render_cpu
from deblursr_core.errors import InputError
from deblursr_core.network import DeblurSRNet, ModelConfig
from deblursr_core.network.subpixel import depth_to_space

pytestmark = pytest.mark.skipif(not render_cpu.AVAILABLE, reason='numba is not installed')

TINY = ModelConfig(feature_dim=16, unet_widths=(8, 16), decoder_out=8, head_depth=1)


def _random_model(cfg: ModelConfig, std: float = 0.5) -> DeblurSRNet:
    net = DeblurSRNet(cfg).eval()
    with torch.no_grad():  # large raw values: keypoints bunch up, slopes are steep
        net.head.out.weight.normal_(0, std)
        net.head.out.bias.normal_(0, std)
    return net


@pytest.mark.parametrize(
    'changes',
    [
        {},  # n = 10, k = 3, the output head
        {'kernel_size': 1, 'n_segments': 1},
        {'normalization': 'discrete'},
        {'normalization': 'none', 'kernel_size': 5, 'n_segments': 3},
        {'backbone_scale': 2, 'head_grid': 'subpixel', 'head_hidden': 12, 'kernel_size': 1},
        {'backbone_scale': 2, 'head_grid': 'subpixel', 'n_segments': 4},
        {'backbone_scale': 2, 'head_grid': 'output', 'input_skip': True},
    ],
)
@pytest.mark.parametrize('size', [(17, 23), (24, 32)])
@pytest.mark.parametrize('ascending', [False, True])
def test_the_fused_renderer_equals_the_torch_path(changes: dict, size: tuple, ascending) -> None:
    cfg = TINY.replace(**changes)
    net = _random_model(cfg)
    h, w = size
    blurry = torch.rand(1, 1, h, w)
    voxel = torch.poisson(torch.rand(1, cfg.event_channels, h, w) * 2)
    # Both ends of the exposure, the middle, and timestamps in no particular order (or sorted:
    # the renderer then carries each pixel's segment from one timestamp to the next).
    tau = torch.tensor([-1.0, 1.0, 0.0, -0.37, 0.999, 0.5, -0.9999])
    if ascending:
        tau = tau.sort().values
    with torch.inference_mode():
        reference = net(blurry, voxel, tau)[0].clamp(0, 1).numpy()
        cells = net.predict_cells(blurry, voxel)[0].numpy()
    fused = render_cpu.render_cells(
        cells,
        blurry[0, 0].numpy(),
        tau.numpy(),
        cfg.n_segments,
        cfg.kernel_size,
        cfg.normalization,
    )
    assert fused.shape == reference.shape == (7, h, w)
    assert fused.dtype == np.float32
    np.testing.assert_allclose(fused, reference, atol=2e-5)
    assert 0.0 <= fused.min() and fused.max() <= 1.0


@pytest.mark.parametrize('shift', [200.0, -1000.0])
def test_width_logits_whose_exponentials_overflow_or_underflow_render_as_the_shifted_ones(
    shift,
) -> None:
    # softmax is shift-invariant; exp(l) overflows float32 above 88 and is 0 below -103, where
    # the kernel takes the max-shifted form for that pixel
    cfg = TINY.replace(backbone_scale=2, head_grid='subpixel', kernel_size=1, n_segments=4)
    net = _random_model(cfg)
    with torch.inference_mode():
        cells = net.predict_cells(torch.rand(1, 1, 10, 12), torch.rand(1, 26, 10, 12))[0].numpy()
    # logits on a 1/64 grid: shifted by 200 or -1000 they stay exact in float32
    cells[..., : cfg.n_segments] = np.round(cells[..., : cfg.n_segments] * 64) / 64
    shifted = cells.copy()
    shifted[0, :, :, :, : cfg.n_segments] += shift  # the first row of cells only
    blurry, tau = np.random.default_rng(0).random((10, 12), np.float32), np.linspace(-1, 1, 5)
    args = (tau.astype(np.float32), cfg.n_segments, cfg.kernel_size, cfg.normalization)
    expected = render_cpu.render_cells(cells, blurry, *args)
    got = render_cpu.render_cells(shifted, blurry, *args)
    assert np.isfinite(got).all()
    np.testing.assert_allclose(got, expected, atol=1e-5)


def test_cells_decode_into_the_planes_predict_returns() -> None:
    cfg = TINY.replace(backbone_scale=2, head_grid='subpixel', kernel_size=1)
    net = _random_model(cfg)
    blurry, voxel = torch.rand(1, 1, 9, 11), torch.rand(1, 26, 9, 11)
    with torch.inference_mode():
        cells = net.predict_cells(blurry, voxel)
        planes = depth_to_space(cells, (9, 11))
    assert cells.shape == (1, 5, 6, 2, 2, cfg.n_segments * 3)
    assert planes.shape == (1, cfg.n_segments * 3, 9, 11)
    # Output pixel (y, x) = cell (y // 2, x // 2, y % 2, x % 2).
    torch.testing.assert_close(planes[0, :, 7, 4], cells[0, 3, 2, 1, 0])


def test_the_deblurrer_uses_the_fused_path_on_the_cpu_with_the_same_frames(scene) -> None:
    cfg = TINY.replace(backbone_scale=2, head_grid='subpixel', kernel_size=1, head_hidden=12)
    d = Deblurrer.from_model(_random_model(cfg, std=0.05), cfg)
    assert d.fused_render == 'auto'
    d.fused_render = True
    ts = np.linspace(*scene.exposure, 9).astype(np.int64)
    fused = d.deblur(scene.blurry, scene.events, scene.exposure, ts)
    d.fused_render = False
    reference = d.deblur(scene.blurry, scene.events, scene.exposure, ts)
    np.testing.assert_allclose(fused, reference, atol=2e-5)
    # Super-resolution and the variants without cells keep the torch path.
    assert d.deblur(scene.blurry, scene.events, scene.exposure, ts[:2], scale=2).shape[1:] == (
        2 * scene.blurry.shape[0],
        2 * scene.blurry.shape[1],
    )
    heuristic = TINY.replace(keypoints='heuristic')
    assert not Deblurrer.from_model(DeblurSRNet(heuristic), heuristic).fused_render


@pytest.mark.parametrize(
    'changes',
    [
        {},  # n = 10, k = 3
        {'normalization': 'discrete'},
        {'normalization': 'none', 'kernel_size': 5, 'n_segments': 3},
        {'backbone_scale': 2, 'input_skip': True},
    ],
)
@pytest.mark.parametrize('size', [(17, 23), (24, 32)])
def test_the_head_s_chunks_of_planes_render_the_frames_of_its_cells(
    changes: dict, size: tuple, monkeypatch
) -> None:
    from deblursr_core.network import head

    # chunks of 2 rows (3 at the narrower width): several, the last one short
    monkeypatch.setattr(head, 'ROW_PIXELS', 70)
    cfg = TINY.replace(**changes)
    net = _random_model(cfg)
    h, w = size
    blurry = torch.rand(1, 1, h, w)
    voxel = torch.poisson(torch.rand(1, cfg.event_channels, h, w) * 2)
    tau = np.array([-1.0, 0.999, 0.0, -0.37, 1.0], np.float32)
    args = (tau, cfg.n_segments, cfg.kernel_size, cfg.normalization)
    frame = blurry[0, 0].numpy()
    seen = []
    chunked = np.full((tau.size, h, w), np.nan, np.float32)

    def sink(i: int, r0: int, r1: int, planes: torch.Tensor) -> None:
        assert i == 0 and planes.shape == (net.head.out.out_channels, r1 - r0, w)
        seen.append((r0, r1))
        render_cpu.render_planes(planes.numpy(), r0, frame, *args, chunked)

    with torch.inference_mode():
        cells = net.predict_cells(blurry, voxel)[0].numpy()
        net.predict_chunks(blurry, voxel, sink)
    assert seen == [(r, min(r + 70 // w, h)) for r in range(0, h, 70 // w)]
    expected = render_cpu.render_cells(cells, frame, *args)
    np.testing.assert_allclose(chunked, expected, atol=1e-6)


def test_the_deblurrer_renders_the_per_pixel_head_s_chunks_on_one_thread(scene, monkeypatch):
    d = Deblurrer.from_model(_random_model(TINY, std=0.05), TINY)
    ts = np.linspace(*scene.exposure, 6).astype(np.int64)
    calls = []
    render = render_cpu.render_planes
    monkeypatch.setattr(render_cpu, 'render_planes', lambda *a: calls.append(a[1]) or render(*a))
    threads = torch.get_num_threads()
    try:
        torch.set_num_threads(1)
        chunked = d.deblur(scene.blurry, scene.events, scene.exposure, ts)
        assert calls and calls[0] == 0  # the head's chunks, from the first row
        monkeypatch.setattr(d, '_renders_chunks', lambda: False)
        whole = d.deblur(scene.blurry, scene.events, scene.exposure, ts)
    finally:
        torch.set_num_threads(threads)
    np.testing.assert_allclose(chunked, whole, atol=1e-6)


def test_the_chunked_head_is_the_cpu_inference_of_the_per_pixel_head_only() -> None:
    net = _random_model(TINY)
    blurry, voxel = torch.rand(1, 1, 8, 8), torch.rand(1, TINY.event_channels, 8, 8)
    with pytest.raises(InputError, match='forward_chunks is the CPU float32 inference path'):
        net.predict_chunks(blurry, voxel, lambda *a: None)  # autograd on
    subpixel = TINY.replace(backbone_scale=2, head_grid='subpixel', kernel_size=1)
    with torch.inference_mode(), pytest.raises(InputError, match="head_grid='subpixel'"):
        DeblurSRNet(subpixel).eval().predict_chunks(blurry, voxel, lambda *a: None)


def test_bad_planes_are_refused_with_the_reason() -> None:
    blurry = np.zeros((4, 5), np.float32)
    tau = np.zeros(2, np.float32)
    out = np.zeros((2, 4, 5), np.float32)
    with pytest.raises(InputError, match=r'planes must be \(P=3, R, W=5\)'):
        render_cpu.render_planes(
            np.zeros((5, 2, 5), np.float32), 0, blurry, tau, 1, 1, 'exact', out
        )
    with pytest.raises(InputError, match=r'rows 3 \.\. 3 \+ R inside the 4-row frame'):
        render_cpu.render_planes(
            np.zeros((3, 2, 5), np.float32), 3, blurry, tau, 1, 1, 'exact', out
        )
    with pytest.raises(InputError, match=r'out must be float32 \(2, 4, 5\)'):
        render_cpu.render_planes(
            np.zeros((3, 2, 5), np.float32), 0, blurry, tau, 1, 1, 'exact', out[:1]
        )
    with pytest.raises(InputError, match='normalization must be one of'):
        render_cpu.render_planes(np.zeros((3, 2, 5), np.float32), 0, blurry, tau, 1, 1, 'x', out)


def test_bad_cells_are_refused_with_the_reason() -> None:
    blurry = np.zeros((4, 4), np.float32)
    tau = np.zeros(1, np.float32)
    with pytest.raises(InputError, match=r'cells must be \(Hb, Wb, s, s, P=3\)'):
        render_cpu.render_cells(np.zeros((4, 4, 1, 1, 5), np.float32), blurry, tau, 1, 1)
    with pytest.raises(InputError, match='do not cover'):
        render_cpu.render_cells(np.zeros((2, 4, 1, 1, 3), np.float32), blurry, tau, 1, 1)
    with pytest.raises(InputError, match='normalization must be one of'):
        render_cpu.render_cells(np.zeros((4, 4, 1, 1, 3), np.float32), blurry, tau, 1, 1, 'x')
