"""Readers for real data: HQF-style HDF5 and frame/event streams become shards with the paper's HQF
protocol (blocks of 14 frames, blurry = their mean)."""

from __future__ import annotations

import h5py
import numpy as np
import pytest

from deblursr_core.data import DeblurDataset, read_shard
from deblursr_core.data.hqf import convert_hqf, read_hqf
from deblursr_core.data.real import samples_from_stream
from deblursr_core.errors import InputError
from deblursr_core.events import make_events


def _write_hqf(path, n_images=30, height=12, width=16, seed=0):
    rng = np.random.default_rng(seed)
    frame_t = 0.5 + np.arange(n_images) * 0.02  # seconds, 50 fps
    n_ev = 2000
    ts = np.sort(rng.uniform(0.49, frame_t[-1] + 0.01, n_ev))
    with h5py.File(path, 'w') as f:
        f.create_dataset('events/ts', data=ts)
        f.create_dataset('events/xs', data=rng.integers(0, width, n_ev).astype(np.int16))
        f.create_dataset('events/ys', data=rng.integers(0, height, n_ev).astype(np.int16))
        f.create_dataset('events/ps', data=rng.integers(0, 2, n_ev).astype(np.int8))
        images = rng.integers(0, 256, (n_images, height, width)).astype(np.uint8)
        for i, (image, t) in enumerate(zip(images, frame_t, strict=True)):
            ds = f.create_dataset(f'images/image{i:09d}', data=image)
            ds.attrs['timestamp'] = t
        f.attrs['sensor_resolution'] = (height, width)
    return images, frame_t, ts


def test_hqf_reader_gives_frames_times_and_events_in_nanoseconds(tmp_path):
    images, frame_t, ts = _write_hqf(tmp_path / 'rec.h5')
    frames, frame_t_ns, events = read_hqf(tmp_path / 'rec.h5')
    assert np.array_equal(np.rint(frames * 255).astype(np.uint8), images)
    assert np.array_equal(frame_t_ns, np.rint(frame_t * 1e9).astype(np.int64))
    assert len(events) == len(ts) and set(np.unique(events['p'])) == {-1, 1}


def test_hqf_blocks_of_14_frames_average_to_the_blurry_frame(tmp_path):
    images, _, _ = _write_hqf(tmp_path / 'rec.h5')
    out = convert_hqf([tmp_path / 'rec.h5'], tmp_path / 'real')
    samples = read_shard(out / 'shard_00000.npz')
    assert len(samples) == 2  # 30 frames -> two disjoint blocks of 14
    for k, s in enumerate(samples):
        block = images[14 * k : 14 * k + 14].astype(np.float64)
        assert np.abs(s['blurry'] - block.mean(0)).max() <= 0.5 + 1e-9
        assert np.array_equal(s['sharp'], images[14 * k : 14 * k + 14])
        t0, t1 = s['exposure_ns']
        assert t0 < s['gt_t_ns'][0] and s['gt_t_ns'][-1] < t1
        assert s['events']['t'].min() >= t0 and s['events']['t'].max() <= t1
    item = DeblurDataset(out)[1]
    # Frames at centres of 14 equal sub-intervals: tau from -13/14 to +13/14.
    assert np.allclose(item['tau'].numpy(), (2 * np.arange(14) + 1) / 14 - 1, atol=1e-6)


def test_stream_with_a_stride_overlaps_blocks():
    frames = np.random.default_rng(0).random((20, 4, 5)).astype(np.float32)
    t = np.arange(20, dtype=np.int64) * 1_000_000
    ev = make_events(t[1:], np.zeros(19, int), np.zeros(19, int), np.ones(19, int))
    blocks = list(samples_from_stream(frames, t, ev, n_frames=4, stride=2))
    assert len(blocks) == 9
    assert np.array_equal(blocks[1]['gt_t_ns'], t[2:6])


def test_reader_errors_name_what_is_missing(tmp_path):
    with h5py.File(tmp_path / 'bad.h5', 'w') as f:
        f.create_dataset('events/ts', data=np.zeros(3))
    with pytest.raises(InputError, match=r"has no 'events/xs': expected the HQF h5 layout"):
        read_hqf(tmp_path / 'bad.h5')
    frames = np.zeros((3, 4, 4), np.float32)
    with pytest.raises(InputError, match=r'3 frames are fewer than one block of n_frames=14'):
        list(samples_from_stream(frames, np.arange(3), make_events([], [], [], [])))


def test_dataset_cli_converts_hqf_files_into_shards(tmp_path):
    from deblursr_core.cli import main as cli_main

    _write_hqf(tmp_path / 'rec.h5', n_images=28)
    argv = ['dataset', '--from-hqf', str(tmp_path / 'rec.h5'), '--out', str(tmp_path / 'o')]
    assert cli_main(argv) == 0
    assert len(DeblurDataset(tmp_path / 'o')) == 2


def test_the_aedat_reader_names_a_missing_or_broken_file(tmp_path):
    from deblursr_core.data.aedat import read_aedat

    with pytest.raises(
        FileNotFoundError, match=r'no AEDAT4 file at .*: pass the path of a \.aedat4'
    ):
        read_aedat(tmp_path / 'none.aedat4')
    (tmp_path / 'bad.aedat4').write_bytes(b'not an aedat4 file')
    with pytest.raises(InputError, match=r'cannot decode .*bad.aedat4 as AEDAT4 .*is the file'):
        read_aedat(tmp_path / 'bad.aedat4')
