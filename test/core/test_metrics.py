from __future__ import annotations

import numpy as np
import pytest
from skimage.metrics import normalized_root_mse, peak_signal_noise_ratio, structural_similarity

from deblursr_core.errors import InputError
from deblursr_core.metrics import frame_metrics, paper_mse, psnr, ssim, to_uint8


def _pair(seed: int, shape=(37, 53)):
    rng = np.random.default_rng(seed)
    gt = rng.random(shape, dtype=np.float32)
    gt = (gt + np.roll(gt, 1, 0) + np.roll(gt, 1, 1)) / 3  # some structure
    pred = np.clip(gt + rng.normal(0, 0.05, shape), 0, 1).astype(np.float32)
    return gt, pred


@pytest.mark.parametrize('seed', [0, 1, 2])
def test_metrics_equal_scikit_image_on_the_uint8_protocol(seed: int) -> None:
    gt, pred = _pair(seed)
    a, b = (gt * 255).astype(np.uint8), (pred * 255).astype(np.uint8)
    assert psnr(gt, pred) == pytest.approx(peak_signal_noise_ratio(a, b, data_range=255), abs=1e-9)
    assert ssim(gt, pred) == pytest.approx(structural_similarity(a, b, data_range=255), abs=1e-9)
    assert paper_mse(gt, pred) == pytest.approx(normalized_root_mse(a, b), abs=1e-12)


def test_uint8_conversion_truncates_like_the_authors() -> None:
    np.testing.assert_array_equal(
        to_uint8(np.array([0.0, 0.5, 0.999, 1.0, 1.2, -0.1])), [0, 127, 254, 255, 255, 0]
    )


def test_frame_metrics_are_per_frame() -> None:
    pairs = [_pair(s) for s in range(3)]
    gt = np.stack([p[0] for p in pairs])
    pred = np.stack([p[1] for p in pairs])
    pred[1] = gt[1]
    result = frame_metrics(gt, pred)
    assert set(result) == {'psnr', 'ssim', 'mse'} and result['psnr'].shape == (3,)
    assert result['psnr'][1] == np.inf and result['ssim'][1] == pytest.approx(1.0)
    assert result['mse'][1] == 0.0
    assert result['psnr'][0] == pytest.approx(psnr(gt[0], pred[0]))


def test_metrics_reject_mismatched_shapes() -> None:
    with pytest.raises(
        InputError, match=r'two \(H, W\) frames of one shape, got \(8, 8\) and \(8, 9\)'
    ):
        psnr(np.zeros((8, 8)), np.zeros((8, 9)))
    with pytest.raises(InputError, match=r'stacks must be \(N, H, W\)'):
        frame_metrics(np.zeros((8, 8)), np.zeros((8, 8)))
