"""The robustness grid: held-out conditions, their cached data, and the table it prints."""

from __future__ import annotations

import json

import numpy as np
import pytest

from deblursr_core.cli import main
from deblursr_core.data.shards import read_meta, read_shard
from deblursr_core.errors import InputError
from deblursr_core.grid import CONDITIONS, grid_split, parse_size


def test_the_grid_covers_the_conditions_real_sensors_differ_in() -> None:
    names = {c.name for c in CONDITIONS}
    assert {'c0.10', 'c0.15', 'c0.20', 'c0.35', 'c0.50', 'on_off', 'mismatch', 'large_motion',
            'noisy', 'refractory_hot'} <= names  # fmt: skip
    on_off = next(c for c in CONDITIONS if c.name == 'on_off').sample_config().sensor
    assert on_off.contrast_pos != on_off.contrast_neg
    motion = next(c for c in CONDITIONS if c.name == 'large_motion').sample_config()
    assert motion.camera_speed[0] >= 40 and motion.object_speed[1] >= 100


def test_a_condition_s_split_is_generated_once_and_then_reused(tmp_path) -> None:
    condition = next(c for c in CONDITIONS if c.name == 'c0.10')
    split = grid_split(tmp_path, condition, 2, sizes=((20, 24), (24, 28)))
    samples = [s for shard in sorted(split.glob('shard_*.npz')) for s in read_shard(shard)]
    assert [s['blurry'].shape for s in samples] == [(20, 24), (24, 28)]
    np.testing.assert_allclose(samples[0]['contrast'], [0.10, 0.10], rtol=1e-6)
    assert read_meta(split)['sources'][0]['name'].startswith('mpl:')
    stamp = (split / 'shard_00000.npz').stat().st_mtime_ns
    assert grid_split(tmp_path, condition, 2, sizes=((20, 24), (24, 28))) == split
    assert (split / 'shard_00000.npz').stat().st_mtime_ns == stamp  # reused, not rewritten


def test_a_validation_grid_is_made_from_the_training_photographs(tmp_path) -> None:
    from deblursr_core.data.sources import sources_for_split

    condition = next(c for c in CONDITIONS if c.name == 'c0.10')
    held_out = grid_split(tmp_path / 'grid', condition, 1, sizes=((20, 24),))
    validation = grid_split(tmp_path / 'val', condition, 1, 5, ((20, 24),), images='train')
    training = {s.name for s in sources_for_split('train')}
    assert read_meta(validation)['split'] == 'train'
    assert {s['name'] for s in read_meta(validation)['sources']} <= training
    assert not {s['name'] for s in read_meta(held_out)['sources']} & training
    with pytest.raises(InputError, match="grid images must be 'eval' or 'train'"):
        grid_split(tmp_path, condition, 1, images='test')


def test_sizes_are_parsed_and_bad_ones_named() -> None:
    assert parse_size('180x240') == (180, 240)
    with pytest.raises(InputError, match='HEIGHTxWIDTH'):
        parse_size('180-240')


def test_evaluate_grid_prints_one_row_per_condition_and_method(tmp_path, capsys) -> None:
    out = tmp_path / 'GRID.md'
    code = main([
        'evaluate', '--grid', '--grid-conditions', 'c0.10', 'on_off', '--grid-samples', '1',
        '--grid-sizes', '24x32', '--grid-dir', str(tmp_path / 'grid'), '--model',
        'fast=fast', '--out', str(out), '--title', 'Grid',
    ])  # fmt: skip
    assert code == 0
    text = out.read_text()
    assert '| threshold 0.10 |' in text and '| ON 0.15 != OFF 0.30 |' in text
    rows = json.loads(out.with_suffix('.json').read_text())['grid']
    methods = set(rows[0]['results'])
    assert {'blurry', 'EDI (true c)', 'EDI (auto c)', 'fast'} <= methods
    for row in rows:
        for scores in row['results'].values():
            assert np.isfinite(scores['psnr']) and 0 <= scores['ssim'] <= 1
    margins = text.split('PSNR minus EDI (true c) (dB):')[1]  # the learned rows against the bar
    assert '| fast | fast (true c) |' in margins
    first = rows[0]['results']
    expected = first['fast']['psnr'] - first['EDI (true c)']['psnr']
    assert f'| threshold 0.10 | {expected:+.2f} |' in margins
    worst = min(r['results']['fast']['psnr'] - r['results']['EDI (true c)']['psnr'] for r in rows)
    assert f'| **worst** | {worst:+.2f} |' in margins


def test_grid_bf16_rows_load_the_model_under_bfloat16(tmp_path, monkeypatch) -> None:
    from deblursr_core.deblurrer import Deblurrer

    loads = []
    original = Deblurrer.load.__func__

    def spy(cls, *args, **kwargs):
        loads.append(kwargs.get('precision', 'fp32'))
        return original(cls, *args, **kwargs)

    monkeypatch.setattr(Deblurrer, 'load', classmethod(spy))
    out = tmp_path / 'GRID.md'
    code = main([
        'evaluate', '--grid', '--grid-conditions', 'c0.10', '--grid-samples', '1',
        '--grid-sizes', '24x32', '--grid-dir', str(tmp_path / 'grid'), '--model', 'fast=fast',
        '--model-bf16', 'fast, bf16=fast', '--out', str(out),
    ])  # fmt: skip
    assert code == 0
    assert sorted(loads) == ['bf16', 'fp32']
    saved = json.loads(out.with_suffix('.json').read_text())
    assert saved['models_bf16'] == {'fast, bf16': 'fast'}
    results = saved['grid'][0]['results']
    assert {'fast', 'fast (true c)', 'fast, bf16', 'fast, bf16 (true c)'} <= set(results)
    assert abs(results['fast, bf16']['psnr'] - results['fast']['psnr']) < 0.5
    assert '| fast, bf16 |' in out.read_text().split('PSNR minus EDI (true c) (dB):')[1]


def test_a_super_resolution_grid_scores_the_models_at_the_scale_against_finer_truth(
    tmp_path,
) -> None:
    condition = next(c for c in CONDITIONS if c.name == 'c0.10')
    split = grid_split(tmp_path / 'g', condition, 1, sizes=((20, 24),), hr_scale=2)
    (sample,) = read_shard(split / 'shard_00000.npz')
    assert sample['sharp_hr'].shape[-2:] == (40, 48) and sample['blurry'].shape == (20, 24)
    with pytest.raises(InputError, match='grid scale must be an integer >= 1'):
        grid_split(tmp_path / 'g', condition, 1, hr_scale=0)
    out = tmp_path / 'GRID_X2.md'
    code = main([
        'evaluate', '--grid', '--grid-conditions', 'c0.10', '--grid-samples', '1',
        '--grid-sizes', '24x32', '--grid-scale', '2', '--grid-dir', str(tmp_path / 'grid2'),
        '--model', 'fast=fast', '--out', str(out), '--title', 'Grid x2',
    ])  # fmt: skip
    assert code == 0
    assert 'Super-resolution x2' in out.read_text()
    data = json.loads(out.with_suffix('.json').read_text())
    assert data['scale'] == 2 and data['grid'][0]['scale'] == 2
    assert np.isfinite(data['grid'][0]['results']['fast']['psnr'])
