from __future__ import annotations

import pytest
import torch

from deblursr_core.checkpoint import CHECKPOINT_FORMAT, load_checkpoint, save_checkpoint
from deblursr_core.errors import CheckpointError
from deblursr_core.network import DeblurSRNet, ModelConfig

TINY = ModelConfig(feature_dim=16, unet_widths=(8, 16), decoder_out=8, head_depth=1)


def test_a_checkpoint_reloads_the_same_model_config_and_meta(tmp_path) -> None:
    net = DeblurSRNet(TINY)
    with torch.no_grad():
        net.head.out.weight.normal_(0, 0.1)
    path = save_checkpoint(
        tmp_path / 'sub' / 'm.pt',
        net,
        TINY,
        epoch=3,
        psnr=[27.5, 28.0],
        data={'train': 'synthetic'},
    )
    model, cfg, meta = load_checkpoint(path)
    assert cfg == TINY and meta == {
        'epoch': 3,
        'psnr': [27.5, 28.0],
        'data': {'train': 'synthetic'},
    }
    assert not model.training
    blurry, voxel = torch.rand(1, 1, 9, 10), torch.rand(1, 26, 9, 10)
    net.eval()
    with torch.no_grad():
        torch.testing.assert_close(
            model(blurry, voxel, torch.zeros(1)), net(blurry, voxel, torch.zeros(1))
        )


def test_a_checkpoint_holds_plain_types_only(tmp_path) -> None:
    path = save_checkpoint(tmp_path / 'm.pt', DeblurSRNet(TINY), TINY)
    payload = torch.load(path, weights_only=True)
    assert payload['format'] == CHECKPOINT_FORMAT and payload['config'] == TINY.to_dict()
    with pytest.raises(CheckpointError, match="metadata meta\\['when'\\] is a object"):
        save_checkpoint(tmp_path / 'bad.pt', DeblurSRNet(TINY), TINY, when=object())


def test_loading_names_what_is_wrong(tmp_path) -> None:
    with pytest.raises(CheckpointError, match=r'no checkpoint at .*missing\.pt'):
        load_checkpoint(tmp_path / 'missing.pt')
    (tmp_path / 'text.pt').write_text('not a checkpoint')
    with pytest.raises(CheckpointError, match='is not a loadable checkpoint'):
        load_checkpoint(tmp_path / 'text.pt')
    torch.save({'format': 'deblursr-checkpoint-v1'}, tmp_path / 'old.pt')
    with pytest.raises(CheckpointError, match='written by an earlier model definition'):
        load_checkpoint(tmp_path / 'old.pt')
    torch.save({'state_dict': {}}, tmp_path / 'other.pt')
    with pytest.raises(CheckpointError, match='is not a DeblurSR checkpoint'):
        load_checkpoint(tmp_path / 'other.pt')
    payload = torch.load(save_checkpoint(tmp_path / 'm.pt', DeblurSRNet(TINY), TINY))
    payload['config']['n_segments'] = 4
    torch.save(payload, tmp_path / 'mismatch.pt')
    with pytest.raises(CheckpointError, match='the weights do not match the config'):
        load_checkpoint(tmp_path / 'mismatch.pt')
    payload['config']['future_option'] = 1
    torch.save(payload, tmp_path / 'future.pt')
    with pytest.raises(CheckpointError, match=r"unknown ModelConfig keys \['future_option'\]"):
        load_checkpoint(tmp_path / 'future.pt')


def test_a_checkpoint_that_would_run_code_is_refused(tmp_path) -> None:
    class Payload:
        def __reduce__(self):
            return (print, ('this must never run',))

    torch.save({'format': CHECKPOINT_FORMAT, 'x': Payload()}, tmp_path / 'evil.pt')
    with pytest.raises(CheckpointError, match='not a loadable checkpoint'):
        load_checkpoint(tmp_path / 'evil.pt')
