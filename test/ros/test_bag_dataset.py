"""Training data from a bag with frames and events (the real DAVIS346 recording, converted)."""

from __future__ import annotations

import numpy as np
from recordings import needs, real

from deblursr_core.data import read_shard
from deblursr_core.sim import read_aedat4_frames_events
from deblursr_ros.bag_dataset import convert_bag, main
from deblursr_ros.tools.aedat_to_bag import convert_aedat

REAL_AEDAT = real('davis346_aedat4', 'davis346_cars_sample.aedat4')


@needs(REAL_AEDAT)
def test_bag_with_frames_and_events_becomes_blocks_with_its_events(tmp_path):
    convert_aedat(REAL_AEDAT, tmp_path / 'bag')
    out = convert_bag(tmp_path / 'bag', tmp_path / 'real', n_frames=2)
    samples = read_shard(out / 'shard_00000.npz')
    frames, frame_t, events = read_aedat4_frames_events(REAL_AEDAT)
    assert len(samples) == 2  # 4 APS frames -> 2 blocks of 2
    assert np.array_equal(samples[0]['gt_t_ns'], frame_t[:2])
    assert np.abs(samples[1]['sharp'] / 255.0 - frames[2:4]).max() <= 0.5 / 255 + 1e-6
    t0, t1 = samples[0]['exposure_ns']
    expected = events[(events['t'] >= t0) & (events['t'] <= t1)]
    assert len(samples[0]['events']) == len(expected) > 0


def test_a_missing_bag_is_a_clear_error_and_exit_status_2(tmp_path, capsys) -> None:
    assert main([str(tmp_path / 'nothing'), str(tmp_path / 'out')]) == 2
    assert 'error:' in capsys.readouterr().err
