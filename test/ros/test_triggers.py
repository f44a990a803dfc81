"""Trigger exposures: pulses from EXT_TRIGGER edges, each frame paired with the pulse nearest its
stamp (within half a period), decided only once no nearer pulse can come, and a clear reason when
none fits."""

from __future__ import annotations

import numpy as np
import pytest

from deblursr_ros.decoders import TRIGGER_DTYPE
from deblursr_ros.triggers import TriggerExposures

MS = 1_000_000


def edges(times_ms, values, channel: int = 0) -> np.ndarray:
    out = np.zeros(len(times_ms), TRIGGER_DTYPE)
    out['t'] = np.asarray(times_ms, np.int64) * MS
    out['edge'] = values
    out['id'] = channel
    return out


def pulses_every_25_ms(n: int, width_ms: int = 20, channel: int = 0, active_high: bool = True):
    times = [t for k in range(n) for t in (25 * k, 25 * k + width_ms)]
    values = [1, 0] * n if active_high else [0, 1] * n
    return edges(times, values, channel)


@pytest.mark.parametrize(('position', 'stamp_ms'), [('mid', 60), ('start', 50), ('end', 70)])
def test_a_frame_gets_the_pulse_nearest_its_stamp(position: str, stamp_ms: int) -> None:
    triggers = TriggerExposures()
    triggers.add(pulses_every_25_ms(4))
    pairing = triggers.pair(stamp_ms * MS + 3 * MS, position)  # a stamp 3 ms off
    assert pairing.status == 'paired' and pairing.window == (50 * MS, 70 * MS)


def test_the_pairing_waits_until_no_nearer_pulse_can_come() -> None:
    triggers = TriggerExposures()
    triggers.add(pulses_every_25_ms(3))  # pulses at 0, 25, 50 ms
    assert triggers.pair(72 * MS, 'mid').status == 'wait'  # the pulse at 75 may still come
    triggers.add(edges([75], [1]))
    assert triggers.pair(72 * MS, 'mid').status == 'wait'  # ... and it is not closed yet
    triggers.add(edges([95], [0]))
    assert triggers.pair(72 * MS, 'mid').window == (50 * MS, 70 * MS)  # 60 was nearer than 85


def test_a_frame_far_from_every_pulse_is_missing_with_the_distance() -> None:
    triggers = TriggerExposures()
    triggers.add(pulses_every_25_ms(4))
    triggers.advance(500 * MS)
    pairing = triggers.pair(300 * MS, 'mid')
    assert pairing.status == 'missing'
    assert 'nearest trigger pulse is -215.000 ms from the frame stamp' in pairing.reason


def test_only_the_chosen_channel_counts_and_the_missing_reason_names_the_others() -> None:
    triggers = TriggerExposures(channel=0)
    triggers.add(pulses_every_25_ms(4, channel=6))
    assert triggers.pair(60 * MS, 'mid').status == 'wait'
    assert 'no trigger edge on channel 0 arrived (edges came on channels [6]' in (
        triggers.describe_missing()
    )


def test_an_active_low_exposure_starts_on_the_falling_edge() -> None:
    triggers = TriggerExposures(start_edge='falling')
    triggers.add(pulses_every_25_ms(4, active_high=False))
    assert triggers.pair(60 * MS, 'mid').window == (50 * MS, 70 * MS)


def test_the_real_evt3_recording_has_1_khz_pulses_of_half_a_millisecond(real_data) -> None:
    from deblursr_ros.bagio import open_bag
    from deblursr_ros.decoders import EventDecoder

    decoder, triggers = EventDecoder(), TriggerExposures(channel=6)
    with open_bag(real_data / 'ros_event_camera_py' / 'test_events_1') as bag:
        for _topic, msgtype, _t, raw in bag.messages():
            decoder.decode(bag.deserialize(raw, msgtype))
            triggers.add(decoder.last_triggers)
    assert triggers.period_ns() == MS
    starts, ends = np.array(list(triggers.pulses)).T
    assert set((ends - starts).tolist()) == {MS // 2}
