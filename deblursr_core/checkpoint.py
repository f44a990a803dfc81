"""Checkpoints: weights + the ModelConfig dictionary + plain metadata, in one torch file.

Loading uses ``torch.load(weights_only=True)``: a checkpoint holds tensors and plain Python types
only and can run no code.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import torch
from torch import nn

from deblursr_core.errors import CheckpointError, ConfigError
from deblursr_core.network.build import Network, build_network
from deblursr_core.network.config import ModelConfig

__all__ = ['CHECKPOINT_FORMAT', 'load_checkpoint', 'save_checkpoint']

CHECKPOINT_FORMAT = 'deblursr-checkpoint-v2'
# v1 files came from an earlier model definition (backbone_scale > 1 took log1p before pooling and
# upsampled width logits, not keypoints): their weights would load but compute something else.
_RETIRED_FORMATS = {'deblursr-checkpoint-v1'}
_PLAIN = (str, int, float, bool, type(None))


def _check_plain(value: Any, where: str) -> None:
    if isinstance(value, _PLAIN):
        return
    if isinstance(value, (list, tuple)):
        for i, item in enumerate(value):
            _check_plain(item, f'{where}[{i}]')
        return
    if isinstance(value, dict):
        for key, item in value.items():
            if not isinstance(key, str):
                raise CheckpointError(f'metadata key {where}[{key!r}] must be a str')
            _check_plain(item, f'{where}[{key!r}]')
        return
    raise CheckpointError(
        f'metadata {where} is a {type(value).__name__}; only str, int, float, bool, None, '
        'lists and dicts of them can be loaded with weights_only=True: convert it first'
    )


def save_checkpoint(
    path: str | os.PathLike[str], model: nn.Module, cfg: ModelConfig, **meta: Any
) -> Path:
    """Write weights, ``cfg.to_dict()`` and ``meta`` (plain types only) to ``path``
    atomically (write to a temporary file, then rename)."""
    _check_plain(meta, 'meta')
    model = getattr(model, 'module', model)  # unwrap DistributedDataParallel
    state = {k: v.detach().cpu().contiguous() for k, v in model.state_dict().items()}
    payload = {
        'format': CHECKPOINT_FORMAT,
        'config': cfg.to_dict(),
        'state_dict': state,
        'meta': meta,
    }
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + '.tmp')
    torch.save(payload, tmp)
    os.replace(tmp, path)
    return path


def load_checkpoint(
    path: str | os.PathLike[str], device: str | torch.device = 'cpu'
) -> tuple[Network, ModelConfig, dict[str, Any]]:
    """Load a checkpoint written by ``save_checkpoint``: the model (eval mode, on ``device``), its
    config and its metadata."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f'no checkpoint at {path}: check the path')
    try:
        payload = torch.load(path, map_location='cpu', weights_only=True)
    except Exception as error:  # torch raises many types for a bad file
        raise CheckpointError(
            f'{path} is not a loadable checkpoint ({type(error).__name__}: {error}); only '
            'files written by save_checkpoint load, and they must hold plain types only'
        ) from error
    if isinstance(payload, dict) and payload.get('format') in _RETIRED_FORMATS:
        raise CheckpointError(
            f'{path} was written by an earlier model definition ({payload["format"]}); its '
            f'weights do not fit the current code ({CHECKPOINT_FORMAT}): retrain the model'
        )
    if not isinstance(payload, dict) or payload.get('format') != CHECKPOINT_FORMAT:
        found = payload.get('format') if isinstance(payload, dict) else type(payload).__name__
        raise CheckpointError(
            f'{path} is not a DeblurSR checkpoint: expected format {CHECKPOINT_FORMAT!r}, '
            f'found {found!r}'
        )
    try:
        cfg = ModelConfig.from_dict(payload['config'])
    except (ConfigError, TypeError) as error:
        raise CheckpointError(f'{path}: its config does not load: {error}') from error
    model = build_network(cfg)
    try:
        model.load_state_dict(payload['state_dict'], strict=True)
    except RuntimeError as error:
        raise CheckpointError(
            f'{path}: the weights do not match the config it carries: {error}'
        ) from error
    model.to(torch.device(device)).eval()
    return model, cfg, dict(payload.get('meta', {}))
