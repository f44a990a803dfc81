"""Generate a synthetic split: seeded, deterministic (sample i depends only on the seed, the split
and i),
train/test separated by source image, written as shards with a progress bar."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from deblursr_core.data.randomize import Randomization, draw_sample
from deblursr_core.data.scene import random_scene
from deblursr_core.data.shards import write_meta, write_shard
from deblursr_core.data.sources import SPLITS, sources_for_split
from deblursr_core.data.synth import SampleConfig, make_sample
from deblursr_core.errors import InputError

__all__ = ['generate_sample', 'generate_split']

_SPLIT_SALT = {'train': 0, 'test': 1, 'eval': 2}


def generate_sample(
    split: str,
    index: int,
    seed: int,
    cfg: SampleConfig,
    randomize: Randomization | None = None,
) -> dict[str, Any]:
    """Sample ``index`` of ``split``: its own RNG stream, so shards can be made in any order or in
    parallel. With ``randomize`` the sensor, exposure, motion and scene sources are drawn per
    sample (data/randomize.py); ``cfg`` gives the rest (size, frames, rates)."""
    sources = sources_for_split(split, randomized=randomize is not None)
    rng = np.random.default_rng([seed, _SPLIT_SALT[split], index])
    background = sources[index % len(sources)].name  # every source in turn
    names = tuple(s.name for s in sources)
    if randomize is not None:
        cfg, background, names = draw_sample(rng, cfg, randomize, names)
    scene = random_scene(
        rng,
        cfg.height,
        cfg.width,
        background,
        names,
        cfg.max_objects,
        cfg.camera_speed,
        cfg.object_speed,
    )
    sample = make_sample(scene, cfg, rng)
    sample['source'] = background
    sample['seed'] = np.int64(index)
    return sample


def generate_split(
    out_dir: str | Path,
    split: str,
    n_samples: int,
    cfg: SampleConfig,
    seed: int = 0,
    shard_size: int = 64,
    progress: bool = True,
    randomize: Randomization | None = None,
    sizes: tuple[tuple[int, int], ...] = (),
) -> Path:
    """Write ``n_samples`` of ``split`` into ``out_dir/shard_XXXXX.npz`` plus ``meta.json``.

    ``randomize``: draw each sample's sensor, exposure, motion and sources (data/randomize.py).
    ``sizes``: (height, width) of the shards in turn (a shard holds one size); () = cfg's."""
    if split not in SPLITS:
        raise InputError(f'split must be one of {SPLITS}, got {split!r}')
    if n_samples < 1 or shard_size < 1:
        raise InputError(
            f'need n_samples >= 1 and shard_size >= 1, got {n_samples} and {shard_size}'
        )
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    for old in out.glob('shard_*.npz'):
        old.unlink()
    bar = tqdm(total=n_samples, desc=f'{split} samples', disable=not progress, unit='sample')
    n_events = 0
    for shard_index, start in enumerate(range(0, n_samples, shard_size)):
        shard_cfg = cfg
        if sizes:
            height, width = sizes[shard_index % len(sizes)]
            shard_cfg = dataclasses.replace(cfg, height=int(height), width=int(width))
        samples = []
        for i in range(start, min(start + shard_size, n_samples)):
            samples.append(generate_sample(split, i, seed, shard_cfg, randomize))
            n_events += len(samples[-1]['events'])
            bar.update(1)
        write_shard(out / f'shard_{shard_index:05d}.npz', samples)
    bar.close()
    sources = sources_for_split(split, randomized=randomize is not None)
    write_meta(
        out,
        {
            'split': split,
            'n_samples': n_samples,
            'seed': seed,
            'shard_size': shard_size,
            'n_events': int(n_events),
            'sample_config': cfg.to_dict(),
            'randomization': randomize.to_dict() if randomize is not None else None,
            'sizes': [list(size) for size in sizes],
            'sources': [
                {
                    'name': s.name,
                    'origin': s.origin,
                    'licence': s.licence,
                    'provider': 'scikit-image data',
                }
                for s in sources
            ],
        },
    )
    return out
