"""Synthetic scenes, shards, readers for real data (HQF HDF5, bags) and the torch Dataset."""

from __future__ import annotations

from deblursr_core.data.dataset import DeblurDataset
from deblursr_core.data.generate import generate_sample, generate_split
from deblursr_core.data.shards import list_shards, read_meta, read_shard, write_shard
from deblursr_core.data.sources import SOURCES, sources_for_split
from deblursr_core.data.synth import REALISTIC_SENSOR, SampleConfig, make_sample

__all__ = [
    'REALISTIC_SENSOR',
    'SOURCES',
    'DeblurDataset',
    'SampleConfig',
    'generate_sample',
    'generate_split',
    'list_shards',
    'make_sample',
    'read_meta',
    'read_shard',
    'sources_for_split',
    'write_shard',
]
