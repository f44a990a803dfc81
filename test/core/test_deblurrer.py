from __future__ import annotations

import numpy as np
import pytest
import torch

import deblursr_core.deblurrer as deblurrer_module
from deblursr_core import EDI, EVENT_DTYPE, Deblurrer
from deblursr_core.checkpoint import save_checkpoint
from deblursr_core.errors import ConfigError, EventError, InputError, ModelNotAvailableError
from deblursr_core.events import make_events
from deblursr_core.network import DeblurSRNet, ModelConfig

TINY = ModelConfig(feature_dim=16, unet_widths=(8, 16), decoder_out=8, head_depth=1)


@pytest.fixture
def deblurrer() -> Deblurrer:
    net = DeblurSRNet(TINY)
    with torch.no_grad():
        net.head.out.weight.normal_(0, 0.05)
    return Deblurrer.from_model(net, TINY)


def test_no_shipped_model_is_a_clear_error_not_random_weights(tmp_path, monkeypatch) -> None:
    monkeypatch.setattr(deblurrer_module, 'MODELS_DIR', tmp_path)
    for name in ('default', 'fast'):
        with pytest.raises(ModelNotAvailableError, match=f"no trained '{name}' model ships yet"):
            Deblurrer.load(name)


def test_a_shipped_or_any_checkpoint_loads(tmp_path, monkeypatch, scene) -> None:
    save_checkpoint(tmp_path / 'fast.pt', DeblurSRNet(TINY), TINY, note='test')
    monkeypatch.setattr(deblurrer_module, 'MODELS_DIR', tmp_path)
    assert Deblurrer.load('fast').meta == {'note': 'test'}
    d = Deblurrer.load(tmp_path / 'fast.pt', device='cpu')
    ts = np.array(scene.exposure, dtype=np.int64)
    frames = d.deblur(scene.blurry, scene.events, scene.exposure, ts)
    np.testing.assert_allclose(frames, np.stack([scene.blurry] * 2), atol=1e-6)  # untrained = B
    if not torch.cuda.is_available():
        with pytest.raises(
            InputError, match="device 'cuda' was asked for but CUDA is not available"
        ):
            Deblurrer.load(tmp_path / 'fast.pt', device='cuda')


@pytest.mark.parametrize('engine', ['net', 'edi'])
@pytest.mark.parametrize('scale', [1, 2])
def test_deblur_returns_frames_in_unit_range_at_both_ends_of_the_exposure(
    deblurrer, scene, engine, scale
) -> None:
    method = deblurrer if engine == 'net' else EDI()
    t0, t1 = scene.exposure
    ts = np.array([t0, (t0 + t1) // 2, t1], dtype=np.int64)
    frames = method.deblur(scene.blurry, scene.events, scene.exposure, ts, scale=scale)
    assert frames.shape == (3, 40 * scale, 48 * scale) and frames.dtype == np.float32
    assert frames.min() >= 0.0 and frames.max() <= 1.0


@pytest.mark.parametrize('engine', ['net', 'edi'])
def test_integer_frames_are_normalized_and_outside_events_ignored(
    deblurrer, scene, engine
) -> None:
    method = deblurrer if engine == 'net' else EDI(c=0.3)
    t0, t1 = scene.exposure
    ts = np.linspace(t0, t1, 5).astype(np.int64)
    reference = method.deblur(scene.blurry, scene.events, scene.exposure, ts)
    as_uint16 = np.round(scene.blurry * 65535).astype(np.uint16)
    np.testing.assert_allclose(
        method.deblur(as_uint16, scene.events, scene.exposure, ts), reference, atol=1e-4
    )
    as_uint8 = np.round(scene.blurry * 255).astype(np.uint8)
    assert method.deblur(as_uint8, scene.events, scene.exposure, ts).shape == reference.shape
    extra = make_events([t0 - 5, t1 + 5], [3, 4], [3, 4], [1, -1])
    more = np.sort(np.concatenate([scene.events, extra]), order='t', kind='stable')
    np.testing.assert_array_equal(method.deblur(scene.blurry, more, scene.exposure, ts), reference)


@pytest.mark.parametrize('engine', ['net', 'edi'])
def test_bad_input_raises_value_errors_naming_the_problem(deblurrer, scene, engine) -> None:
    method = deblurrer if engine == 'net' else EDI()
    b, ev, ex = scene.blurry, scene.events, scene.exposure
    ts = np.array([ex[0]], dtype=np.int64)
    nan = b.copy()
    nan[3, 4] = np.nan
    bad = [
        (
            (b[None], ev, ex, ts),
            InputError,
            r'2-D \(H, W\) grayscale frame, got shape \(1, 40, 48\)',
        ),
        ((b.astype(np.int32), ev, ex, ts), InputError, 'got dtype int32'),
        ((b + 1.5, ev, ex, ts), InputError, r'must be in \[0, 1\], found'),
        ((nan, ev, ex, ts), InputError, '1 NaN/inf values'),
        ((b[:20], ev, ex, ts), EventError, r'event y=39 is outside the image \(height 20\)'),
        ((b, ev['t'], ex, ts), EventError, 'must have dtype EVENT_DTYPE'),
        ((b, ev[::-1], ex, ts), EventError, 'must be sorted by t'),  # both ends inside
        ((b, ev, (ex[1], ex[0]), ts), InputError, 'must be after its start'),
        ((b, ev, (ex[0], ex[0]), ts), InputError, 'must be after its start'),
        ((b, ev, ex, ts - 1), InputError, r'outside the exposure \[1000000, 41000000\]'),
        ((b, ev, ex, ts.astype(np.float64)), InputError, 'timestamps must be integer ns'),
        (
            (b, ev, ex, ts[None]),
            InputError,
            r'timestamps must be 1-D int64 ns, got shape \(1, 1\)',
        ),
    ]
    for args, error, message in bad:
        with pytest.raises(error, match=message):
            method.deblur(*args)
        assert issubclass(error, ValueError)


def test_empty_timestamps_and_empty_events_are_fine(deblurrer, scene) -> None:
    out = deblurrer.deblur(scene.blurry, scene.events, scene.exposure, np.array([], np.int64))
    assert out.shape == (0, 40, 48)
    none = np.empty(0, dtype=EVENT_DTYPE)
    frames = deblurrer.deblur(scene.blurry, none, scene.exposure, np.array([scene.exposure[0]]))
    assert frames.shape == (1, 40, 48)


@pytest.mark.parametrize(
    'changes',
    [
        {'keypoints': 'heuristic'},
        {'representation': 'poly', 'poly_degree': 4},
        {'backbone_scale': 2, 'head_grid': 'subpixel', 'kernel_size': 1},
        {'voxel_mode': 'bilinear'},
    ],
)
def test_every_model_variant_runs_behind_the_same_api(scene, changes) -> None:
    cfg = TINY.replace(**changes)
    d = Deblurrer.from_model(DeblurSRNet(cfg), cfg)
    ts = np.array(scene.exposure, dtype=np.int64)
    frames = d.deblur(scene.blurry, scene.events, scene.exposure, ts, scale=4)
    assert frames.shape == (2, 160, 192)
    np.testing.assert_allclose(frames[:, ::4, ::4].mean(), scene.blurry.mean(), atol=0.01)


def test_long_timestamp_lists_render_in_chunks_with_the_same_result(
    deblurrer, scene, monkeypatch
) -> None:
    ts = np.linspace(*scene.exposure, 50).astype(np.int64)
    whole = deblurrer.deblur(scene.blurry, scene.events, scene.exposure, ts)
    monkeypatch.setattr(deblurrer_module, '_RENDER_CHUNK_PIXELS', 40 * 48 * 7)
    np.testing.assert_array_equal(
        deblurrer.deblur(scene.blurry, scene.events, scene.exposure, ts), whole
    )


def test_consecutive_deblurs_reuse_the_event_tensor_without_leaking_a_window(
    deblurrer, scene
) -> None:
    """The CPU event tensor is one reused buffer (voxel.Voxelizer): a window's result must not
    depend on the window before it, nor on a size change in between."""
    ts = np.linspace(*scene.exposure, 5).astype(np.int64)
    fresh = Deblurrer.from_model(deblurrer.model, TINY)
    expected = fresh.deblur(scene.blurry, scene.events[::2], scene.exposure, ts)
    deblurrer.deblur(scene.blurry, scene.events, scene.exposure, ts)
    deblurrer.deblur(scene.blurry[:20, :24], scene.events[:0], scene.exposure, ts)
    got = deblurrer.deblur(scene.blurry, scene.events[::2], scene.exposure, ts)
    np.testing.assert_array_equal(got, expected)


@pytest.mark.parametrize('threads', [2, 1])
def test_the_head_result_buffer_is_reused_per_thread_and_never_leaks_into_a_result(
    deblurrer, scene, threads
) -> None:
    """At several torch threads the per-pixel head writes into a buffer kept per thread
    (Deblurrer._head_buffer); on one its chunks are rendered as they come, with no such buffer.
    Either way a result stays what it was after later deblurs, and two threads deblurring
    different windows at once each get their own window's frames."""

    before = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        ts = np.linspace(*scene.exposure, 5).astype(np.int64)
        fresh = Deblurrer.from_model(deblurrer.model, TINY)
        windows = [scene.events, scene.events[::3]]
        expected = [fresh.deblur(scene.blurry, e, scene.exposure, ts) for e in windows]
        first = deblurrer.deblur(scene.blurry, windows[0], scene.exposure, ts)
        buffer = getattr(deblurrer._head_buffers, 'buffer', None)
        assert (buffer is None) == (threads == 1)
        deblurrer.deblur(scene.blurry, windows[1], scene.exposure, ts)
        assert getattr(deblurrer._head_buffers, 'buffer', None) is buffer  # reused, not remade
        np.testing.assert_array_equal(first, expected[0])
        _check_two_threads_at_once(deblurrer, scene, windows, ts, expected)
    finally:
        torch.set_num_threads(before)


@pytest.mark.parametrize('fused', [True, False])
def test_bf16_precision_runs_the_network_under_autocast_and_stays_close_to_fp32(
    scene, fused
) -> None:
    # The shipped default on the same inputs: fp32 and bf16 (both renderers: the fused CPU one
    # reads predict_cells, the torch one predict).
    frames = {}
    for precision in ('fp32', 'bf16'):
        d = Deblurrer.load('default', precision=precision)
        d.fused_render = fused
        ts = np.linspace(*scene.exposure, 5).astype(np.int64)
        frames[precision] = d.deblur(scene.blurry, scene.events, scene.exposure, ts)
        assert frames[precision].dtype == np.float32
    diff = np.abs(frames['bf16'] - frames['fp32'])
    assert diff.max() > 0  # bfloat16 did run
    # an 8-bit level is 3.9e-3; single pixels move more where a keypoint moves past a timestamp
    assert diff.mean() < 2e-3 and diff.max() < 0.2


def test_a_bad_precision_is_a_clear_error() -> None:
    with pytest.raises(ConfigError, match="precision must be one of \\['bf16', 'fp32'\\]"):
        Deblurrer.load('fast', precision='fp16')


def test_two_threads_give_one_threads_frames_and_thresholds(scene, monkeypatch) -> None:
    """At 2 threads the threshold estimate runs beside the event tensor and the normalization's
    target beside the network (compiled.start), the compiled passes in bands: the same
    thresholds, the stream's cadence, and frames within float32 rounding of one thread's."""
    import threading

    ran_on: list[str] = []
    real = deblurrer_module.estimate_thresholds

    def recorded(*args, **kwargs):
        ran_on.append(threading.current_thread().name)
        return real(*args, **kwargs)

    monkeypatch.setattr(deblurrer_module, 'estimate_thresholds', recorded)
    ts = np.linspace(*scene.exposure, 5).astype(np.int64)
    windows = [scene.events, scene.events[::2], scene.events[1::2]]
    kept = torch.get_num_threads()
    runs = {}
    try:
        for threads in (1, 2):
            torch.set_num_threads(threads)
            model = Deblurrer.load('fast', threshold_interval=2, frame_noise='auto')
            frames, used = [], []
            for events in windows:
                frames.append(model.deblur(scene.blurry, events, scene.exposure, ts))
                used.append(model.last_threshold)
            runs[threads] = frames, used, list(ran_on)
            ran_on.clear()
    finally:
        torch.set_num_threads(kept)
    (one, used_one, where_one), (two, used_two, where_two) = runs[1], runs[2]
    assert used_two == used_one
    assert ['estimate' in u for u in used_two] == [True, False, True]  # every 2nd window
    assert where_one == [threading.current_thread().name] * 2
    assert len(where_two) == 2 and all(name.startswith('deblursr') for name in where_two)
    for a, b in zip(one, two, strict=True):
        np.testing.assert_allclose(b, a, atol=2e-5)


@pytest.mark.parametrize('threads', [1, 2])
def test_binned_events_give_the_tensors_frames_and_are_taken_only_where_they_apply(
    scene, monkeypatch, threads
) -> None:
    """`fast` (the sub-pixel head at backbone scale 2) takes a window's events binned by band
    (voxel.BinnedEvents) instead of the written tensor: the same frames bit for bit, given and
    estimated thresholds; the tensor for a window too dense for the pooling pass's cells, and
    with the flip ensemble (which mirrors the tensor)."""
    binned_calls: list[int] = []
    real = deblurrer_module.bin_events
    monkeypatch.setattr(
        deblurrer_module, 'bin_events', lambda *a: binned_calls.append(1) or real(*a)
    )
    ts = np.linspace(*scene.exposure, 5).astype(np.int64)
    events = scene.events[::2]  # 6 k weights: within the cells' room at 40 x 48 (0.2 of 50 k)
    kept = torch.get_num_threads()
    try:
        torch.set_num_threads(threads)
        model = Deblurrer.load('fast')
        for c in (0.27, (0.32, 0.22), None):
            model.binned_events = False
            want = model.deblur(scene.blurry, events, scene.exposure, ts, contrast_threshold=c)
            assert not binned_calls
            model.binned_events = True
            got = model.deblur(scene.blurry, events, scene.exposure, ts, contrast_threshold=c)
            assert binned_calls == [1]
            binned_calls.clear()
            np.testing.assert_array_equal(got, want)
        h, w = scene.blurry.shape
        crowded = np.repeat(scene.events, -(-h * w * 26 // (10 * len(scene.events))))
        crowded['t'] = np.sort(crowded['t'])
        model.deblur(scene.blurry, crowded, scene.exposure, ts, contrast_threshold=0.27)
        assert not binned_calls  # more weights than the cells' room: the tensor
        flips = Deblurrer.load('fast', ensemble='flips')
        flips.deblur(scene.blurry, events, scene.exposure, ts, contrast_threshold=0.27)
        assert not binned_calls
    finally:
        torch.set_num_threads(kept)


def test_binned_windows_deblurred_at_once_on_two_threads_keep_their_own_events(scene) -> None:
    """Each thread sorts its window's events into its own scratch (Deblurrer._bin_scratch):
    two threads deblurring different windows at once each get their own window's frames."""

    ts = np.linspace(*scene.exposure, 5).astype(np.int64)
    model = Deblurrer.load('fast', contrast_threshold=0.27)
    windows = [scene.events[::2], scene.events[1::3]]
    expected = [model.deblur(scene.blurry, e, scene.exposure, ts) for e in windows]
    _check_two_threads_at_once(model, scene, windows, ts, expected)


def _check_two_threads_at_once(model, scene, windows, ts, expected) -> None:
    """Two threads deblur ``windows[0]`` and ``windows[1]`` four times each, at once: every
    result is ``expected[k]``."""
    import threading

    got: dict[int, list] = {0: [], 1: []}

    def work(k: int) -> None:
        for _ in range(4):
            got[k].append(model.deblur(scene.blurry, windows[k], scene.exposure, ts))

    threads = [threading.Thread(target=work, args=(k,)) for k in (0, 1)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    for k in (0, 1):
        assert len(got[k]) == 4
        for frames in got[k]:
            np.testing.assert_array_equal(frames, expected[k])


def test_a_per_pixel_network_takes_binned_events_by_row_with_the_tensors_frames(
    deblurrer, scene, monkeypatch
) -> None:
    """A network with the per-pixel head at backbone scale 1 (`default`'s layout) reads the
    events only in its backbone input's pass: they go to it binned by row, with the same frames;
    with an input skip (which reads the tensor) they do not."""
    binned_calls: list[int] = []
    real = deblurrer_module.bin_events
    monkeypatch.setattr(
        deblurrer_module, 'bin_events', lambda *a: binned_calls.append(a[3]) or real(*a)
    )
    ts = np.linspace(*scene.exposure, 5).astype(np.int64)
    deblurrer.binned_events = False
    want = deblurrer.deblur(scene.blurry, scene.events, scene.exposure, ts)
    assert not binned_calls
    deblurrer.binned_events = True
    got = deblurrer.deblur(scene.blurry, scene.events, scene.exposure, ts)
    assert binned_calls == [0]  # bands of one row
    np.testing.assert_array_equal(got, want)
    skip_cfg = TINY.replace(input_skip=True)
    skipping = Deblurrer.from_model(DeblurSRNet(skip_cfg), skip_cfg)
    skipping.deblur(scene.blurry, scene.events, scene.exposure, ts)
    assert binned_calls == [0]
