"""The contrast threshold as a model input: checks, the event-tensor scaling, the Deblurrer."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from deblursr_core import Deblurrer
from deblursr_core.contrast import ThresholdTracker, check_thresholds, scale_event_tensor
from deblursr_core.errors import ConfigError, InputError
from deblursr_core.network import DeblurSRNet, ModelConfig

REFERENCE = 0.27
TINY = ModelConfig(feature_dim=16, unet_widths=(8, 16), decoder_out=8, head_depth=1)


@pytest.mark.parametrize(
    ('spec', 'expected'),
    [(None, None), (0.2, (0.2, 0.2)), ((0.2, 0.3), (0.2, 0.3)), ([0.25], (0.25, 0.25))],
)
def test_a_threshold_is_none_one_number_or_an_on_off_pair(spec, expected) -> None:
    assert check_thresholds(spec) == expected


@pytest.mark.parametrize(
    ('spec', 'message'),
    [
        (0.0, 'positive finite'),
        (-0.1, 'positive finite'),
        (float('nan'), 'positive finite'),
        (float('inf'), 'positive finite'),
        (True, 'must be a number'),
        ('0.2', 'must be a number'),
        ((0.2, 0.3, 0.4), 'one threshold or two'),
        ((0.2, -1.0), r'\(off\) must be a positive'),
    ],
)
def test_a_bad_threshold_is_named(spec, message) -> None:
    with pytest.raises(InputError, match=message):
        check_thresholds(spec)


def test_on_channels_scale_by_c_on_and_off_channels_by_c_off() -> None:
    voxel = torch.ones(4, 3, 5)  # bins = 2: [bin0+, bin0-, bin1+, bin1-]
    scale_event_tensor(voxel, (0.54, 0.135), REFERENCE)
    np.testing.assert_allclose(voxel[0::2].numpy(), 2.0, rtol=1e-6)
    np.testing.assert_allclose(voxel[1::2].numpy(), 0.5, rtol=1e-6)


@pytest.mark.parametrize('threads', [1, 2])
@pytest.mark.parametrize('pair', [(0.54, 0.135), (0.3, 0.3)])
def test_the_channels_last_inference_tensor_scales_like_the_torch_multiply(pair, threads) -> None:
    # (1, 2m, H, W) channels-last on the CPU (the Deblurrer's): the compiled pass, in bands of
    # pixels at 2 threads; the same products as torch's multiply per channel
    g = torch.Generator().manual_seed(0)
    voxel = (torch.rand(1, 26, 70, 90, generator=g) * 4).contiguous(
        memory_format=torch.channels_last
    )
    factors = torch.tensor(pair * 13, dtype=torch.float32) / torch.tensor(REFERENCE)
    expected = voxel * factors.view(1, -1, 1, 1)
    kept = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        with torch.inference_mode():
            got = scale_event_tensor(voxel, pair, REFERENCE)
    finally:
        torch.set_num_threads(kept)
    assert got is voxel
    torch.testing.assert_close(got, expected, rtol=1e-6, atol=0)


def test_a_batch_scales_each_sample_by_its_own_pair() -> None:
    voxel = torch.ones(2, 4, 3, 5)
    scale_event_tensor(voxel, torch.tensor([[0.27, 0.54], [0.135, 0.27]]), REFERENCE)
    np.testing.assert_allclose(voxel[0, 0::2].numpy(), 1.0, rtol=1e-6)
    np.testing.assert_allclose(voxel[0, 1::2].numpy(), 2.0, rtol=1e-6)
    np.testing.assert_allclose(voxel[1, 0::2].numpy(), 0.5, rtol=1e-6)
    with pytest.raises(InputError, match=r'thresholds must be \(B, 2\)'):
        scale_event_tensor(voxel, torch.ones(3, 2), REFERENCE)


def test_the_reference_is_checked_by_the_model_config() -> None:
    with pytest.raises(ConfigError, match='threshold_reference'):
        ModelConfig(threshold_reference=-0.1)
    assert ModelConfig(threshold_reference=0.27).threshold_reference == 0.27


def _threshold_model() -> tuple[DeblurSRNet, ModelConfig]:
    cfg = TINY.replace(threshold_reference=REFERENCE)
    net = DeblurSRNet(cfg)
    with torch.no_grad():
        net.head.out.weight.normal_(0, 0.05)
    return net, cfg


def test_twice_the_threshold_reads_like_twice_the_events(scene) -> None:
    """c / reference multiplies the event tensor: the events told to be steps of 2c render as
    the same events repeated twice told to be steps of c."""
    net, cfg = _threshold_model()
    d = Deblurrer.from_model(net, cfg)
    ts = np.linspace(*scene.exposure, 5).astype(np.int64)
    doubled = np.sort(np.concatenate([scene.events, scene.events]), order='t', kind='stable')
    once = d.deblur(scene.blurry, scene.events, scene.exposure, ts, contrast_threshold=0.4)
    twice = d.deblur(scene.blurry, doubled, scene.exposure, ts, contrast_threshold=0.2)
    np.testing.assert_allclose(once, twice, atol=2e-5)
    different = d.deblur(scene.blurry, scene.events, scene.exposure, ts, contrast_threshold=0.2)
    assert np.abs(different - once).max() > 1e-3  # the threshold does reach the network


def test_the_last_threshold_says_where_it_came_from(scene) -> None:
    net, cfg = _threshold_model()
    ts = np.array(scene.exposure, dtype=np.int64)
    d = Deblurrer.from_model(net, cfg, contrast_threshold=(0.2, 0.3))
    d.deblur(scene.blurry, scene.events, scene.exposure, ts)
    assert d.last_threshold == {'on': 0.2, 'off': 0.3, 'source': 'given'}
    d.deblur(scene.blurry, scene.events, scene.exposure, ts, contrast_threshold=0.25)
    assert d.last_threshold == {'on': 0.25, 'off': 0.25, 'source': 'given'}
    auto = Deblurrer.from_model(net, cfg)
    auto.deblur(scene.blurry, scene.events, scene.exposure, ts)
    assert auto.last_threshold['source'] == 'estimated'
    assert auto.last_threshold['on'] == pytest.approx(scene.c, rel=0.25)  # the scene's true c
    raw = Deblurrer.from_model(DeblurSRNet(TINY), TINY)
    raw.deblur(scene.blurry, scene.events, scene.exposure, ts, contrast_threshold=0.2)
    assert raw.last_threshold['source'] == 'unused'  # a model on raw counts ignores it


def test_a_bad_threshold_from_the_caller_is_an_input_error(scene) -> None:
    net, cfg = _threshold_model()
    d = Deblurrer.from_model(net, cfg)
    ts = np.array(scene.exposure, dtype=np.int64)
    with pytest.raises(InputError, match='contrast_threshold must be a positive'):
        d.deblur(scene.blurry, scene.events, scene.exposure, ts, contrast_threshold=0.0)
    with pytest.raises(InputError, match='contrast_threshold must be a positive'):
        Deblurrer.from_model(net, cfg, contrast_threshold=float('nan'))


def test_the_tracker_smooths_log_c_and_ignores_windows_without_motion() -> None:
    tracker = ThresholdTracker(smoothing=0.5, min_events=10)
    assert tracker.update(0.2, n_events=100) == pytest.approx(0.2)
    assert tracker.update(0.8, n_events=100) == pytest.approx(0.4)  # geometric halfway
    assert tracker.update(5.0, n_events=3) == pytest.approx(0.4)  # too few events: unchanged
    tracker.reset()
    assert tracker.value is None and tracker.update(0.3, 100) == pytest.approx(0.3)
    fresh = ThresholdTracker(0.5, min_events=10)
    assert fresh.update(0.3, n_events=1) == pytest.approx(0.3)  # used, not remembered
    assert fresh.value is None and fresh.update(0.6, 100) == pytest.approx(0.6)
    for bad in (1.0, -0.1, True):
        with pytest.raises(InputError, match='threshold smoothing'):
            ThresholdTracker(bad)


def test_the_tracker_smooths_each_polarity_and_returns_what_it_was_given() -> None:
    tracker = ThresholdTracker(smoothing=0.5, min_events=10)
    assert tracker.update((0.1, 0.4), n_events=100) == pytest.approx((0.1, 0.4))
    assert tracker.update((0.4, 0.1), n_events=100) == pytest.approx((0.2, 0.2))
    assert tracker.value == pytest.approx(0.2)
    assert tracker.update(0.8, n_events=100) == pytest.approx(0.4)  # one c: the geometric mean
    with pytest.raises(InputError, match='threshold estimate'):
        tracker.update((0.2, -0.1), n_events=100)


def test_a_deblurrer_smooths_its_estimates_over_windows(scene) -> None:
    net, cfg = _threshold_model()
    ts = np.array(scene.exposure, dtype=np.int64)
    d = Deblurrer.from_model(net, cfg, threshold_smoothing=0.9)
    d.threshold_tracker.update(0.1, 10_000)  # a history far from the scene's c
    d.deblur(scene.blurry, scene.events, scene.exposure, ts)
    used = d.last_threshold
    assert used['source'] == 'estimated'
    on, off = used['estimate']
    assert np.sqrt(on * off) == pytest.approx(scene.c, rel=0.25)
    assert 0.1 < used['on'] < on and 0.1 < used['off'] < off  # pulled toward the history


def test_the_tracker_estimates_every_nth_window_once_it_holds_a_value() -> None:
    tracker = ThresholdTracker(smoothing=0.5, min_events=10, interval=3)
    assert tracker.due()  # nothing held yet
    tracker.update(0.2, n_events=1)  # too few events: still nothing held
    assert tracker.due()
    tracker.update(0.2, n_events=100)
    assert not tracker.due()
    assert tracker.hold() == pytest.approx((0.2, 0.2))
    assert not tracker.due()
    tracker.hold()
    assert tracker.due()  # the third window since the estimate
    tracker.update(0.8, n_events=100)
    assert not tracker.due() and tracker.hold() == pytest.approx((0.4, 0.4))
    tracker.reset()
    assert tracker.due()
    with pytest.raises(InputError, match='no threshold to hold'):
        tracker.hold()
    assert ThresholdTracker(interval=1).due() and ThresholdTracker(interval=1).due()
    for bad in (0, -2, 1.5, True):
        with pytest.raises(InputError, match='threshold interval'):
            ThresholdTracker(interval=bad)


def test_a_deblurrer_with_an_interval_estimates_only_every_nth_window(scene, monkeypatch) -> None:
    import deblursr_core.deblurrer as deblurrer_module

    calls = []
    real = deblurrer_module.estimate_thresholds

    def counted(*args, **kwargs):
        calls.append(1)
        return real(*args, **kwargs)

    monkeypatch.setattr(deblurrer_module, 'estimate_thresholds', counted)
    net, cfg = _threshold_model()
    ts = np.array(scene.exposure, dtype=np.int64)
    d = Deblurrer.from_model(net, cfg, threshold_smoothing=0.5, threshold_interval=2)
    sources = []
    for _ in range(4):
        d.deblur(scene.blurry, scene.events, scene.exposure, ts)
        sources.append('estimate' in d.last_threshold)
    assert len(calls) == 2 and sources == [True, False, True, False]
    held = d.last_threshold
    assert held['source'] == 'estimated'
    assert (held['on'], held['off']) == pytest.approx(d.threshold_tracker.pair)


def test_the_frame_noise_is_estimated_on_the_windows_whose_threshold_is(
    scene, monkeypatch
) -> None:
    # frame_noise='auto' on a stream (threshold_interval 3): the read noise estimated with the
    # threshold, held with it, forgotten with it; every window when the threshold is given
    import deblursr_core.deblurrer as deblurrer_module

    calls = []
    real = deblurrer_module.estimate_frame_noise

    def counted(frame):
        calls.append(1)
        return real(frame)

    monkeypatch.setattr(deblurrer_module, 'estimate_frame_noise', counted)
    net, cfg = _threshold_model()
    ts = np.array(scene.exposure, dtype=np.int64)
    d = Deblurrer.from_model(net, cfg, frame_noise='auto', threshold_interval=3)
    held = []
    for _ in range(4):
        d.deblur(scene.blurry, scene.events, scene.exposure, ts)
        held.append(d.threshold_tracker.frame_noise)
    assert len(calls) == 2  # windows 1 and 4
    assert held[0] is not None and held[0] == held[1] == held[2] == real(scene.blurry)
    d.threshold_tracker.reset()
    assert d.threshold_tracker.frame_noise is None
    d.deblur(scene.blurry, scene.events, scene.exposure, ts)
    assert len(calls) == 3  # a reset stream estimates again
    for _ in range(2):
        d.deblur(scene.blurry, scene.events, scene.exposure, ts, contrast_threshold=0.3)
    assert len(calls) == 5


def test_a_converted_checkpoint_renders_as_before_at_the_reference_threshold(
    tmp_path, scene
) -> None:
    from deblursr_core.checkpoint import save_checkpoint
    from deblursr_core.contrast import make_threshold_aware
    from deblursr_core.errors import ConfigError

    net = DeblurSRNet(TINY)
    with torch.no_grad():
        net.head.out.weight.normal_(0, 0.05)
    save_checkpoint(tmp_path / 'raw.pt', net, TINY, frame_noise=0.01, steps=5)
    meta = make_threshold_aware(tmp_path / 'raw.pt', tmp_path / 'aware.pt', 0.3)
    assert meta['frame_noise'] == 'auto' and meta['threshold_aware_from']['steps'] == 5
    raw = Deblurrer.load(tmp_path / 'raw.pt', frame_noise=0.0)
    aware = Deblurrer.load(tmp_path / 'aware.pt', frame_noise=0.0)
    assert aware.cfg.threshold_reference == 0.3 and aware.takes_threshold
    ts = np.linspace(*scene.exposure, 4).astype(np.int64)
    before = raw.deblur(scene.blurry, scene.events, scene.exposure, ts)
    at_reference = aware.deblur(
        scene.blurry, scene.events, scene.exposure, ts, contrast_threshold=0.3
    )
    np.testing.assert_allclose(at_reference, before, atol=1e-6)
    with pytest.raises(ConfigError, match='threshold-aware already'):
        make_threshold_aware(tmp_path / 'aware.pt', tmp_path / 'again.pt', 0.3)
    with pytest.raises(InputError, match='reference threshold must be a positive'):
        make_threshold_aware(tmp_path / 'raw.pt', tmp_path / 'bad.pt', 0.0)


def test_warm_up_runs_the_threshold_estimate_and_leaves_the_stream_as_it_was(
    scene, monkeypatch
) -> None:
    # the estimate's kernels load on their first call (about 150 ms for a stream's first window
    # otherwise); the warm-up's windows must not enter the stream's smoothed threshold
    import deblursr_core.deblurrer as deblurrer_module

    calls = []
    real = deblurrer_module.estimate_thresholds

    def counted(frame, window, *args, **kwargs):
        calls.append(window.size)
        return real(frame, window, *args, **kwargs)

    monkeypatch.setattr(deblurrer_module, 'estimate_thresholds', counted)
    net, cfg = _threshold_model()
    d = Deblurrer.from_model(net, cfg, threshold_smoothing=0.5, threshold_interval=3)
    ts = np.array(scene.exposure, dtype=np.int64)
    d.deblur(scene.blurry, scene.events, scene.exposure, ts)
    tracker, pair, last = d.threshold_tracker, d.threshold_tracker.pair, d.last_threshold
    d.warm_up()
    assert calls[-1] >= 1000  # the warm-up's window with events was estimated
    assert d.threshold_tracker is tracker and tracker.pair == pair and tracker.updates == 1
    assert d.last_threshold is last


def test_warm_up_at_a_size_runs_a_window_of_that_size() -> None:
    net, cfg = _threshold_model()
    d = Deblurrer.from_model(net, cfg, threshold_interval=4)
    d.binned_events = False  # the events written into the reused tensor: its buffer made
    d.warm_up((40, 56))
    assert (d._voxelizer.height, d._voxelizer.width) == (40, 56)
    assert d.threshold_tracker.pair is None and d.last_threshold is None
    binned = Deblurrer.from_model(net, cfg, threshold_interval=4)
    binned.warm_up((40, 56))  # the events binned (this network's input pass takes them)
    assert binned._voxelizer is None and binned._bin_scratch.slots.cells.size > 0
