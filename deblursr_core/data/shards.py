"""Sample shards on disk: one ``.npz`` per shard (uncompressed; events concatenated with offsets)
and a
``meta.json`` per split directory with the generating configuration, the sources and their
licences."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from deblursr_core.errors import InputError
from deblursr_core.events import EVENT_DTYPE

__all__ = ['list_shards', 'read_meta', 'read_shard', 'write_meta', 'write_shard']

# contrast (2,): the sensor's (ON, OFF) thresholds; read_noise: the blurry frame's noise std
_FRAME_KEYS = (
    'blurry', 'sharp', 'sharp_hr', 'gt_t_ns', 'exposure_ns', 'seed', 'contrast', 'read_noise',
)  # fmt: skip
META_NAME = 'meta.json'


def write_shard(path: str | Path, samples: list[dict[str, Any]]) -> None:
    """Stack per-sample arrays; events of all samples in one array, sample i at
    offsets[i]:offsets[i+1]."""
    if not samples:
        raise InputError(f'no samples to write to {path}')
    arrays: dict[str, NDArray] = {}
    for key in _FRAME_KEYS:
        if key in samples[0]:
            arrays[key] = np.stack([np.asarray(s[key]) for s in samples])
    counts = [len(s['events']) for s in samples]
    arrays['event_offsets'] = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
    arrays['events'] = np.concatenate([s['events'] for s in samples]).astype(EVENT_DTYPE)
    arrays['source'] = np.array([s['source'] for s in samples])
    path = Path(path)
    tmp = path.with_suffix('.tmp.npz')
    np.savez(tmp, **arrays)
    tmp.replace(path)


def read_shard(path: str | Path) -> list[dict[str, Any]]:
    """The samples of one shard, as written (events are views into one array)."""
    with np.load(path, allow_pickle=False) as z:
        data = {k: z[k] for k in z.files}
    offsets = data['event_offsets']
    out = []
    for i in range(len(offsets) - 1):
        sample = {k: data[k][i] for k in _FRAME_KEYS if k in data}
        sample['events'] = data['events'][offsets[i] : offsets[i + 1]]
        sample['source'] = str(data['source'][i])
        out.append(sample)
    return out


def list_shards(split_dir: str | Path) -> list[Path]:
    shards = sorted(Path(split_dir).glob('shard_*.npz'))
    if not shards:
        raise InputError(
            f'no shard_*.npz in {split_dir}: generate it with `deblursr dataset --out DIR` first'
        )
    return shards


def write_meta(split_dir: str | Path, meta: dict[str, Any]) -> None:
    (Path(split_dir) / META_NAME).write_text(json.dumps(meta, indent=2, sort_keys=True) + '\n')


def read_meta(split_dir: str | Path) -> dict[str, Any]:
    path = Path(split_dir) / META_NAME
    if not path.exists():
        raise InputError(f'{path} missing: is {split_dir} a split written by `deblursr dataset`?')
    return json.loads(path.read_text())
