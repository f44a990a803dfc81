"""/diagnostics as a pure function: WARN with no input at all, when one input is silent, and on a
new fault or drop; OK otherwise; no value is ever NaN."""

from __future__ import annotations

import math

import pytest

from deblursr_ros.diagnostics import (
    NOT_MEASURED,
    DiagnosticsSnapshot,
    build_statuses,
    input_silence,
    new_problems,
)

NEVER = float('-inf')


def snapshot(**changes) -> DiagnosticsSnapshot:
    base = dict(
        now_s=100.0,
        started_s=90.0,
        silence_s=2.0,
        last_events_s=99.5,
        last_frames_s=99.5,
        rates={'events': 1e5, 'event_packets': 1e3, 'frames': 20.0},
        faults={},
        dropped={},
        seen_before={},
    )
    return DiagnosticsSnapshot(**{**base, **changes})


def test_no_input_at_all_is_a_warning_not_ok() -> None:
    entries, _ = build_statuses(snapshot(last_events_s=NEVER, last_frames_s=NEVER))
    assert (entries[0].level, entries[0].message) == ('warn', 'no input')


def test_just_after_start_silence_is_not_yet_a_warning() -> None:
    s = snapshot(started_s=99.5, last_events_s=NEVER, last_frames_s=NEVER)
    assert input_silence(s) is None


def test_one_silent_input_is_named() -> None:
    assert input_silence(snapshot(last_frames_s=NEVER)) == 'events without frames'
    assert input_silence(snapshot(last_events_s=50.0)) == 'frames without events'


def test_healthy_input_is_ok_and_unmeasured_latencies_read_n_a_not_nan() -> None:
    entries, _ = build_statuses(snapshot())
    assert [e.level for e in entries] == ['ok', 'ok', 'ok']
    values = {k: v for e in entries for k, v in e.values.items()}
    assert values['latency_p50_ms'] == values['inference_p99_ms'] == NOT_MEASURED
    assert values['frames_minus_events_s'] == NOT_MEASURED
    assert not any(isinstance(v, float) and not math.isfinite(v) for v in values.values())


def test_a_new_fault_or_drop_warns_once_and_the_counts_carry_over() -> None:
    s = snapshot(faults={'lost_packets': 3}, dropped={'clock_mismatch': 1})
    entries, seen = build_statuses(s)
    assert (entries[0].level, entries[0].message) == ('warn', 'fault lost_packets')
    assert (entries[1].level, entries[1].message) == ('warn', 'dropped clock_mismatch')
    assert entries[1].values['dropped_clock_mismatch'] == 1
    again, _ = build_statuses(
        snapshot(faults={'lost_packets': 3}, dropped={'clock_mismatch': 1}, seen_before=seen)
    )
    assert [e.level for e in again] == ['ok', 'ok', 'ok']


def test_the_clock_values_say_which_clock_and_how_far_apart() -> None:
    entries, _ = build_statuses(
        snapshot(
            clock_chosen='header',
            clock_offset_ns=1_665_782_651 * 10**9,
            header_minus_event_ns=1_665_782_651 * 10**9 + 300_000,
            frames_minus_events_ns=-1_700_000_000 * 10**9,
            latency_s=(0.03, 0.05),
        )
    )
    values = entries[0].values
    assert values['event_clock'] == 'auto (header)'
    assert (
        values['clock_offset_s'] == 1_665_782_651.0 and values['frames_minus_events_s'] == -1.7e9
    )
    assert entries[2].values['latency_p50_ms'] == 30.0


def test_new_problems_lists_only_what_grew() -> None:
    assert new_problems({'fault a': 2, 'fault b': 1}, {'fault a': 2}) == ['fault b']


def _inference(statuses) -> dict:
    return dict(next(s for s in statuses if 'inference' in s.name.lower()).values)


def test_the_contrast_threshold_and_its_source_are_reported() -> None:
    from deblursr_ros.model_loading import threshold_report

    class Estimating:
        def __init__(self) -> None:
            self.last_threshold = {
                'on': 0.21,
                'off': 0.21,
                'source': 'estimated',
                'estimate': (0.19, 0.23),
            }

    statuses, _ = build_statuses(snapshot(threshold=threshold_report(Estimating())))
    values = _inference(statuses)
    assert values['contrast_threshold_on'] == 0.21
    assert values['contrast_threshold_source'] == 'estimated'
    assert values['contrast_threshold_window_estimate_on'] == 0.19
    assert values['contrast_threshold_window_estimate_off'] == 0.23
    before_any_window, _ = build_statuses(snapshot())
    assert _inference(before_any_window)['contrast_threshold_source'] == NOT_MEASURED


def test_edi_reports_its_c_and_a_raw_count_model_says_it_takes_none() -> None:
    from deblursr_core import EDI
    from deblursr_ros.model_loading import threshold_report

    edi = EDI(c=0.3)
    assert threshold_report(edi) == {}  # nothing deblurred yet
    edi.last_c = 0.3
    assert threshold_report(edi)['contrast_threshold_source'] == 'given'

    class RawCounts:
        def __init__(self) -> None:
            self.last_threshold = {'on': None, 'off': None, 'source': 'unused'}

    assert threshold_report(RawCounts()) == {'contrast_threshold_source': 'not used by this model'}


def test_the_threshold_parameters_reach_the_model() -> None:
    from deblursr_ros.model_loading import load_model

    d = load_model(
        'fast', contrast_threshold=0.2, contrast_threshold_off=0.3, threshold_smoothing=0.5
    )
    assert d.contrast_threshold == (0.2, 0.3)
    assert d.threshold_tracker.smoothing == 0.5
    assert load_model('fast').contrast_threshold is None  # 0 = estimated
    assert load_model(
        'edi', contrast_threshold=0.2, contrast_threshold_off=0.45
    ).c == pytest.approx(0.3)
