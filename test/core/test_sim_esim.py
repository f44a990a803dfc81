"""The event simulator's invariants: silence on static scenes, counts that integrate the log
change,
noise at the rate set, the refractory rule, and agreement with a slow per-pixel reference."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from recordings import needs, real

from deblursr_core.errors import ConfigError, InputError
from deblursr_core.events import EVENT_DTYPE, validate_events
from deblursr_core.sim import (
    EventSimulator,
    SimConfig,
    estimate_contrast_threshold,
    simulate_events,
)
from deblursr_core.sim.noise import apply_refractory

REAL_AEDAT = real('davis346_aedat4', 'davis346_cars_sample.aedat4')


def _ramp_video(n_frames: int = 40, height: int = 12, width: int = 16, seed: int = 0):
    rng = np.random.default_rng(seed)
    start, end = rng.random((2, height, width))
    s = np.linspace(0.0, 1.0, n_frames)[:, None, None]
    wiggle = 0.3 * np.sin(6.0 * s + rng.random((height, width)) * 6.0)
    frames = np.clip(start + (end - start) * s + wiggle, 0.0, 1.0)
    t_ns = np.arange(n_frames, dtype=np.int64) * 1_000_000
    return frames, t_ns


def _signed_count(events, height, width, c_pos, c_neg):
    change = np.zeros(height * width)
    idx = events['y'].astype(np.int64) * width + events['x']
    np.add.at(change, idx, np.where(events['p'] > 0, c_pos, -c_neg))
    return change.reshape(height, width)


def test_static_scene_without_noise_makes_no_events():
    frame = np.random.default_rng(1).random((20, 30))
    frames = np.repeat(frame[None], 10, axis=0)
    events = simulate_events(
        frames, np.arange(10) * 10_000_000, SimConfig(threshold_sigma=0.03), rng=0
    )
    assert events.dtype == EVENT_DTYPE
    assert len(events) == 0


@pytest.mark.parametrize('c_pos, c_neg', [(0.2, 0.2), (0.15, 0.3)])
def test_signed_count_times_threshold_reproduces_log_change_within_one_threshold(c_pos, c_neg):
    frames, t_ns = _ramp_video()
    cfg = SimConfig(contrast_pos=c_pos, contrast_neg=c_neg)
    events = simulate_events(frames, t_ns, cfg, rng=0)
    validate_events(events, 12, 16)
    log = np.log(frames + cfg.eps)
    reconstructed = _signed_count(events, 12, 16, c_pos, c_neg)
    residual = (log[-1] - log[0]) - reconstructed
    assert len(events) > 500
    assert np.all(residual < c_pos + 1e-9) and np.all(residual > -c_neg - 1e-9)


def test_per_pixel_thresholds_keep_the_invariant_with_their_own_values():
    frames, t_ns = _ramp_video(seed=3)
    cfg = SimConfig(contrast_pos=0.2, contrast_neg=0.2, threshold_sigma=0.05)
    sim = EventSimulator(12, 16, cfg, rng=7)
    sim.reset(frames[0], int(t_ns[0]))
    events = np.concatenate(
        [sim.step(f, int(t)) for f, t in zip(frames[1:], t_ns[1:], strict=True)]
    )
    c_pos, c_neg = sim.c_pos.reshape(12, 16), sim.c_neg.reshape(12, 16)
    assert c_pos.std() > 0.02  # the mismatch is really there
    change = np.zeros((12, 16))
    np.add.at(
        change,
        (events['y'], events['x']),
        np.where(events['p'] > 0, 1.0, 0.0) * c_pos[events['y'], events['x']],
    )
    np.add.at(
        change,
        (events['y'], events['x']),
        -np.where(events['p'] < 0, 1.0, 0.0) * c_neg[events['y'], events['x']],
    )
    log = np.log(frames + cfg.eps)
    residual = (log[-1] - log[0]) - change
    assert np.all(residual < c_pos + 1e-9) and np.all(residual > -c_neg - 1e-9)


def _reference_pixel_events(
    log: np.ndarray, t_ns: np.ndarray, c: float
) -> list[tuple[float, int]]:
    """Slow ESIM for one pixel: walk each frame interval crossing by crossing."""
    ref, out = log[0], []
    for k in range(1, len(log)):
        a, b = log[k - 1], log[k]
        while b - ref >= c:
            ref += c
            out.append((t_ns[k - 1] + (ref - a) / (b - a) * (t_ns[k] - t_ns[k - 1]), 1))
        while ref - b >= c:
            ref -= c
            out.append((t_ns[k - 1] + (ref - a) / (b - a) * (t_ns[k] - t_ns[k - 1]), -1))
    return out


@settings(max_examples=25, deadline=None)
@given(st.lists(st.floats(0.0, 1.0), min_size=3, max_size=12), st.floats(0.05, 0.5))
def test_vectorized_crossings_match_a_slow_per_pixel_reference(values, c):
    # A small drift keeps a return to the very same level (a floating-point tie) out of the
    # comparison.
    frames = (np.asarray(values, dtype=np.float64) + 1e-3 * np.arange(len(values)))[:, None, None]
    t_ns = np.arange(len(values), dtype=np.int64) * 1_000_000
    events = simulate_events(frames, t_ns, SimConfig(contrast_pos=c, contrast_neg=c), rng=0)
    expected = _reference_pixel_events(np.log(frames[:, 0, 0] + 0.01), t_ns, c)
    assert [int(p) for p in events['p']] == [p for _, p in expected]
    assert np.allclose(events['t'], [t for t, _ in expected], atol=1.0)


def test_background_noise_rate_comes_out_as_set():
    frames = np.full((2, 50, 40), 0.5)
    cfg = SimConfig(noise_rate_hz=5.0)
    events = simulate_events(frames, np.array([0, 2_000_000_000]), cfg, rng=0)
    expected = 5.0 * 2.0 * 50 * 40  # rate x seconds x pixels = 20,000
    assert abs(len(events) - expected) < 4 * np.sqrt(expected)
    assert abs(np.mean(events['p'] > 0) - 0.5) < 0.02
    validate_events(events, 50, 40)


def test_hot_pixels_fire_at_their_rate_and_only_there():
    frames = np.full((2, 40, 50), 0.5)
    cfg = SimConfig(hot_pixel_fraction=0.01, hot_pixel_rate_hz=200.0)
    sim = EventSimulator(40, 50, cfg, rng=4)
    sim.reset(frames[0], 0)
    events = sim.step(frames[1], 1_000_000_000)
    pixels = events['y'].astype(np.int64) * 50 + events['x']
    assert set(np.unique(pixels)) <= set(sim.hot_pixels.tolist())
    expected = 200.0 * 1.0 * 20
    assert abs(len(events) - expected) < 4 * np.sqrt(expected)


def test_refractory_period_drops_events_closer_than_it_to_the_last_kept_one():
    # One pixel, events at 0, 40, 90, 130, 200 us with a 100 us refractory period: kept 0, 130 (90
    # is
    # only 90 after 0; 130 is 130 after 0 and the dropped 90 does not count), 200 is 70 after 130.
    t = np.array([0, 40, 90, 130, 200, 240], dtype=np.int64) * 1000
    pix = np.zeros(6, dtype=np.int64)
    keep = apply_refractory(pix, t, np.full(1, -(10**12), dtype=np.int64), 100_000)
    assert keep.tolist() == [True, False, False, True, False, True]


def test_refractory_period_leaves_no_two_events_of_a_pixel_closer_than_it():
    frames, t_ns = _ramp_video(n_frames=30, seed=5)
    cfg = SimConfig(contrast_pos=0.05, contrast_neg=0.05, refractory_ns=2_000_000)
    events = simulate_events(frames, t_ns, cfg, rng=0)
    dense = simulate_events(frames, t_ns, SimConfig(contrast_pos=0.05, contrast_neg=0.05), rng=0)
    assert 0 < len(events) < len(dense)
    pixels = events['y'].astype(np.int64) * 16 + events['x']
    order = np.lexsort((events['t'], pixels))
    same = pixels[order][1:] == pixels[order][:-1]
    assert np.all(np.diff(events['t'][order])[same] >= 2_000_000)


def test_simulation_is_deterministic_for_a_seed():
    frames, t_ns = _ramp_video()
    cfg = SimConfig(threshold_sigma=0.03, noise_rate_hz=2.0, refractory_ns=100_000)
    a = simulate_events(frames, t_ns, cfg, rng=11)
    b = simulate_events(frames, t_ns, cfg, rng=11)
    assert np.array_equal(a, b)


def test_invalid_configuration_and_input_are_named():
    with pytest.raises(ConfigError, match=r'SimConfig.contrast_pos must be > 0, got -0.1'):
        SimConfig(contrast_pos=-0.1)
    with pytest.raises(ConfigError, match=r"unknown SimConfig keys \['threshold'\]"):
        SimConfig.from_dict({'threshold': 0.2})
    with pytest.raises(InputError, match=r'is not after the previous frame'):
        simulate_events(np.zeros((2, 3, 3)), np.array([5, 5]))
    with pytest.raises(InputError, match=r'frame of shape \(3, 4\) given to a 3x3 sensor'):
        sim = EventSimulator(3, 3)
        sim.reset(np.zeros((3, 4)), 0)


@needs(REAL_AEDAT)
def test_default_threshold_is_what_the_real_davis346_recording_gives():
    from deblursr_core.sim import DEFAULT_CONTRAST_THRESHOLD, read_aedat4_frames_events

    frames, frame_t, events = read_aedat4_frames_events(REAL_AEDAT)
    estimate = estimate_contrast_threshold(frames, frame_t, events)
    assert estimate.n_pixels > 500
    assert abs(estimate.contrast - DEFAULT_CONTRAST_THRESHOLD) < 0.01


def test_simulate_cli_writes_the_events_of_a_frame_file(tmp_path):
    from deblursr_core.cli import main as cli_main

    frames, t_ns = _ramp_video()
    video = np.round(frames * 255).astype(np.uint8)
    np.savez(tmp_path / 'video.npz', frames=video, t_ns=t_ns)
    argv = [
        'simulate',
        '--frames',
        str(tmp_path / 'video.npz'),
        '--out',
        str(tmp_path / 'ev.npz'),
        '--contrast',
        '0.2',
    ]
    assert cli_main(argv) == 0
    with np.load(tmp_path / 'ev.npz') as z:
        events = z['events']
    expected = simulate_events(
        video.astype(np.float32) / 255.0,
        t_ns,
        SimConfig(contrast_pos=0.2, contrast_neg=0.2),
        rng=0,
    )
    assert len(events) > 0
    assert np.array_equal(events, expected)


def test_leak_events_are_on_events_at_the_leak_rate() -> None:
    from deblursr_core.sim import EventSimulator, SimConfig

    cfg = SimConfig(leak_rate_hz=5.0)
    sim = EventSimulator(50, 60, cfg, np.random.default_rng(0))
    frame = np.full((50, 60), 0.5)
    sim.reset(frame, 0)
    events = np.concatenate([sim.step(frame, k * 100_000_000) for k in range(1, 11)])  # 1 s
    assert events.size and np.all(events['p'] == 1)  # a static scene: leak only, all ON
    assert events.size == pytest.approx(5.0 * 50 * 60, rel=0.1)
    with pytest.raises(Exception, match='leak_rate_hz must be >= 0'):
        SimConfig(leak_rate_hz=-1.0)
