"""Domain randomization: procedural scenes, per-sample sensors, and the shards they fill."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from deblursr_core.data import DeblurDataset, SampleConfig, generate_split, read_shard
from deblursr_core.data.procedural import dead_leaves
from deblursr_core.data.randomize import Randomization, draw_sample
from deblursr_core.data.sources import load_source, sources_for_split
from deblursr_core.errors import ConfigError, InputError


def test_a_dead_leaves_image_is_a_pure_function_of_its_seed() -> None:
    a, b, other = dead_leaves(3, size=96), dead_leaves(3, size=96), dead_leaves(4, size=96)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, other)
    assert a.dtype == np.float32 and a.shape == (96, 96) and 0.0 <= a.min() <= a.max() <= 1.0
    # occlusions at every scale: many distinct grey levels and many edges, not a flat image
    assert len(np.unique(np.round(a, 2))) > 20
    edges = np.abs(np.diff(a, axis=1)) > 0.05
    assert 0.01 < edges.mean() < 0.5


def test_procedural_sources_load_by_name_and_bad_names_are_named() -> None:
    image = load_source('deadleaves:7')
    assert image.shape == (512, 512) and not image.flags.writeable
    with pytest.raises(InputError, match='deadleaves:<integer seed>'):
        load_source('deadleaves:seven')


def test_the_evaluation_images_are_not_in_any_training_split() -> None:
    train = {s.name for s in sources_for_split('train', randomized=True)}
    held_out = {s.name for s in sources_for_split('eval')}
    assert held_out and not train & held_out
    assert any(name.startswith('mpl:') for name in held_out)
    for name in held_out:
        assert load_source(name).ndim == 2


def test_every_draw_stays_inside_its_ranges_and_on_differs_from_off() -> None:
    ranges = Randomization()
    rng = np.random.default_rng(0)
    base = SampleConfig()
    on_off_differ = 0
    for _ in range(200):
        cfg, background, objects = draw_sample(rng, base, ranges, ('camera.png',))
        s = cfg.sensor
        for c in (s.contrast_pos, s.contrast_neg):
            assert ranges.contrast[0] - 1e-9 <= c <= ranges.contrast[1] + 1e-9
        on_off_differ += abs(np.log(s.contrast_pos / s.contrast_neg)) > 0.05
        assert s.threshold_sigma <= 0.4 * min(s.contrast_pos, s.contrast_neg) + 1e-12
        assert 0 <= s.refractory_ns <= 2_000_000
        assert 0.01 <= s.noise_rate_hz <= 5.0
        assert 0.0 <= cfg.read_noise <= 0.03
        assert 1e-3 - 1e-9 <= cfg.exposure_ns / 1e9 <= 0.1 + 1e-9
        assert cfg.camera_speed[1] <= 100.0 and cfg.object_speed[1] <= 100.0
        assert background == 'camera.png' or background.startswith('deadleaves:')
        assert objects
    assert on_off_differ > 100  # most sensors have ON != OFF


def test_bad_ranges_are_named() -> None:
    with pytest.raises(ConfigError, match=r'Randomization\.contrast'):
        Randomization(contrast=(0.0, 0.5))
    with pytest.raises(ConfigError, match=r'Randomization\.noise_hz'):
        Randomization(noise_hz=(5.0, 1.0))
    with pytest.raises(ConfigError, match='unknown Randomization keys'):
        Randomization.from_dict({'thresholds': (0.1, 0.2)})


@pytest.fixture(scope='module')
def randomized_split(tmp_path_factory):
    out = tmp_path_factory.mktemp('rand') / 'train'
    cfg = SampleConfig(height=24, width=32, n_frames=4, internal_rate=3)
    ranges = dataclasses.replace(Randomization(), procedural_images=2, camera_px=(1.0, 8.0),
                                 object_px=(1.0, 8.0))  # fmt: skip
    generate_split(
        out, 'train', 4, cfg, seed=1, shard_size=2, progress=False, randomize=ranges,
        sizes=((24, 32), (28, 36)),
    )  # fmt: skip
    return out


def test_a_randomized_split_records_each_sample_s_sensor_and_its_shard_size(randomized_split):
    first, second = sorted(randomized_split.glob('shard_*.npz'))
    a, b = read_shard(first), read_shard(second)
    assert a[0]['blurry'].shape == (24, 32) and b[0]['blurry'].shape == (28, 36)
    contrasts = {tuple(np.round(s['contrast'], 6)) for s in a + b}
    assert len(contrasts) == 4  # every sample its own sensor


def test_the_dataset_scales_the_event_tensor_by_each_sample_s_thresholds(randomized_split):
    ds = DeblurDataset(randomized_split, bins=4, crop=(24, 32), threshold_reference=0.27)
    raw = DeblurDataset(randomized_split, bins=4, crop=(24, 32))
    rng = np.random.default_rng(0)
    item = ds.item(0, np.random.default_rng(0))
    plain = raw.item(0, rng)
    c_on, c_off = (float(v) for v in item['contrast'])
    np.testing.assert_allclose(item['thresholds'].numpy(), [c_on, c_off], rtol=1e-6)
    torch.testing.assert_close(item['voxel'][0::2], plain['voxel'][0::2] * (c_on / 0.27))
    torch.testing.assert_close(item['voxel'][1::2], plain['voxel'][1::2] * (c_off / 0.27))


def test_training_items_see_thresholds_with_an_estimate_s_error(randomized_split) -> None:
    ds = DeblurDataset(
        randomized_split, bins=4, crop=(24, 32), threshold_reference=0.27, threshold_jitter=True
    )
    rng = np.random.default_rng(3)
    told, true = [], []
    for _ in range(64):
        item = ds.item(0, rng)
        told.append(item['thresholds'].numpy())
        true.append(item['contrast'].numpy())
    ratio = np.log(np.array(told) / np.array(true))
    assert 0.02 < ratio.std() < 0.3  # off by a few to ~15 %, never wildly
    same = np.isclose(np.array(told)[:, 0], np.array(told)[:, 1])
    assert 0.2 < same.mean() < 0.8  # about half see one c for both polarities (like an estimate)


def test_items_can_be_told_their_samples_own_automatic_estimate(randomized_split) -> None:
    from deblursr_core.deblurrer import prepare_inputs
    from deblursr_core.errors import InputError
    from deblursr_core.threshold import estimate_thresholds

    ds = DeblurDataset(
        randomized_split,
        bins=4,
        crop=(24, 32),
        threshold_reference=0.27,
        threshold_jitter=True,
        told_thresholds='estimate',
    )
    s = ds.samples[1]
    frame, window, (t0, t1) = prepare_inputs(
        s['blurry'], s['events'], tuple(int(v) for v in s['exposure_ns'])
    )
    expected = np.asarray(estimate_thresholds(frame, window, t0, t1))
    rng = np.random.default_rng(5)
    told = np.array([ds.item(1, rng)['thresholds'].numpy() for _ in range(40)])
    is_estimate = np.all(np.isclose(told, expected, rtol=1e-6), axis=1)
    assert 0.2 < is_estimate.mean() < 0.8  # the automatic half: exactly the estimate
    calibrated = told[~is_estimate]
    true = ds.item(1, rng)['contrast'].numpy()
    assert np.all(np.abs(np.log(calibrated / true)) < 0.2)  # the rest: a calibration's error
    with pytest.raises(InputError, match='told_thresholds'):
        DeblurDataset(randomized_split, bins=4, told_thresholds='truth')
