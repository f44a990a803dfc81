"""The synthetic data set: deterministic for a seed, split by source image, the paper's protocol
(blurry = exposure mean, ground truth at sub-interval centres), and a Dataset whose crops and
flips keep
frames and events aligned."""

from __future__ import annotations

import numpy as np
import pytest

from deblursr_core.data import DeblurDataset, SampleConfig, generate_split, read_meta, read_shard
from deblursr_core.data.dataset import crop_events, flip_events
from deblursr_core.data.generate import generate_sample
from deblursr_core.data.scene import random_scene
from deblursr_core.data.sources import SOURCES, sources_for_split
from deblursr_core.data.synth import gt_times_ns, make_sample
from deblursr_core.errors import ConfigError, InputError
from deblursr_core.events import make_events, validate_events
from deblursr_core.sim import SimConfig

TINY = SampleConfig(height=24, width=32, n_frames=4, internal_rate=3, max_objects=1)


def test_train_and_test_splits_use_disjoint_source_images():
    train = {s.name for s in sources_for_split('train', randomized=True)}
    test = {s.name for s in sources_for_split('test')}
    held_out = {s.name for s in sources_for_split('eval')}  # the robustness grid's
    assert train and test and not train & test and not train & held_out
    assert train | test | held_out == {s.name for s in SOURCES}
    assert all(s.licence for s in SOURCES)


def test_same_seed_gives_identical_shards(tmp_path):
    a = generate_split(tmp_path / 'a', 'train', 3, TINY, seed=5, shard_size=2, progress=False)
    b = generate_split(tmp_path / 'b', 'train', 3, TINY, seed=5, shard_size=2, progress=False)
    c = generate_split(tmp_path / 'c', 'train', 3, TINY, seed=6, shard_size=2, progress=False)
    for name in ('shard_00000.npz', 'shard_00001.npz'):
        for sa, sb, sc in zip(
            read_shard(a / name), read_shard(b / name), read_shard(c / name), strict=True
        ):
            for key in ('blurry', 'sharp', 'gt_t_ns', 'exposure_ns', 'events'):
                assert np.array_equal(sa[key], sb[key]), key
            assert not np.array_equal(sa['events'], sc['events'])
    assert SampleConfig.from_dict(read_meta(a)['sample_config']) == TINY


def test_a_sample_depends_only_on_seed_split_and_index():
    direct = generate_sample('test', 2, 0, TINY)
    again = generate_sample('test', 2, 0, TINY)
    assert np.array_equal(direct['events'], again['events'])
    assert direct['source'] in {s.name for s in sources_for_split('test')}


def test_blurry_frame_is_the_exposure_mean_of_the_sharp_video():
    # Without read noise the blurry frame equals the mean of the rendered video; the 4 ground-truth
    # frames are a coarse sample of it, so they agree only roughly, the dense rendering exactly.
    cfg = SampleConfig(
        height=24, width=32, n_frames=4, internal_rate=3, read_noise=0.0, max_objects=1
    )
    rng = np.random.default_rng(0)
    scene = random_scene(rng, 24, 32, 'camera.png', ('chelsea.png',), 1)
    sample = make_sample(scene, cfg, rng)
    u = np.linspace(0.0, 1.0, 4 * 3 + 1)
    dense = np.stack([scene.render(float(x)) for x in u])
    mean = (dense[1:-1].sum(0) + 0.5 * (dense[0] + dense[-1])) / 12
    assert np.abs(sample['blurry'] / 255.0 - mean).max() <= 0.5 / 255 + 1e-6
    assert np.abs(sample['blurry'] / 255.0 - sample['sharp'].mean(0) / 255.0).mean() < 0.05


def test_ground_truth_sits_at_sub_interval_centres_inside_the_exposure():
    t = gt_times_ns(TINY)
    t0, t1 = TINY.t0_ns, TINY.t0_ns + TINY.exposure_ns
    tau = 2.0 * (t - t0) / (t1 - t0) - 1.0
    assert np.allclose(tau, [-0.75, -0.25, 0.25, 0.75], atol=1e-6)


def test_events_lie_in_the_exposure_and_the_image():
    sample = generate_sample('train', 0, 0, TINY)
    t0, t1 = sample['exposure_ns']
    ev = sample['events']
    validate_events(ev, 24, 32)
    assert len(ev) > 50 and ev['t'].min() >= t0 and ev['t'].max() <= t1


def test_noiseless_sensor_on_a_static_scene_gives_no_events():
    cfg = SampleConfig(
        height=24,
        width=32,
        n_frames=4,
        internal_rate=3,
        max_objects=0,
        camera_speed=(0.0, 0.0),
        sensor=SimConfig(),
    )
    rng = np.random.default_rng(1)
    scene = random_scene(rng, 24, 32, 'camera.png', (), 0, camera_speed=(0.0, 0.0))
    static = type(scene.background)(
        **{
            **scene.background.__dict__,
            'accel': (0.0, 0.0),
            'spin': 0.0,
            'log_scale_rate': 0.0,
            'perspective': (0.0, 0.0),
        }
    )
    sample = make_sample(type(scene)(24, 32, static, ()), cfg, rng)
    assert len(sample['events']) == 0


def test_any_height_and_width_work_including_odd_ones():
    cfg = SampleConfig(height=19, width=27, n_frames=3, internal_rate=2, hr_scale=2, max_objects=1)
    sample = generate_sample('train', 1, 0, cfg)
    assert sample['blurry'].shape == (19, 27)
    assert sample['sharp'].shape == (3, 19, 27)
    assert sample['sharp_hr'].shape == (3, 38, 54)


def test_crop_and_flip_keep_events_on_the_pixels_they_came_from():
    ev = make_events([1, 2, 3], [0, 5, 9], [1, 4, 7], [1, -1, 1])
    cropped = crop_events(ev, 2, 3, 5, 6)  # rows 2..6, cols 3..8
    assert cropped[['x', 'y']].tolist() == [(2, 2)]
    flipped = flip_events(ev, 8, 10, horizontal=True, vertical=True)
    assert flipped[['x', 'y']].tolist() == [(9, 6), (4, 3), (0, 0)]


def test_dataset_items_align_frames_voxel_and_time(tmp_path):
    split = generate_split(tmp_path / 's', 'test', 2, TINY, seed=0, progress=False)
    full = DeblurDataset(split)[0]
    assert full['voxel'].shape == (26, 24, 32)
    assert np.allclose(full['tau'].numpy(), [-0.75, -0.25, 0.25, 0.75], atol=1e-6)
    assert float(full['voxel'].sum()) == len(read_shard(split / 'shard_00000.npz')[0]['events'])
    ds = DeblurDataset(split, crop=(16, 16), augment=True, heuristic_segments=3)
    rng = np.random.default_rng(3)
    item = ds.item(0, rng)
    assert item['blurry'].shape == (1, 16, 16) and item['sharp'].shape == (4, 16, 16)
    assert item['keypoints'].shape == (4, 16, 16)
    # The same RNG state reproduces the same crop.
    again = ds.item(0, np.random.default_rng(3))
    assert all(np.array_equal(item[k], again[k]) for k in item)


def test_flipped_item_is_the_mirror_of_the_unflipped_one(tmp_path):
    split = generate_split(tmp_path / 's', 'test', 1, TINY, seed=0, progress=False)
    plain = DeblurDataset(split)[0]
    ds = DeblurDataset(split, augment=True)
    for seed in range(20):
        rng = np.random.default_rng(seed)
        h, v = rng.random() < 0.5, rng.random() < 0.5
        if h and not v:
            item = ds.item(0, np.random.default_rng(seed))
            assert np.array_equal(item['blurry'].numpy(), plain['blurry'].numpy()[..., ::-1])
            assert np.array_equal(item['voxel'].numpy(), plain['voxel'].numpy()[..., ::-1])
            return
    pytest.fail('no seed drew a horizontal-only flip')


def test_bad_requests_are_named(tmp_path):
    with pytest.raises(
        InputError, match=r"split must be one of \('train', 'test', 'eval'\), got 'val'"
    ):
        sources_for_split('val')
    with pytest.raises(ConfigError, match=r'sample size must be at least 8x8, got 4x32'):
        SampleConfig(height=4, width=32)
    with pytest.raises(
        ConfigError, match=r'camera_speed must be \(low, high\) pixels per exposure'
    ):
        SampleConfig(camera_speed=(30.0, 10.0))
    with pytest.raises(ConfigError, match=r'object_speed must be \(low, high\)'):
        SampleConfig(object_speed=(-1.0, 10.0))
    with pytest.raises(InputError, match=r'no shard_\*.npz in'):
        DeblurDataset(tmp_path)
    split = generate_split(tmp_path / 's', 'test', 1, TINY, seed=0, progress=False)
    with pytest.raises(InputError, match=r'crop \(30, 30\) is larger than the samples \(24, 32\)'):
        DeblurDataset(split, crop=(30, 30))
    with pytest.raises(InputError, match=r'has no high-resolution ground truth'):
        DeblurDataset(split, hr=True)


def test_the_plain_train_split_keeps_its_nine_photographs() -> None:
    """Photographs added for randomized splits do not change what the plain split makes."""
    plain = {s.name for s in sources_for_split('train')}
    randomized = {s.name for s in sources_for_split('train', randomized=True)}
    assert len(plain) == 9 and plain < randomized


def test_luma_is_rounded_the_same_as_one_float32_operation_at_a_time() -> None:
    # The vectorized luma must give the bits of IEEE float32 multiplies and adds done one by one
    # (no fused multiply-add, no BLAS): those are the same on every CPU.
    from deblursr_core.data.sources import LUMA_WEIGHTS, rgb_to_luma

    rgba = np.random.default_rng(0).random((7, 9, 4)).astype(np.float32)
    luma = rgb_to_luma(rgba)
    wr, wg, wb = (np.float32(w) for w in LUMA_WEIGHTS)
    for (y, x), value in np.ndenumerate(luma):
        r, g, b = (np.float32(v) for v in rgba[y, x, :3])
        expected = np.float32(np.float32(wr * r) + np.float32(wg * g)) + np.float32(wb * b)
        assert value.tobytes() == np.float32(expected).tobytes()
    assert luma.dtype == np.float32 and luma.shape == (7, 9)


def test_the_dataset_command_sets_the_motion_range(tmp_path) -> None:
    from deblursr_core.cli import main

    argv = ['dataset', '--out', str(tmp_path), '--train', '1', '--test', '0', '--height', '24',
            '--width', '32', '--frames', '3', '--camera-speed', '40', '60', '--object-speed',
            '0', '5']  # fmt: skip
    assert main(argv) == 0
    cfg = read_meta(tmp_path / 'train')['sample_config']
    assert cfg['camera_speed'] == [40.0, 60.0] and cfg['object_speed'] == [0.0, 5.0]
    assert main(argv[:-6]) == 0  # without them: the defaults
    cfg = read_meta(tmp_path / 'train')['sample_config']
    assert tuple(cfg['camera_speed']) == SampleConfig().camera_speed


@pytest.mark.parametrize('randomized', [False, True])
def test_super_resolution_samples_simulate_the_low_resolution_sensor_of_the_same_scene(
    randomized,
):
    import dataclasses

    from deblursr_core.data.randomize import Randomization

    ranges = Randomization() if randomized else None
    cfg = SampleConfig(height=20, width=24, n_frames=3, internal_rate=3, max_objects=1)
    plain = generate_sample('train', 5, 0, cfg, ranges)
    sr = generate_sample('train', 5, 0, dataclasses.replace(cfg, hr_scale=2), ranges)
    # The events and the blurry frame are the low-resolution sensor's own simulation: exactly
    # those of the same sample without high-resolution truth, on the 20 x 24 pixel grid (not an
    # event stream of the high-resolution frames, downsampled).
    assert len(sr['events']) > 0
    assert np.array_equal(sr['events'], plain['events'])
    assert np.array_equal(sr['blurry'], plain['blurry'])
    assert np.array_equal(sr['sharp'], plain['sharp'])
    assert sr['events']['x'].max() < 24 and sr['events']['y'].max() < 20
    assert np.array_equal(sr['contrast'], plain['contrast'])
    # The high-resolution truth is the same scene at the same times: its 2 x 2 means are the
    # low-resolution frames, up to the rendering's interpolation and 8-bit rounding (a few
    # levels); shifted by one pixel they are not.
    assert sr['sharp_hr'].shape == (3, 40, 48) and 'sharp_hr' not in plain
    down = sr['sharp_hr'].astype(np.float64).reshape(3, 20, 2, 24, 2).mean((2, 4))
    error = np.abs(down - sr['sharp']).mean()
    assert error < 3.0
    assert np.abs(down[:, :, 1:] - sr['sharp'][:, :, :-1]).mean() > 2 * error
    # ... and it holds detail the low-resolution frames do not
    up = np.repeat(np.repeat(sr['sharp'].astype(np.float64), 2, 1), 2, 2)
    assert np.abs(up - sr['sharp_hr']).mean() > 2 * error


def test_a_super_resolution_split_trains_on_aligned_low_and_high_resolution_crops(tmp_path):
    import dataclasses

    cfg = dataclasses.replace(TINY, hr_scale=2)
    split = generate_split(tmp_path / 's', 'train', 2, cfg, seed=0, progress=False)
    ds = DeblurDataset(split, crop=(8, 12), augment=True, hr=True)
    assert ds.hr_scale == 2
    item = ds.item(1, np.random.default_rng(4))
    assert item['sharp_hr'].shape == (4, 16, 24) and item['sharp'].shape == (4, 8, 12)
    down = item['sharp_hr'].reshape(4, 8, 2, 12, 2).mean((2, 4))
    error = float((down - item['sharp']).abs().mean())
    assert error < 3.0 / 255  # the same crop and flips, up to the rendering's interpolation
    assert float((down[..., 1:] - item['sharp'][..., :-1]).abs().mean()) > 2 * error
