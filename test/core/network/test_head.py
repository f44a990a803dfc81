"""The per-pixel head's row-wise CPU inference (head.py) against the whole-frame path that
training runs."""

from __future__ import annotations

import pytest
import torch

from deblursr_core.errors import InputError
from deblursr_core.network import coordinate_grid
from deblursr_core.network import head as head_module
from deblursr_core.network.head import PixelHead, padded_width


def _head(dim: int = 16, out: int = 30, depth: int = 2, seed: int = 0) -> PixelHead:
    torch.manual_seed(seed)
    head = PixelHead(dim, out, depth)
    for p in head.parameters():  # the zero-initialized layers too: every weight matters
        torch.nn.init.normal_(p, std=0.3)
    return head.eval()


def _inputs(batch: int, dim: int, h: int, w: int, coords_batch: int = 1, skip: bool = False):
    g = torch.Generator().manual_seed(1)
    features = torch.randn(batch, dim, h, w, generator=g)
    coords = torch.randn(coords_batch, 2, h, w, generator=g)
    extra = torch.randn(batch, dim, h, w, generator=g) if skip else None
    return features, coords, extra


def _whole_frame(head: PixelHead, *args, **kwargs) -> torch.Tensor:
    with torch.no_grad(), torch.autocast('cpu', enabled=False):
        # grad enabled with a parameter requiring it: the training path
        with torch.enable_grad():
            return head(*args, **kwargs).detach()


@pytest.mark.parametrize('zero_coords', [False, True])  # True: the grids coincide (scale 1)
@pytest.mark.parametrize('planes', [False, True])
@pytest.mark.parametrize(
    ('batch', 'coords_batch', 'skip', 'h', 'w', 'rows'),
    [
        (1, 1, False, 13, 11, 5),
        (2, 1, True, 9, 7, 1),
        (2, 2, False, 6, 5, 100),
        (1, 1, True, 1, 1, 1),
    ],
)
def test_row_wise_inference_equals_the_training_path(
    monkeypatch, planes, batch, coords_batch, skip, h, w, rows, zero_coords
) -> None:
    # chunks of `rows` rows (the last one short), coordinates broadcast or per sample
    monkeypatch.setattr(head_module, 'ROW_PIXELS', rows * w)
    head = _head()
    features, coords, extra = _inputs(batch, 16, h, w, coords_batch, skip)
    if zero_coords:
        coords = coordinate_grid((h, w), (h, w), features).expand(coords_batch, -1, -1, -1)
        assert not coords.any()
    expected = _whole_frame(head, features, coords, extra, planes=planes)
    with torch.inference_mode():
        got = head(features, coords, extra, planes=planes)
    assert got.shape == expected.shape
    torch.testing.assert_close(got, expected, rtol=1e-5, atol=1e-5)


def test_row_wise_inference_fills_a_given_output_buffer() -> None:
    head = _head()
    features, coords, _ = _inputs(1, 16, 8, 9)
    out = torch.full((1, 8, 9, padded_width(30)), float('nan'))
    with torch.inference_mode():
        got = head(features, coords, out=out)
    assert got.data_ptr() == out.data_ptr()
    torch.testing.assert_close(got, _whole_frame(head, features, coords), rtol=1e-5, atol=1e-5)
    with torch.inference_mode(), pytest.raises(InputError, match='out must be'):
        head(features, coords, out=torch.empty(1, 8, 9, 30))


def test_row_wise_inference_follows_weight_changes() -> None:
    head = _head()
    features, coords, _ = _inputs(1, 16, 5, 6)
    with torch.inference_mode():
        before = head(features, coords)
    with torch.no_grad():
        head.out.weight.mul_(2.0)
        head.blocks[0].fc1.bias.add_(0.5)
    with torch.inference_mode():
        after = head(features, coords)
    torch.testing.assert_close(after, _whole_frame(head, features, coords), rtol=1e-5, atol=1e-5)
    assert not torch.allclose(before, after)
