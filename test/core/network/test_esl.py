"""The eSL-Net baseline: its shapes at scales 1, 2 and 4, its event input against a slow
reference, its input checks (its own and the Deblurrer's), a checkpoint round trip, a short
training run through the project's trainer and CLI, and the evaluation's scoring of it."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from deblursr_core.checkpoint import load_checkpoint, save_checkpoint
from deblursr_core.cli import main as cli_main
from deblursr_core.data import SampleConfig, generate_split
from deblursr_core.data.dataset import DeblurDataset
from deblursr_core.deblurrer import Deblurrer
from deblursr_core.errors import ConfigError, InputError
from deblursr_core.evaluate import _budget, evaluate_method, load_samples, model_predictor
from deblursr_core.events import EVENT_DTYPE
from deblursr_core.network import ESLNet, ModelConfig, build_network
from deblursr_core.network.esl import relative_event_sums
from deblursr_core.train import TrainConfig, _batch, _loss, model_config_for, train
from deblursr_core.voxel import voxelize_events

TINY = {'bins': 4, 'esl_channels': 4, 'esl_atoms': 6, 'esl_iterations': 3}
TINY_DATA = SampleConfig(height=24, width=32, n_frames=4, internal_rate=3, max_objects=1)


def _cfg(**changes) -> ModelConfig:
    return ModelConfig.preset('esl', **{**TINY, **changes})


def _inputs(cfg: ModelConfig, b: int = 2, h: int = 10, w: int = 12):
    gen = torch.Generator().manual_seed(1)
    blurry = torch.rand(b, 1, h, w, generator=gen)
    voxel = torch.poisson(torch.full((b, cfg.event_channels, h, w), 0.7), generator=gen)
    return blurry, voxel


@pytest.fixture(scope='module')
def split(tmp_path_factory):
    root = tmp_path_factory.mktemp('esl')
    return generate_split(root / 'train', 'train', 3, TINY_DATA, progress=False)


def test_the_esl_preset_builds_an_eslnet_and_a_deblursr_preset_does_not() -> None:
    assert isinstance(build_network(ModelConfig.preset('esl')), ESLNet)
    assert not isinstance(build_network(ModelConfig.preset('fast')), ESLNet)
    assert ModelConfig.preset('esl').threshold_reference == 0.27


@pytest.mark.parametrize('upsample', [1, 2, 4])
@pytest.mark.parametrize('scale', [1, 2, 4])
def test_frames_have_the_output_shape_at_every_scale(upsample, scale) -> None:
    cfg = _cfg(esl_upsample=upsample)
    net = build_network(cfg).eval()
    blurry, voxel = _inputs(cfg)
    with torch.no_grad():
        frames = net(blurry, voxel, torch.tensor([-1.0, -0.2, 0.4, 1.0]), scale)
    assert frames.shape == (2, 4, 10 * scale, 12 * scale)
    assert frames.dtype == torch.float32 and torch.isfinite(frames).all()


def test_the_pixel_shuffle_stages_decode_the_native_scale_and_others_are_resized() -> None:
    """A x4 network decodes x4 through both stages; x2 is that output resized, not garbage."""
    cfg = _cfg(esl_upsample=4)
    net = build_network(cfg).eval()
    assert len(net.upsample) == 2
    blurry, voxel = _inputs(cfg, b=1)
    with torch.no_grad():
        x4 = net(blurry, voxel, torch.tensor([0.0]), 4)
        x2 = net(blurry, voxel, torch.tensor([0.0]), 2)
    resized = torch.nn.functional.interpolate(
        x4[:, :1], scale_factor=0.5, mode='bicubic', align_corners=False
    )
    # bicubic downsampling of the x4 decoding and the x2 result see the same code: close
    assert float((resized - x2).abs().mean()) < 0.5 * float(x4.abs().mean()) + 1e-3


def test_the_event_input_is_the_signed_count_from_each_time_to_each_bin_edge() -> None:
    """Against a slow reference from the events themselves, at bin edges (exact with count
    voxels) and inside bins (the count there interpolated linearly)."""
    rng = np.random.default_rng(3)
    m, h, w, t0, t1 = 4, 3, 2, 0, 4000
    events = np.zeros(60, EVENT_DTYPE)
    events['t'] = np.sort(rng.integers(t0, t1, 60))
    events['x'], events['y'] = rng.integers(0, w, 60), rng.integers(0, h, 60)
    events['p'] = rng.choice([-1, 1], 60)
    voxel = torch.from_numpy(voxelize_events(events, t0, t1, h, w, m, 'count'))[None]
    signed = voxel[:, 0::2] - voxel[:, 1::2]
    edges = torch.nn.functional.pad(signed.cumsum(1), (0, 0, 0, 0, 1, 0))
    tau = torch.tensor([[-1.0, -0.5, 0.25, 1.0, 0.1]], dtype=torch.float64)
    got = relative_event_sums(edges.double(), signed.double(), tau)[0]
    edge_t = np.linspace(t0, t1, m + 1)

    def count_before(t: float, y: int, x: int) -> float:
        here = (events['y'] == y) & (events['x'] == x)
        # events at the last edge belong to the last bin (the voxel's closed interval)
        before = events['t'] < t if t < t1 else events['t'] <= t
        return float(events['p'][here & before].sum())

    for n, value in enumerate(tau[0].tolist()):
        t = t0 + (value + 1) / 2 * (t1 - t0)
        for y in range(h):
            for x in range(w):
                for j, te in enumerate(edge_t):
                    expected_edge = count_before(te, y, x)
                    if value in (-1.0, -0.5, 1.0):  # tau on an edge: exact
                        expected = expected_edge - count_before(t, y, x)
                    else:  # inside a bin: the bin's count spread evenly over it
                        k = int((value + 1) / 2 * m)
                        left = count_before(edge_t[k], y, x)
                        right = count_before(edge_t[k + 1], y, x)
                        frac = (t - edge_t[k]) / (edge_t[k + 1] - edge_t[k])
                        expected = expected_edge - (left + frac * (right - left))
                    assert float(got[n, j, y, x]) == pytest.approx(expected, abs=1e-9)


def test_bad_tensors_are_named() -> None:
    cfg = _cfg()
    net = build_network(cfg)
    blurry, voxel = _inputs(cfg)
    with pytest.raises(InputError, match='voxel must be'):
        net(blurry, voxel[:, :3], torch.tensor([0.0]))
    with pytest.raises(InputError, match='blurry must be'):
        net(blurry[:, 0], voxel, torch.tensor([0.0]))
    with pytest.raises(InputError, match='scale must be'):
        net(blurry, voxel, torch.tensor([0.0]), 0)
    with pytest.raises(InputError, match='no keypoints'):
        net.predict(blurry, voxel, 1, keypoints=torch.zeros(2, 4, 10, 12))
    with pytest.raises(InputError, match='tau must be'):
        net(blurry, voxel, torch.zeros(3, 2))
    with pytest.raises(ConfigError, match='esl_upsample'):
        _cfg(esl_upsample=3)
    with pytest.raises(ConfigError, match='keypoints'):
        _cfg(keypoints='heuristic')


def test_the_deblurrer_validates_its_input_for_an_esl_model() -> None:
    cfg = _cfg()
    d = Deblurrer.from_model(build_network(cfg), cfg)
    frame = np.full((10, 12), 0.5, np.float32)
    empty = np.empty(0, EVENT_DTYPE)
    with pytest.raises(InputError, match='scale'):
        d.deblur(frame, empty, (0, 1000), [0, 500], scale=0)
    with pytest.raises(InputError, match='exposure'):
        d.deblur(frame, empty, (1000, 0), [0, 500])
    with pytest.raises(InputError, match='timestamp'):
        d.deblur(frame, empty, (0, 1000), [0, 5000])
    with pytest.raises(InputError):
        d.deblur(frame[None, None], empty, (0, 1000), [0, 500])
    with pytest.raises(InputError, match='contrast_threshold'):
        d.deblur(frame, empty, (0, 1000), [0, 500], contrast_threshold=-0.2)
    out = d.deblur(frame, empty, (0, 1000), np.array([0, 500, 1000]), scale=2)
    assert out.shape == (3, 20, 24) and out.dtype == np.float32
    assert out.min() >= 0.0 and out.max() <= 1.0


def test_a_given_threshold_scales_the_events_the_network_sees() -> None:
    """Threshold-aware as the shipped models: told c = 2 x reference, the network sees twice
    the counts (the log-intensity change), so its frames equal those of twice the events at the
    reference threshold."""
    cfg = _cfg(threshold_reference=0.25)
    net = build_network(cfg).eval()
    rng = np.random.default_rng(0)
    events = np.zeros(300, EVENT_DTYPE)
    events['t'] = np.sort(rng.integers(0, 1000, 300))
    events['x'], events['y'] = rng.integers(0, 12, 300), rng.integers(0, 10, 300)
    events['p'] = rng.choice([-1, 1], 300)
    doubled = np.sort(np.concatenate([events, events]), order='t')
    frame = rng.random((10, 12)).astype(np.float32)
    d = Deblurrer.from_model(net, cfg)
    ts = np.array([0, 400, 1000])
    a = d.deblur(frame, events, (0, 1000), ts, contrast_threshold=0.5)
    assert d.last_threshold['source'] == 'given'
    b = d.deblur(frame, doubled, (0, 1000), ts, contrast_threshold=0.25)
    np.testing.assert_allclose(a, b, atol=1e-5)


def test_a_checkpoint_round_trip_gives_the_same_network(tmp_path) -> None:
    cfg = _cfg(esl_upsample=2)
    net = build_network(cfg)
    with torch.no_grad():
        net.threshold.fill_(0.01)  # not the initial value: the round trip carries it
    path = save_checkpoint(tmp_path / 'esl.pt', net, cfg, steps=0)
    loaded, loaded_cfg, meta = load_checkpoint(path)
    assert isinstance(loaded, ESLNet) and loaded_cfg == cfg and meta['steps'] == 0
    blurry, voxel = _inputs(cfg)
    tau = torch.tensor([-0.5, 0.5])
    with torch.no_grad():
        for scale in (1, 2):
            torch.testing.assert_close(
                loaded(blurry, voxel, tau, scale), net.eval()(blurry, voxel, tau, scale)
            )
    assert Deblurrer.load(path).cfg.representation == 'esl'


def test_frames_per_sample_draws_that_many_of_each_samples_frames(split) -> None:
    base = dict(data=str(split), out='-', preset='esl', batch_size=3, crop=(16, 16), seed=5)
    ds = DeblurDataset(split, bins=16, crop=(16, 16), augment=True)
    full = _batch(ds, TrainConfig(**base), 0, 7)
    some = _batch(ds, TrainConfig(**base, frames_per_sample=2), 0, 7)
    assert some['tau'].shape == (3, 2) and some['sharp'].shape == (3, 2, 16, 16)
    torch.testing.assert_close(some['blurry'], full['blurry'])  # the same items
    for i in range(3):
        picked = [int(torch.nonzero(full['tau'][i] == t)[0]) for t in some['tau'][i]]
        assert picked == sorted(set(picked))
        torch.testing.assert_close(some['sharp'][i], full['sharp'][i, picked])
    with pytest.raises(ConfigError, match='frames_per_sample'):
        train(TrainConfig(**{**base, 'out': str(split.parent / 'o')}, frames_per_sample=-1))


def test_a_short_training_run_lowers_the_loss_and_writes_a_loadable_model(split, tmp_path):
    overrides = tuple(TINY.items())
    cfg = TrainConfig(
        data=str(split),
        out=str(tmp_path / 'run'),
        preset='esl',
        model_overrides=overrides,
        steps=30,
        batch_size=3,
        crop=(16, 16),
        frames_per_sample=2,
        lr=1e-2,
        checkpoint_every=30,
        threads=1,
        progress=False,
    )
    summary = train(cfg)
    assert len(summary['losses']) == 30
    model_cfg = model_config_for(cfg)
    ds = DeblurDataset(
        split, bins=model_cfg.bins, threshold_reference=model_cfg.threshold_reference
    )
    items = [ds[i] for i in range(3)]
    batch = {k: torch.stack([it[k] for it in items]) for k in items[0]}
    torch.manual_seed(cfg.seed)
    before = build_network(model_cfg).eval()
    after, _, meta = load_checkpoint(tmp_path / 'run' / 'model.pt')
    assert isinstance(after, ESLNet) and meta['train_config']['frames_per_sample'] == 2
    with torch.no_grad():
        assert float(_loss(after, batch, cfg, 1)) < 0.7 * float(_loss(before, batch, cfg, 1))


def test_the_cli_trains_it_and_the_evaluation_scores_it_at_native_resolution(split, tmp_path):
    out = tmp_path / 'cli'
    args = [
        'train', '--data', str(split), '--out', str(out), '--preset', 'esl', '--steps', '2',
        '--batch-size', '1', '--crop', '16', '--frames-per-sample', '2', '--threads', '1',
        '--no-progress', '--set', 'esl_atoms=6', '--set', 'esl_channels=4',
        '--set', 'esl_iterations=2', '--set', 'esl_upsample=2',
    ]  # fmt: skip
    assert cli_main(args) == 0
    deblurrer = Deblurrer.load(out / 'model.pt')
    assert deblurrer.meta['steps'] == 2 and deblurrer.meta['train_config']['preset'] == 'esl'
    assert _budget(deblurrer)['steps'] == 2
    sample = dict(load_samples(split, limit=1)[0])
    sample['sharp_hr'] = sample['sharp'].repeat(2, axis=1).repeat(2, axis=2)
    predict = model_predictor(deblurrer)
    frames = predict(sample, 2)  # its own x2 decoding, not a bicubic of the x1 frames
    blurry = sample['blurry'].astype(np.float32) / 255.0
    t0, t1 = (int(v) for v in sample['exposure_ns'])
    direct = deblurrer.deblur(blurry, sample['events'], (t0, t1), sample['gt_t_ns'], scale=2)
    np.testing.assert_allclose(frames, direct, atol=1e-6)
    result, _ = evaluate_method('eSL-Net', predict, [sample], scale=2, progress=False)
    assert np.isfinite(result.psnr) and 0 < result.ssim <= 1
