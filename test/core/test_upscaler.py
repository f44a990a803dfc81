"""The single-image upscaler (the super-resolution sanity row): bicubic at initialization, a
short training run on a tiny x4 split that lowers its error, the checkpoint round trip, and its
input checks."""

from __future__ import annotations

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from deblursr_core.data import SampleConfig, generate_split
from deblursr_core.errors import ConfigError, InputError
from deblursr_core.upscaler import Upscaler, load_upscaler, train_upscaler, upscale_frames


@pytest.fixture(scope='module')
def sr_split(tmp_path_factory):
    cfg = SampleConfig(height=16, width=24, n_frames=4, internal_rate=3, hr_scale=4, max_objects=2)
    return generate_split(tmp_path_factory.mktemp('up') / 'train', 'train', 3, cfg, progress=False)


def test_an_untrained_upscaler_is_bicubic_and_the_output_grid_is_scale_times_the_input() -> None:
    frames = np.random.default_rng(0).random((3, 10, 14), np.float32)
    up = upscale_frames(Upscaler(4), frames)
    assert up.shape == (3, 40, 56) and up.dtype == np.float32
    bicubic = F.interpolate(torch.from_numpy(frames)[:, None], scale_factor=4, mode='bicubic')
    np.testing.assert_allclose(up, bicubic[:, 0].clamp(0, 1).numpy(), atol=1e-6)


def test_training_lowers_the_error_against_bicubic_and_the_checkpoint_loads(sr_split, tmp_path):
    from deblursr_core.data.shards import list_shards, read_shard

    meta = train_upscaler(sr_split, tmp_path / 'up.pt', steps=150, batch_size=8, crop=8, lr=3e-3)
    assert meta['frames'] == 12 and meta['steps'] == 150
    net = load_upscaler(tmp_path / 'up.pt')
    assert net.scale == 4 and net.meta['data'] == str(sr_split)
    samples = [s for shard in list_shards(sr_split) for s in read_shard(shard)]
    low = np.concatenate([s['sharp'] for s in samples]).astype(np.float32) / 255
    high = np.concatenate([s['sharp_hr'] for s in samples]).astype(np.float32) / 255
    learned = np.mean((upscale_frames(net, low) - high) ** 2)
    bicubic = np.mean((upscale_frames(Upscaler(4), low) - high) ** 2)
    assert learned < bicubic
    assert (tmp_path / 'up.log.csv').read_text().startswith('step,loss,elapsed_s')


def test_bad_settings_and_inputs_are_clear_errors(sr_split, tmp_path) -> None:
    with pytest.raises(ConfigError, match='scale must be an integer >= 2'):
        Upscaler(1)
    with pytest.raises(InputError, match=r'takes \(B, 1, H, W\) frames'):
        Upscaler(2)(torch.zeros(1, 3, 8, 8))
    with pytest.raises(ConfigError, match='crop 64 is larger than the frames'):
        train_upscaler(sr_split, tmp_path / 'x.pt', steps=1, crop=64)
    with pytest.raises(InputError, match='no upscaler checkpoint'):
        load_upscaler(tmp_path / 'missing.pt')
    torch.save({'format': 'something else'}, tmp_path / 'other.pt')
    with pytest.raises(InputError, match='is not an upscaler checkpoint'):
        load_upscaler(tmp_path / 'other.pt')


def test_with_an_input_model_it_trains_on_that_model_s_deblurred_frames(sr_split, tmp_path):
    from deblursr_core import Deblurrer
    from deblursr_core.data.shards import list_shards, read_shard
    from deblursr_core.upscaler import _frame_pairs

    fast = Deblurrer.load('fast')
    low, high, scale = _frame_pairs(sr_split, fast)
    sample = read_shard(list_shards(sr_split)[0])[0]
    exposure = tuple(int(t) for t in sample['exposure_ns'])
    expected = fast.deblur(sample['blurry'] / 255.0, sample['events'], exposure, sample['gt_t_ns'])
    np.testing.assert_allclose(low[:4], expected, atol=1e-6)
    assert scale == 4 and high.shape[0] == low.shape[0] == 12
    meta = train_upscaler(sr_split, tmp_path / 'up.pt', steps=2, crop=8, input_model='fast')
    assert meta['input_model'] == 'fast'
