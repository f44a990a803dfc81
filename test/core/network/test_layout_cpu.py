"""The compiled layout passes (network/layout_cpu.py) against the torch ops they replace, and the
real-time network on a channels-last event tensor (the compiled passes) against the same network
on a contiguous one (the torch path)."""

from __future__ import annotations

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from deblursr_core import voxel_cpu
from deblursr_core.events import make_events
from deblursr_core.network import DeblurSRNet, ModelConfig, layout_cpu
from deblursr_core.network.subpixel import space_to_depth_last
from deblursr_core.voxel import Voxelizer, bin_events

pytestmark = pytest.mark.skipif(not layout_cpu.AVAILABLE, reason='needs numba')


def _sparse_voxel(h: int, w: int, channels: int = 26, density: float = 0.05, seed: int = 0):
    """A channels-last (1, C, H, W) tensor with about ``density`` of its cells non-zero."""
    g = torch.Generator().manual_seed(seed)
    values = torch.rand(1, channels, h, w, generator=g) * 3
    keep = torch.rand(1, channels, h, w, generator=g) < density
    return (values * keep).contiguous(memory_format=torch.channels_last)


@pytest.mark.parametrize('size', [(8, 8), (9, 11), (31, 17)])
def test_space_to_depth_log1p_equals_the_torch_layout_and_log(size) -> None:
    voxel = _sparse_voxel(*size, density=0.5)
    with torch.inference_mode():
        got = layout_cpu.space_to_depth_log1p(voxel, 2)
        expected = space_to_depth_last(voxel, 2, 'constant').log1p()
    assert got.shape == expected.shape
    torch.testing.assert_close(got, expected, atol=1e-6, rtol=1e-6)


@pytest.mark.parametrize('mode', ['constant', 'replicate'])
@pytest.mark.parametrize(
    ('size', 'channels', 'scale'),
    [((8, 8), 1, 2), ((9, 11), 1, 2), ((31, 17), 3, 2), ((10, 13), 2, 4)],
)
def test_space_to_depth_equals_the_torch_layout(mode, size, channels, scale) -> None:
    # the frame group: one channel, stored (1, 1, H, W), padded at the edges when H or W is odd
    x = torch.rand(1, channels, *size).contiguous(memory_format=torch.channels_last)
    with torch.inference_mode():
        got = layout_cpu.space_to_depth(x, scale, mode)
        expected = space_to_depth_last(x, scale, mode)
    assert got.shape == expected.shape
    torch.testing.assert_close(got, expected, atol=0, rtol=0)


@pytest.mark.parametrize('scale', [1, 2])
@pytest.mark.parametrize(('size', 'multiple'), [((16, 16), 8), ((9, 11), 4), ((33, 47), 8)])
def test_the_pooled_backbone_input_equals_pool_log_cat_and_replicate_padding(
    size, multiple, scale
) -> None:
    # scale 1: no pooling, the layout, log and padding only (backbone_scale 1, `default`)
    voxel = _sparse_voxel(*size, density=0.3)
    blurry = torch.rand(1, 1, *size)
    with torch.inference_mode():
        got = layout_cpu.pooled_backbone_input(blurry, voxel, scale, multiple)
        pooled = torch.cat(
            [
                F.avg_pool2d(blurry, scale, ceil_mode=True),
                torch.log1p(F.avg_pool2d(voxel, scale, ceil_mode=True).clamp_min(0)),
            ],
            1,
        )
        hb, wb = pooled.shape[-2:]
        expected = F.pad(pooled, (0, -wb % multiple, 0, -hb % multiple), mode='replicate')
    assert got.shape == expected.shape
    assert got.shape[-2] % multiple == 0 and got.shape[-1] % multiple == 0
    torch.testing.assert_close(got, expected, atol=1e-6, rtol=1e-6)


@pytest.mark.parametrize(('size', 'scale'), [((16, 16), 2), ((9, 11), 2), ((33, 47), 4)])
def test_the_pooling_pass_lays_out_the_event_cells_the_head_would_gather(size, scale) -> None:
    voxel = _sparse_voxel(*size, density=0.05, seed=4)
    blurry = torch.rand(1, 1, *size)
    hidden = 12
    weight = torch.randn(hidden, scale * scale * 26)
    hb, wb = -(-size[0] // scale), -(-size[1] // scale)
    add = torch.randn(1, hb, wb, hidden)
    with torch.inference_mode():
        padded, cells = layout_cpu.pooled_input_and_cells(blurry, voxel, scale, 8)
        assert torch.equal(padded, layout_cpu.pooled_backbone_input(blurry, voxel, scale, 8))
        assert cells is not None and cells.belong_to(voxel, scale)
        assert cells.values.size == int((voxel != 0).sum())
        gathered = layout_cpu.sparse_log1p_product(voxel, scale, weight, add.clone(), True)
        given = layout_cpu.sparse_log1p_product(voxel, scale, weight, add.clone(), True, cells)
    assert torch.equal(given, gathered)  # the same cells in the same order: the same sums


@pytest.mark.parametrize('threads', [2, 3])
@pytest.mark.parametrize(('size', 'scale'), [((40, 30), 2), ((65, 81), 2), ((70, 90), 4)])
def test_bands_on_several_threads_give_one_threads_input_cells_and_sums(size, scale, threads):
    # the pooling pass and the sparse product run bands of rows on several threads: the input,
    # the joined cells (pointers, order, values) and the head's sums are one thread's, exactly
    voxel = _sparse_voxel(*size, density=0.05, seed=5)
    voxel[..., : size[0] // 2, :] = 0  # an empty top band: its stretch of the buffers unused
    blurry = torch.rand(1, 1, *size)
    weight = torch.randn(12, scale * scale * 26)
    hb, wb = -(-size[0] // scale), -(-size[1] // scale)
    add = torch.randn(1, hb, wb, 12)
    kept = torch.get_num_threads()
    made = []
    try:
        for t in (1, threads):
            torch.set_num_threads(t)
            with torch.inference_mode():
                padded, cells = layout_cpu.pooled_input_and_cells(blurry, voxel, scale, 8)
                summed = layout_cpu.sparse_log1p_product(voxel, scale, weight, add.clone(), True)
            made.append((padded, cells, summed))
    finally:
        torch.set_num_threads(kept)
    (one, cells_1, sums_1), (many, cells_n, sums_n) = made
    assert torch.equal(one, many)
    assert cells_1 is not None and cells_n is not None
    for name in ('pointers', 'columns', 'values'):
        np.testing.assert_array_equal(getattr(cells_n, name), getattr(cells_1, name))
    assert torch.equal(sums_n, sums_1)


def test_event_cells_are_used_only_for_their_own_tensor_and_not_past_the_sparse_limit() -> None:
    voxel, other = _sparse_voxel(10, 12, seed=1), _sparse_voxel(10, 12, seed=2)
    blurry = torch.rand(1, 1, 10, 12)
    weight, add = torch.randn(8, 4 * 26), torch.randn(1, 5, 6, 8)
    with torch.inference_mode():
        _, cells = layout_cpu.pooled_input_and_cells(blurry, voxel, 2, 8)
        assert not cells.belong_to(other, 2) and not cells.belong_to(voxel, 4)
        expected = layout_cpu.sparse_log1p_product(other, 2, weight, add.clone(), False)
        got = layout_cpu.sparse_log1p_product(other, 2, weight, add.clone(), False, cells)
        assert torch.equal(got, expected)
        dense = _sparse_voxel(10, 12, density=1.0)
        padded, none = layout_cpu.pooled_input_and_cells(blurry, dense, 2, 8)
        assert none is None  # above SPARSE_LIMIT: the head takes the dense path
        assert torch.equal(padded, layout_cpu.pooled_backbone_input(blurry, dense, 2, 8))
        # backbone_scale 1 (`default`): the input laid out, no cells (its head reads no cells)
        assert layout_cpu.pooled_input_and_cells(blurry, voxel, 1, 8)[1] is None


@pytest.mark.parametrize('relu', [False, True])
def test_the_sparse_product_equals_the_dense_gemm_over_the_laid_out_cells(relu) -> None:
    voxel = _sparse_voxel(13, 21)
    weight = torch.randn(12, 4 * 26)
    add = torch.randn(1, 7, 11, 12)
    with torch.inference_mode():
        expected = space_to_depth_last(voxel, 2, 'constant').log1p() @ weight.T + add
        expected = expected.relu() if relu else expected
        got = layout_cpu.sparse_log1p_product(voxel, 2, weight, add.clone(), relu)
    torch.testing.assert_close(got, expected, atol=1e-5, rtol=1e-5)


def test_a_dense_window_or_a_tensor_in_another_layout_takes_the_torch_path() -> None:
    dense = _sparse_voxel(10, 10, density=1.0)
    weight, add = torch.randn(8, 4 * 26), torch.zeros(1, 5, 5, 8)
    with torch.inference_mode():
        assert layout_cpu.sparse_log1p_product(dense, 2, weight, add, False) is None
        contiguous = _sparse_voxel(10, 10).contiguous()
        assert layout_cpu.space_to_depth_log1p(contiguous, 2) is None
        assert layout_cpu.pooled_backbone_input(torch.rand(1, 1, 10, 10), contiguous, 2, 8) is None
    # autograd (training) never takes the compiled passes
    assert layout_cpu.space_to_depth_log1p(_sparse_voxel(10, 10), 2) is None


@pytest.mark.parametrize('size', [(64, 80), (45, 61)])
@pytest.mark.parametrize('density', [0.05, 0.6])
def test_the_fast_network_gives_the_same_cells_on_either_path(size, density) -> None:
    torch.manual_seed(0)
    net = DeblurSRNet(ModelConfig.preset('fast')).eval()
    with torch.no_grad():  # a head that is not the zero identity at init
        net.head.out.weight.normal_(0.0, 0.05)
    blurry = torch.rand(1, 1, *size)
    voxel = _sparse_voxel(*size, density=density, seed=3)
    with torch.inference_mode():
        compiled = net.predict_cells(blurry, voxel)
        reference = net.predict_cells(blurry, voxel.contiguous())
    assert compiled.shape == reference.shape
    np.testing.assert_allclose(compiled.numpy(), reference.numpy(), atol=2e-5, rtol=1e-4)


def _random_events(h: int, w: int, n: int, seed: int, t1: int = 1_000_000):
    """``n`` time-sorted events over an h x w sensor in [0, t1], both polarities, some pixels
    hit several times, the exposure's ends included."""
    rng = np.random.default_rng(seed)
    t = np.sort(rng.integers(0, t1 + 1, n))
    if n >= 2:
        t[0], t[-1] = 0, t1
    hot = rng.integers(0, h * w, max(1, n // 4))  # a quarter of the pixels get most events
    pixel = np.where(rng.random(n) < 0.7, rng.choice(hot, n), rng.integers(0, h * w, n))
    return make_events(t, pixel % w, pixel // w, np.where(rng.random(n) < 0.5, 1, -1))


def _binned_and_tensor(events, h, w, mode, scale, factors):
    """The window binned by band of ``scale`` rows and, from a second Voxelizer, as the scaled
    channels-last tensor the Deblurrer would make of it."""
    binned = bin_events(events, 0, 1_000_000, scale.bit_length() - 1, h, w, 13, mode)
    grid = Voxelizer(h, w, 13, mode, channels_last=True)(events, 0, 1_000_000, checked=True)
    tensor = torch.from_numpy(grid.transpose(1, 2, 0).copy()).unsqueeze(0).permute(0, 3, 1, 2)
    if factors is not None:
        binned = binned.scaled(factors)
        voxel_cpu.scale_channels(tensor[0].permute(1, 2, 0).numpy().reshape(h * w, 26), factors)
    return binned, tensor


@pytest.mark.parametrize('threads', [1, 3])
@pytest.mark.parametrize('mode', ['bilinear', 'count'])
@pytest.mark.parametrize(
    ('size', 'scale', 'events'), [((16, 16), 2, 300), ((37, 53), 2, 2000), ((70, 90), 4, 4000)]
)
@pytest.mark.parametrize('scaled', [False, True])
def test_binned_events_give_the_tensors_pooled_input_and_cells_bit_for_bit(
    size, scale, events, mode, threads, scaled
) -> None:
    # the pass that adds a band's events up in the cache and visits only the marked pixels and
    # channels (layout_cpu._binned_kernel) against the pooling pass over the written tensor
    h, w = size
    window = _random_events(h, w, events, seed=events + scale)
    factors = np.tile(np.array([1.3, 0.7], np.float32), 13) if scaled else None
    binned, tensor = _binned_and_tensor(window, h, w, mode, scale, factors)
    blurry = torch.rand(1, 1, h, w)
    kept = torch.get_num_threads()
    try:
        torch.set_num_threads(threads)
        with torch.inference_mode():
            got, got_cells = layout_cpu.pooled_input_and_cells(blurry, binned, scale, 8)
            want, want_cells = layout_cpu.pooled_input_and_cells(blurry, tensor, scale, 8)
    finally:
        torch.set_num_threads(kept)
    assert torch.equal(got, want)
    assert got_cells is not None and want_cells is not None
    for name in ('pointers', 'columns', 'values'):
        np.testing.assert_array_equal(getattr(got_cells, name), getattr(want_cells, name))
    assert got_cells.belong_to(binned, scale) and got_cells.shape == (h, w, 26)
    # the head's product reads the binned events' own cells, and gives the tensor's sums
    weight, add = (
        torch.randn(8, scale * scale * 26),
        torch.randn(1, -(-h // scale), -(-w // scale), 8),
    )
    with torch.inference_mode():
        sums = layout_cpu.sparse_log1p_product(binned, scale, weight, add.clone(), True, got_cells)
        expected = layout_cpu.sparse_log1p_product(tensor, scale, weight, add.clone(), True)
    assert torch.equal(sums, expected)


def test_the_low_bit_table_indexes_every_channel_bit() -> None:
    for c in range(32):
        low = np.uint32(1 << c)
        index = int(
            np.uint32(np.uint64(low) * np.uint64(0x077CB531) & np.uint64(0xFFFFFFFF)) >> 27
        )
        assert layout_cpu._LOW_BIT[index] == c


def test_binned_events_the_pass_does_not_take_go_back_to_the_tensor() -> None:
    h, w = 20, 24
    window = _random_events(h, w, 500, seed=3)
    binned, tensor = _binned_and_tensor(window, h, w, 'bilinear', 2, None)
    blurry = torch.rand(1, 1, h, w)
    with torch.inference_mode():
        # another scale than the bands' rows: not this pass
        assert layout_cpu.pooled_input_and_cells(blurry, binned, 4, 8) is None
        # a frame of another size
        assert layout_cpu.pooled_input_and_cells(torch.rand(1, 1, h, w + 2), binned, 2, 8) is None
        # written out, they are the tensor
        assert torch.equal(binned.dense(), tensor)
        # too dense for the event cells: the pooled input still, no cells (the head then needs
        # the tensor: the network writes it out, test below)
        crowded = _random_events(h, w, 20 * h * w, seed=4)
        busy, busy_tensor = _binned_and_tensor(crowded, h, w, 'bilinear', 2, None)
        padded, cells = layout_cpu.pooled_input_and_cells(blurry, busy, 2, 8)
        assert cells is None
        assert torch.equal(padded, layout_cpu.pooled_backbone_input(blurry, busy_tensor, 2, 8))


@pytest.mark.parametrize('events', [800, 40_000])  # sparse, and too dense for the cells
def test_the_fast_network_gives_the_same_cells_from_binned_events_and_the_tensor(events) -> None:
    torch.manual_seed(0)
    net = DeblurSRNet(ModelConfig.preset('fast')).eval()
    with torch.no_grad():
        net.head.out.weight.normal_(0.0, 0.05)
    h, w = 45, 61
    window = _random_events(h, w, events, seed=9)
    factors = np.tile(np.array([1.1, 0.9], np.float32), 13)
    binned, tensor = _binned_and_tensor(window, h, w, 'bilinear', 2, factors)
    blurry = torch.rand(1, 1, h, w)
    with torch.inference_mode():
        got = net.predict_cells(blurry, binned)
        want = net.predict_cells(blurry, tensor)
    assert torch.equal(got, want)


@pytest.mark.parametrize('mode', ['bilinear', 'count'])
@pytest.mark.parametrize('scaled', [False, True])
@pytest.mark.parametrize(('size', 'multiple'), [((16, 16), 8), ((37, 53), 8)])
def test_binned_events_by_row_give_the_tensors_laid_out_input_at_scale_1(
    size, multiple, mode, scaled
) -> None:
    # `default`'s backbone input (scale 1): [blurry, log1p(events)] from the events binned by
    # row (layout_cpu._binned_laid_out_kernel) against the pass over the written tensor
    h, w = size
    window = _random_events(h, w, 6 * h * w, seed=h)
    factors = np.tile(np.array([1.3, 0.7], np.float32), 13) if scaled else None
    binned, tensor = _binned_and_tensor(window, h, w, mode, 1, factors)
    blurry = torch.rand(1, 1, h, w)
    with torch.inference_mode():
        got, got_cells = layout_cpu.pooled_input_and_cells(blurry, binned, 1, multiple)
        want, _ = layout_cpu.pooled_input_and_cells(blurry, tensor, 1, multiple)
    assert got_cells is None
    assert torch.equal(got, want)


def test_a_per_pixel_network_gives_the_same_cells_from_binned_events_and_the_tensor() -> None:
    cfg = ModelConfig(feature_dim=16, unet_widths=(8, 16), decoder_out=8, head_depth=1)
    torch.manual_seed(0)
    net = DeblurSRNet(cfg).eval()
    with torch.no_grad():
        net.head.out.weight.normal_(0.0, 0.05)
    h, w = 30, 41
    window = _random_events(h, w, 3000, seed=2)
    factors = np.tile(np.array([1.1, 0.9], np.float32), 13)
    binned, tensor = _binned_and_tensor(window, h, w, 'bilinear', 1, factors)
    blurry = torch.rand(1, 1, h, w)
    skipping = DeblurSRNet(cfg.replace(input_skip=True)).eval()
    with torch.inference_mode():
        got = net.predict_cells(blurry, binned)
        want = net.predict_cells(blurry, tensor)
        # with an input skip the network reads the tensor: it writes the binned events out
        torch.testing.assert_close(
            skipping.predict_cells(blurry, binned), skipping.predict_cells(blurry, tensor)
        )
    assert torch.equal(got, want)
