"""Training: a few CPU steps lower the loss, the schedule is the paper's scaled to the budget,
resume
continues bit for bit, the CLI writes logs and a loadable checkpoint, and DDP (gloo, 2 processes)
takes
the same steps as one process averaging the two ranks' batches."""

from __future__ import annotations

import csv
import dataclasses
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from deblursr_core.checkpoint import load_checkpoint
from deblursr_core.cli import main as cli_main
from deblursr_core.data import SampleConfig, generate_split
from deblursr_core.data.dataset import DeblurDataset
from deblursr_core.errors import ConfigError
from deblursr_core.network.model import DeblurSRNet
from deblursr_core.train import (
    PSNR_EPS,
    TrainConfig,
    _batch,
    _loss,
    lr_at,
    model_config_for,
    psnr_loss,
    train,
)

TINY_DATA = SampleConfig(height=24, width=32, n_frames=4, internal_rate=3, max_objects=1)
TINY_MODEL = (
    ('unet_widths', (8, 16)),
    ('feature_dim', 16),
    ('decoder_out', 8),
    ('n_segments', 3),
    ('unet_norm', 'none'),
)


@pytest.fixture(scope='module')
def split(tmp_path_factory) -> Path:
    return generate_split(
        tmp_path_factory.mktemp('data') / 'train', 'train', 4, TINY_DATA, progress=False
    )


def _cfg(split: Path, out: Path, **changes) -> TrainConfig:
    base = dict(
        data=str(split),
        out=str(out),
        preset='fast',
        model_overrides=TINY_MODEL,
        steps=8,
        batch_size=2,
        crop=(16, 16),
        lr=3e-3,
        checkpoint_every=4,
        log_every=1,
        threads=1,
        progress=False,
    )
    return TrainConfig(**{**base, **changes})


def test_warmup_ramps_the_rate_linearly_then_follows_the_schedule():
    cfg = TrainConfig(data='-', out='-', steps=50, lr=1e-4, warmup=4)
    got = [lr_at(cfg, s) for s in (0, 1, 2, 3, 4, 19, 20, 40)]
    assert got == pytest.approx([2.5e-5, 5e-5, 7.5e-5, 1e-4, 1e-4, 1e-4, 5e-5, 2.5e-5])


@pytest.mark.parametrize('warmup', [-1, 2.5, True])
def test_a_bad_warmup_is_refused(warmup, tmp_path):
    with pytest.raises(ConfigError, match='warmup'):
        train(TrainConfig(data=str(tmp_path), out=str(tmp_path / 'o'), warmup=warmup))


def test_schedule_halves_the_rate_at_two_fifths_and_four_fifths_of_the_budget():
    cfg = TrainConfig(data='-', out='-', steps=50, lr=1e-4)
    assert [lr_at(cfg, s) for s in (0, 19, 20, 39, 40, 49)] == [
        1e-4,
        1e-4,
        5e-5,
        5e-5,
        2.5e-5,
        2.5e-5,
    ]


def test_a_few_steps_on_the_cpu_lower_the_loss(split, tmp_path):
    cfg = _cfg(
        split, tmp_path / 'run', steps=40, batch_size=4, crop=(24, 32), checkpoint_every=100
    )
    assert len(train(cfg)['losses']) == 40
    # The L1 on all full frames (no crop, no flip), before and after training.
    model_cfg = model_config_for(cfg)
    ds = DeblurDataset(split, bins=model_cfg.bins, voxel_mode=model_cfg.voxel_mode)
    items = [ds[i] for i in range(4)]
    batch = {k: torch.stack([it[k] for it in items]) for k in items[0]}
    torch.manual_seed(cfg.seed)
    before = DeblurSRNet(model_cfg).eval()
    after, _, _ = load_checkpoint(tmp_path / 'run' / 'model.pt')
    with torch.no_grad():
        loss_before = float(_loss(before, batch, cfg, 1))
        loss_after = float(_loss(after, batch, cfg, 1))
    assert loss_after < 0.85 * loss_before


def test_the_psnr_loss_is_minus_the_mean_psnr_per_frame() -> None:
    gen = torch.Generator().manual_seed(0)
    target = torch.rand(3, 5, 6, 7, generator=gen, dtype=torch.float64)
    noise = torch.randn(3, 5, 6, 7, generator=gen, dtype=torch.float64)
    pred = target + noise * torch.logspace(-3, -1, 15, dtype=torch.float64).view(3, 5, 1, 1)
    frames = [
        10 * np.log10(1.0 / (np.mean((p.numpy() - t.numpy()) ** 2) + PSNR_EPS))
        for p, t in zip(pred.flatten(0, 1), target.flatten(0, 1), strict=True)
    ]
    assert float(psnr_loss(pred, target)) == pytest.approx(-np.mean(frames), rel=1e-12)
    # per frame, not the PSNR of the batch's MSE, which the worst frames set (28 dB against 39)
    pooled = 10 * np.log10(float(((pred - target) ** 2).mean()))
    assert float(psnr_loss(pred, target)) < pooled - 5
    assert float(psnr_loss(target, target)) == pytest.approx(10 * np.log10(PSNR_EPS))


def test_a_few_steps_on_the_psnr_loss_raise_the_mean_psnr(split, tmp_path) -> None:
    cfg = _cfg(
        split, tmp_path / 'run', steps=30, batch_size=4, crop=(24, 32), checkpoint_every=100,
        loss='psnr',
    )  # fmt: skip
    losses = train(cfg)['losses']
    assert np.mean(losses[-5:]) < np.mean(losses[:5]) - 1.0  # dB of mean PSNR gained


def test_bf16_training_tracks_fp32_and_keeps_float32_weights(split, tmp_path) -> None:
    common = dict(steps=30, batch_size=4, crop=(24, 32), checkpoint_every=100, loss='psnr')
    fp32 = train(_cfg(split, tmp_path / 'fp32', **common))['losses']
    bf16 = train(_cfg(split, tmp_path / 'bf16', precision='bf16', **common))['losses']
    # same weights and batch at step 1: bfloat16's 8-bit mantissa moves the loss by a hair
    assert abs(bf16[0] - fp32[0]) < 0.05
    assert bf16 != fp32  # and autocast did run
    assert np.mean(bf16[-5:]) < np.mean(bf16[:5]) - 1.0
    model, _, _ = load_checkpoint(tmp_path / 'bf16' / 'model.pt')
    assert all(p.dtype == torch.float32 for p in model.parameters())
    assert model.autocast_dtype is None  # precision is the run's setting, not the checkpoint's


def test_a_bad_precision_is_refused(split, tmp_path) -> None:
    with pytest.raises(ConfigError, match='precision'):
        train(_cfg(split, tmp_path / 'run', precision='fp16'))


def test_resume_continues_exactly_where_it_stopped(split, tmp_path):
    straight = train(_cfg(split, tmp_path / 'a'))
    first = train(_cfg(split, tmp_path / 'b'), stop_after=4)
    rest = train(_cfg(split, tmp_path / 'b'), resume=True)
    assert first['steps'] == 4 and rest['steps'] == 8
    assert rest['losses'] == straight['losses'][4:]  # bitwise: same batches, same arithmetic
    a, _, meta = load_checkpoint(tmp_path / 'a' / 'model.pt')
    b, _, _ = load_checkpoint(tmp_path / 'b' / 'model.pt')
    assert all(
        torch.equal(p, q)
        for p, q in zip(a.state_dict().values(), b.state_dict().values(), strict=True)
    )
    assert meta['steps'] == 8
    steps = [int(r['step']) for r in csv.DictReader((tmp_path / 'b' / 'log.csv').open())]
    assert steps == list(range(1, 9))


def test_init_fine_tunes_from_a_checkpoint_and_refuses_another_model(split, tmp_path):
    train(_cfg(split, tmp_path / 'a'))
    source = tmp_path / 'a' / 'model.pt'
    # A vanishing learning rate: after one step the weights are still the checkpoint's.
    train(_cfg(split, tmp_path / 'b', init=str(source), steps=1, lr=1e-12))
    a, _, meta_a = load_checkpoint(source)
    b, _, meta_b = load_checkpoint(tmp_path / 'b' / 'model.pt')
    # The fine-tuned checkpoint records what it started from.
    assert meta_b['init_from']['checkpoint'] == str(source)
    assert meta_b['init_from']['steps'] == meta_a['steps'] == 8
    for (name, p), q in zip(a.state_dict().items(), b.state_dict().values(), strict=True):
        if p.is_floating_point():
            torch.testing.assert_close(p, q, atol=1e-9, rtol=0, msg=name)
    other = (*(kv for kv in TINY_MODEL if kv[0] != 'n_segments'), ('n_segments', 4))
    with pytest.raises(ConfigError, match=r'n_segments.*\(3, 4\)'):
        train(_cfg(split, tmp_path / 'd', init=str(source), model_overrides=other))
    # The event encoding may change (same weights, other input): the record says so.
    mode = load_checkpoint(source)[1].voxel_mode
    other_mode = 'count' if mode == 'bilinear' else 'bilinear'
    switched = (*TINY_MODEL, ('voxel_mode', other_mode))
    train(_cfg(split, tmp_path / 'e', init=str(source), steps=1, model_overrides=switched))
    _, cfg_e, meta_e = load_checkpoint(tmp_path / 'e' / 'model.pt')
    assert cfg_e.voxel_mode == other_mode
    assert meta_e['init_from']['changed'] == {
        'voxel_mode': {'checkpoint': mode, 'run': other_mode}
    }


def test_init_refuses_to_train_a_threshold_aware_checkpoint_on_raw_counts(split, tmp_path):
    aware = (*TINY_MODEL, ('threshold_reference', 0.27))
    train(_cfg(split, tmp_path / 'a', model_overrides=aware))
    source = str(tmp_path / 'a' / 'model.pt')
    # a run that does not set the reference (a preset's 0: raw counts) is refused, by name
    with pytest.raises(ConfigError, match=r'threshold-aware.*--set threshold_reference=0\.27'):
        train(_cfg(split, tmp_path / 'b', init=source, steps=1))
    train(_cfg(split, tmp_path / 'c', init=source, steps=1, model_overrides=aware))
    assert load_checkpoint(tmp_path / 'c' / 'model.pt')[1].threshold_reference == 0.27
    # the other way (raw counts -> threshold-aware, the conversion's fine-tune) stays allowed
    train(_cfg(split, tmp_path / 'd'))
    raw = str(tmp_path / 'd' / 'model.pt')
    train(_cfg(split, tmp_path / 'e', init=raw, steps=1, model_overrides=aware))


def test_a_fine_tune_of_a_converted_checkpoint_keeps_where_its_weights_came_from(split, tmp_path):
    from deblursr_core.contrast import make_threshold_aware

    train(_cfg(split, tmp_path / 'a'))
    converted = tmp_path / 'aware.pt'
    made = make_threshold_aware(tmp_path / 'a' / 'model.pt', converted, 0.27)
    aware = (*TINY_MODEL, ('threshold_reference', 0.27))
    train(_cfg(split, tmp_path / 'b', init=str(converted), steps=1, model_overrides=aware))
    record = load_checkpoint(tmp_path / 'b' / 'model.pt')[2]['init_from']
    assert record['threshold_aware_from'] == made['threshold_aware_from']
    assert record['threshold_aware_from']['steps'] == 8


def test_ema_writes_the_weight_average_and_resumes_exactly(split, tmp_path):
    straight = train(_cfg(split, tmp_path / 'a', ema=0.9, loss='mse'))
    train(_cfg(split, tmp_path / 'b', ema=0.9, loss='mse'), stop_after=4)
    rest = train(_cfg(split, tmp_path / 'b', ema=0.9, loss='mse'), resume=True)
    assert rest['losses'] == straight['losses'][4:]
    a, _, _ = load_checkpoint(tmp_path / 'a' / 'model.pt')
    b, _, _ = load_checkpoint(tmp_path / 'b' / 'model.pt')
    for p, q in zip(a.state_dict().values(), b.state_dict().values(), strict=True):
        assert torch.equal(p, q)
    # model.pt is the average, not the last weights (state.pt holds those).
    last = torch.load(tmp_path / 'a' / 'state.pt', weights_only=True)['model']
    differs = [
        not torch.equal(last[k], v) for k, v in a.state_dict().items() if v.is_floating_point()
    ]
    assert any(differs)
    with pytest.raises(ConfigError, match='loss must be one of'):
        train(_cfg(split, tmp_path / 'c', loss='huber'))


def test_cli_trains_an_ablation_and_writes_log_and_a_loadable_checkpoint(split, tmp_path):
    from deblursr_core.deblurrer import Deblurrer

    out = tmp_path / 'cli'
    args = [
        'train',
        '--data',
        str(split),
        '--out',
        str(out),
        '--preset',
        'fast',
        '--no-ak',
        '--no-in',
        '--set',
        'unet_widths=(8, 16)',
        '--set',
        'feature_dim=16',
        '--set',
        'n_segments=3',
        '--steps',
        '3',
        '--batch-size',
        '2',
        '--crop',
        '16',
        '--log-every',
        '1',
        '--no-progress',
        '--threads',
        '1',
    ]
    assert cli_main(args) == 0
    deblurrer = Deblurrer.load(out / 'model.pt')
    assert deblurrer.cfg.keypoints == 'heuristic' and deblurrer.cfg.normalization == 'none'
    assert deblurrer.meta['steps'] == 3 and 'deblursr train' in deblurrer.meta['command']
    rows = list(csv.DictReader((out / 'log.csv').open()))
    assert [r['step'] for r in rows] == ['1', '2', '3']
    assert json.loads((out / 'summary.json').read_text())['steps'] == 3


def test_training_refuses_a_budget_of_nothing(split, tmp_path):
    with pytest.raises(ConfigError, match=r'steps and batch_size must be >= 1, got 0 and 2'):
        train(_cfg(split, tmp_path / 'x', steps=0))


@pytest.mark.slow
def test_ddp_with_gloo_and_two_processes_equals_one_process_averaging_both_ranks(split, tmp_path):
    steps = 3
    out = tmp_path / 'ddp'
    overrides = [
        '--set',
        'unet_widths=(8, 16)',
        '--set',
        'feature_dim=16',
        '--set',
        'decoder_out=8',
        '--set',
        'n_segments=3',
        '--set',
        "unet_norm='none'",
    ]
    cmd = [
        sys.executable,
        '-m',
        'torch.distributed.run',
        '--standalone',
        '--nproc_per_node',
        '2',
        '-m',
        'deblursr_core.cli',
        'train',
        '--data',
        str(split),
        '--out',
        str(out),
        '--preset',
        'fast',
        *overrides,
        '--steps',
        str(steps),
        '--batch-size',
        '2',
        '--crop',
        '16',
        '--lr',
        '3e-3',
        '--no-progress',
        '--threads',
        '1',
        '--device',
        'cpu',
    ]
    env = {**os.environ, 'OMP_NUM_THREADS': '1'}
    done = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=240)
    assert done.returncode == 0, done.stderr[-3000:]
    summary = json.loads((out / 'summary.json').read_text())
    assert summary['world_size'] == 2 and summary['steps'] == steps

    # The reference: one process, same initialization, the mean of both ranks' losses per step.
    cfg = _cfg(split, tmp_path / 'ref', steps=steps, lr=3e-3, model_overrides=TINY_MODEL)
    model_cfg = model_config_for(cfg)
    ds = DeblurDataset(
        split, crop=cfg.crop, augment=True, bins=model_cfg.bins, voxel_mode=model_cfg.voxel_mode
    )
    torch.manual_seed(cfg.seed)
    model = DeblurSRNet(model_cfg)
    opt = torch.optim.Adam(model.parameters(), lr=cfg.lr)
    for step in range(steps):
        for group in opt.param_groups:
            group['lr'] = lr_at(cfg, step)
        loss = sum(_loss(model, _batch(ds, cfg, rank, step), cfg, 1) for rank in (0, 1)) / 2
        opt.zero_grad()
        loss.backward()
        opt.step()
    ddp_model, _, _ = load_checkpoint(out / 'model.pt')
    for (name, p), q in zip(
        model.state_dict().items(), ddp_model.state_dict().values(), strict=True
    ):
        assert torch.allclose(p, q, atol=1e-5), name


def test_the_checkpoint_records_the_training_frames_read_noise(split, tmp_path) -> None:
    from deblursr_core.data.shards import read_meta

    train(_cfg(split, tmp_path / 'run', steps=1, checkpoint_every=100))
    _, _, meta = load_checkpoint(tmp_path / 'run' / 'model.pt')
    expected = read_meta(split)['sample_config']['read_noise']
    assert expected > 0 and meta['frame_noise'] == expected


def test_several_splits_are_pooled_each_sample_keeping_its_splits_threshold(
    split, tmp_path
) -> None:
    from deblursr_core.data.shards import read_meta
    from deblursr_core.sim import SimConfig

    other_sensor = SimConfig(contrast_pos=0.4, contrast_neg=0.2)
    other = generate_split(
        tmp_path / 'other',
        'train',
        3,
        dataclasses.replace(TINY_DATA, sensor=other_sensor, read_noise=0.03),
        progress=False,
    )
    pooled = DeblurDataset([split, other], crop=None)
    assert len(pooled) == len(DeblurDataset(split)) + 3
    rng = np.random.default_rng(0)
    first, last = pooled.item(0, rng), pooled.item(len(pooled) - 1, rng)
    # The thresholds each sample is trained with are its own split's, also where the samples do
    # not record them (older splits: the split's meta.json).
    assert np.allclose(first['contrast'], DeblurDataset(split).item(0, rng)['contrast'])
    assert np.allclose(last['contrast'], (0.4, 0.2))
    del pooled.samples[-1]['contrast']
    assert np.allclose(pooled.item(len(pooled) - 1, rng)['contrast'], (0.4, 0.2))
    # Splits of different read noise: the checkpoint's frame noise is estimated per frame.
    run = tmp_path / 'run'
    train(_cfg(split, run, steps=1, checkpoint_every=100, data=(str(split), str(other))))
    _, _, meta = load_checkpoint(run / 'model.pt')
    noise = [read_meta(s)['sample_config']['read_noise'] for s in (split, other)]
    assert noise[0] != noise[1]
    assert meta['frame_noise'] == 'auto'
    assert json.loads((run / 'train_config.json').read_text())['data'] == [str(split), str(other)]


def test_a_split_given_twice_is_refused(split) -> None:
    from deblursr_core.errors import InputError

    with pytest.raises(InputError, match='given twice'):
        DeblurDataset([split, Path(str(split)) / '.'])


def test_a_fine_tune_of_a_checkpoint_that_estimates_the_frame_noise_keeps_estimating(
    split, tmp_path
) -> None:
    from deblursr_core.checkpoint import save_checkpoint

    cfg = model_config_for(_cfg(split, tmp_path))
    save_checkpoint(tmp_path / 'auto.pt', DeblurSRNet(cfg), cfg, frame_noise='auto', steps=3)
    train(
        _cfg(
            split, tmp_path / 'run', steps=1, checkpoint_every=100, init=str(tmp_path / 'auto.pt')
        )
    )
    _, _, meta = load_checkpoint(tmp_path / 'run' / 'model.pt')
    assert meta['frame_noise'] == 'auto' and meta['init_from']['steps'] == 3


def test_a_crop_larger_than_any_pooled_split_s_samples_is_refused(split, tmp_path) -> None:
    from deblursr_core.errors import InputError

    larger = generate_split(
        tmp_path / 'larger',
        'train',
        2,
        dataclasses.replace(TINY_DATA, height=32, width=40),
        progress=False,
    )
    DeblurDataset([larger, split], crop=(24, 32))  # the smaller split's size: fine
    with pytest.raises(InputError, match=r'larger than the samples \(24, 32\)'):
        DeblurDataset([larger, split], crop=(28, 36))
