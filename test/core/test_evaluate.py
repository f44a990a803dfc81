"""The evaluation CLI on a tiny split: Table 1, the ablation and the super-resolution table as
markdown
and JSON, a PNG figure, numbers that agree with the metrics computed directly, and budgets read
from
the checkpoints."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from deblursr_core.cli import main as cli_main
from deblursr_core.data import SampleConfig, generate_split
from deblursr_core.edi import EDI
from deblursr_core.evaluate import load_samples
from deblursr_core.metrics import frame_metrics
from deblursr_core.train import TrainConfig, train

TINY = (('unet_widths', (8, 16)), ('feature_dim', 16), ('decoder_out', 8), ('n_segments', 3))


@pytest.fixture(scope='module')
def setup(tmp_path_factory):
    root = tmp_path_factory.mktemp('eval')
    cfg = SampleConfig(height=24, width=32, n_frames=4, internal_rate=3, max_objects=1)
    test = generate_split(root / 'test', 'test', 2, cfg, progress=False)
    sr_cfg = SampleConfig(
        height=16, width=16, n_frames=4, internal_rate=3, hr_scale=4, max_objects=1
    )
    sr_test = generate_split(root / 'sr_test', 'test', 2, sr_cfg, progress=False)
    ckpts = {}
    for name, extra in (('spike', ()), ('poly', (('representation', 'poly'),))):
        out = root / name
        train(
            TrainConfig(
                data=str(test),
                out=str(out),
                preset='fast',
                model_overrides=TINY + extra,
                steps=2,
                batch_size=1,
                crop=(16, 16),
                threads=1,
                progress=False,
            )
        )
        ckpts[name] = out / 'model.pt'
    return root, test, sr_test, ckpts


def test_evaluate_cli_writes_the_three_tables_json_and_figure(setup):
    root, test, sr_test, ckpts = setup
    md = root / 'RESULTS.md'
    argv = [
        'evaluate',
        '--data',
        str(test),
        '--model',
        f'polynomial={ckpts["poly"]}',
        '--model',
        f'DeblurSR={ckpts["spike"]}',
        '--ablation',
        f'AK+IN+KS={ckpts["spike"]}',
        '--sr-data',
        str(sr_test),
        '--sr',
        f'polynomial + bicubic={ckpts["poly"]}',
        '--sr',
        f'DeblurSR (LR supervision)={ckpts["spike"]}',
        '--true-c',
        '0.27',
        '--out',
        str(md),
        '--device',
        'cpu',
    ]
    assert cli_main(argv) == 0
    text = md.read_text()
    for heading in (
        'Table 1: motion deblurring',
        'Table 2: ablation',
        'Table 3: super-resolution (x4)',
    ):
        assert heading in text
    results = json.loads(md.with_suffix('.json').read_text())
    labels = [r['label'] for r in results['tables']['table1']]
    assert labels == [
        'blurry input (no deblurring)',
        'EDI (automatic c)',
        'EDI (true c = 0.27)',
        'polynomial',
        'DeblurSR',
    ]
    assert results['sr_scale'] == 4
    assert [r['label'] for r in results['tables']['super_resolution']] == [
        'blurry input + bicubic',
        'EDI (automatic c) + bicubic',
        'EDI (true c = 0.27) + bicubic',
        'polynomial + bicubic',
        'DeblurSR (LR supervision)',
    ]
    deblursr = results['tables']['table1'][4]
    assert deblursr['budget']['steps'] == 2 and deblursr['budget']['parameters'] > 0
    assert 'Budget of the learned rows (steps, batch, crop): 2 x 1 x [16, 16]' in text
    png = md.with_suffix('.png')
    assert png.exists() and png.read_bytes()[:8] == b'\x89PNG\r\n\x1a\n'


def test_the_super_resolution_table_alone_with_a_bicubic_row_computed_directly(setup):
    import torch.nn.functional as F

    from deblursr_core import Deblurrer

    root, _, sr_test, ckpts = setup
    md = root / 'sr_only.md'
    argv = ['evaluate', '--sr-data', str(sr_test), '--out', str(md), '--device', 'cpu']
    argv += ['--sr-bicubic', f'DeblurSR + bicubic={ckpts["spike"]}']
    argv += ['--sr', f'DeblurSR={ckpts["spike"]}']
    assert cli_main(argv) == 0
    text = md.read_text()
    assert 'Table 3: super-resolution (x4)' in text and 'Table 1' not in text
    assert '16x16 input (events and frame simulated at that size), x4 ground truth' in text
    rows = json.loads(md.with_suffix('.json').read_text())['tables']['super_resolution']
    assert [r['label'] for r in rows] == [
        'blurry input + bicubic',
        'EDI (automatic c) + bicubic',
        'DeblurSR + bicubic',
        'DeblurSR',
    ]
    d = Deblurrer.load(ckpts['spike'])
    psnrs = []
    for s in load_samples(sr_test):
        t = tuple(int(v) for v in s['exposure_ns'])
        low = torch.from_numpy(d.deblur(s['blurry'] / 255.0, s['events'], t, s['gt_t_ns']))
        up = F.interpolate(low[:, None], scale_factor=4, mode='bicubic', align_corners=False)
        psnrs.append(frame_metrics(s['sharp_hr'], up[:, 0].clamp(0, 1).numpy())['psnr'])
    assert rows[2]['psnr'] == pytest.approx(float(np.mean(np.concatenate(psnrs))), abs=1e-6)
    assert rows[2]['psnr'] != rows[3]['psnr']


def test_an_upscaled_row_is_the_model_at_the_input_size_then_the_learned_upscaler(setup, tmp_path):
    from deblursr_core import Deblurrer
    from deblursr_core.upscaler import Upscaler, upscale_frames

    root, _, sr_test, ckpts = setup
    up = Upscaler(4)
    with torch.no_grad():
        up.conv3.weight.normal_(0, 0.01)  # not bicubic
    torch.save(
        {
            'format': 'deblursr-upscaler-v1',
            'scale': 4,
            'channels': 32,
            'state_dict': up.state_dict(),
        },
        tmp_path / 'up.pt',
    )
    md = root / 'sr_upscaled.md'
    argv = ['evaluate', '--sr-data', str(sr_test), '--out', str(md), '--device', 'cpu']
    argv += ['--sr-upscaled', f'DeblurSR + upscaler={ckpts["spike"]},{tmp_path / "up.pt"}']
    assert cli_main(argv) == 0
    rows = json.loads(md.with_suffix('.json').read_text())['tables']['super_resolution']
    assert rows[-1]['label'] == 'DeblurSR + upscaler'
    d = Deblurrer.load(ckpts['spike'])
    psnrs = []
    for s in load_samples(sr_test):
        t = tuple(int(v) for v in s['exposure_ns'])
        low = d.deblur(s['blurry'] / 255.0, s['events'], t, s['gt_t_ns'])
        psnrs.append(frame_metrics(s['sharp_hr'], upscale_frames(up.eval(), low))['psnr'])
    assert rows[-1]['psnr'] == pytest.approx(float(np.mean(np.concatenate(psnrs))), abs=1e-6)
    with pytest.raises(SystemExit):
        cli_main(['evaluate', '--sr-data', str(sr_test), '--sr-upscaled', 'no-comma=x.pt'])


def test_edi_row_equals_the_metrics_computed_directly(setup):
    root, test, _, _ = setup
    md = root / 'edi_only.md'
    assert cli_main(['evaluate', '--data', str(test), '--out', str(md), '--device', 'cpu']) == 0
    row = json.loads(md.with_suffix('.json').read_text())['tables']['table1'][1]
    psnrs = []
    for s in load_samples(test):
        pred = EDI().deblur(
            s['blurry'] / 255.0, s['events'], tuple(int(v) for v in s['exposure_ns']), s['gt_t_ns']
        )
        psnrs.append(frame_metrics(s['sharp'], pred)['psnr'])
    assert row['psnr'] == pytest.approx(float(np.mean(np.concatenate(psnrs))), abs=1e-9)


def test_evaluate_names_a_bad_model_argument(setup):
    _, test, _, _ = setup
    with pytest.raises(SystemExit):
        cli_main(['evaluate', '--data', str(test), '--model', 'no-equals-sign'])


def test_a_fine_tuned_checkpoint_reports_every_stage_of_its_training() -> None:
    from deblursr_core.evaluate import training_stages

    first = {'steps': 10000, 'wall_time_s': 600.0, 'command': 'deblursr train ...'}
    meta = {'steps': 3000, 'wall_time_s': 120.0, 'init_from': {'checkpoint': 'a.pt', **first}}
    stages = training_stages(meta)
    assert [s['steps'] for s in stages] == [10000, 3000]
    assert training_stages({'steps': 5}) == [{'steps': 5}]
    assert training_stages({}) == []


@pytest.mark.parametrize(
    ('flag', 'options'),
    [('--model-flips', {'ensemble': 'flips'}), ('--model-bf16', {'precision': 'bf16'})],
)
def test_a_variant_row_is_the_checkpoint_run_with_that_option(setup, tmp_path, flag, options):
    """--model-flips: the mean over the four mirror images; --model-bf16: bfloat16 autocast."""
    from deblursr_core.deblurrer import Deblurrer
    from deblursr_core.evaluate import evaluate_method, model_predictor

    _root, test, _sr_test, ckpts = setup
    md = tmp_path / 'variant.md'
    argv = ['evaluate', '--data', str(test), '--model', f'plain={ckpts["spike"]}']
    argv += [flag, f'variant={ckpts["spike"]}', '--out', str(md), '--device', 'cpu']
    assert cli_main(argv) == 0
    rows = {
        r['label']: r for r in json.loads(md.with_suffix('.json').read_text())['tables']['table1']
    }
    samples = load_samples(test)
    direct, _ = evaluate_method(
        'x', model_predictor(Deblurrer.load(ckpts['spike'], **options)), samples, progress=False
    )
    assert rows['variant']['psnr'] == pytest.approx(direct.psnr, abs=1e-9)
    assert (
        rows['variant']['budget']['inference']
        == {'precision': 'fp32', 'ensemble': 'none'} | options
    )
    assert rows['plain']['budget']['inference'] == {'precision': 'fp32', 'ensemble': 'none'}
    assert rows['variant']['psnr'] == pytest.approx(rows['plain']['psnr'], abs=0.5)
