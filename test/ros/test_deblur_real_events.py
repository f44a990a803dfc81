"""The Deblurrer on a real camera's events (bags/test_events_2: a hand-held DAVIS346, decoded as
the node decodes them): the events binned by band (voxel.BinnedEvents) give the frames the written
event tensor gives, for both shipped models, on windows from sparse to too dense for the binned
pass (where the tensor is taken)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import deblursr_core.deblurrer as deblurrer_module
from deblursr_core import Deblurrer
from deblursr_ros.bagio import open_bag
from deblursr_ros.decoders import EventDecoder

BAG = Path(__file__).resolve().parents[2] / 'bags' / 'test_events_2'
H, W = 260, 346


@pytest.fixture(scope='module')
def events() -> np.ndarray:
    decoder = EventDecoder()
    chunks = []
    with open_bag(BAG) as reader:
        for _, msgtype, _, raw in reader.messages():
            if msgtype == 'event_camera_msgs/msg/EventPacket':
                chunks.append(decoder.decode(reader.deserialize(raw, msgtype)))
    return np.concatenate(chunks)


@pytest.mark.parametrize('model', ['fast', 'default'])
def test_binned_real_events_give_the_tensors_frames(events, model, monkeypatch) -> None:
    binned_calls: list[int] = []
    real = deblurrer_module.bin_events
    monkeypatch.setattr(
        deblurrer_module, 'bin_events', lambda *a: binned_calls.append(len(a[0])) or real(*a)
    )
    deblurrer = Deblurrer.load(model)
    yy, xx = np.mgrid[0:H, 0:W].astype(np.float32)
    frame = 0.3 + 0.4 * (xx / W) * (0.5 + 0.5 * np.cos(yy / 17.0))  # any frame: the events differ
    t0 = int(events['t'][0])
    sizes = []
    for ms in (5, 40, 890):  # about 3 k, 25 k and 510 k events
        exposure = (t0 + 100_000_000, t0 + 100_000_000 + ms * 1_000_000)
        stamps = exposure[0] + np.arange(5, dtype=np.int64) * (ms * 1_000_000 // 4)  # exact ns
        deblurrer.binned_events = False
        want = deblurrer.deblur(frame, events, exposure, stamps, contrast_threshold=(0.3, 0.25))
        deblurrer.binned_events = True
        got = deblurrer.deblur(frame, events, exposure, stamps, contrast_threshold=(0.3, 0.25))
        np.testing.assert_array_equal(got, want)
        inside = (events['t'] >= exposure[0]) & (events['t'] <= exposure[1])
        sizes.append(int(inside.sum()))
    assert sizes[0] > 1000 and sizes[-1] > 300_000
    # `default` bins every window; `fast` the ones whose cells fit its pass's room (the last:
    # 1 M weights against room for 0.2 of 2.3 M cells)
    assert binned_calls == (sizes if model == 'default' else sizes[:2])
