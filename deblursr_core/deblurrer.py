"""Deblurrer: the public API. A trained network (or, behind the same signature, EDI) turns one
blurry frame + its events into sharp frames at any timestamps of the closed exposure.

    d = Deblurrer.load()                     # the shipped default model, on the CPU
    d = Deblurrer.load('fast')               # the shipped real-time model
    d = Deblurrer.load('model.pt', device='cuda')
    frames = d.deblur(blurry, events, exposure=(t0_ns, t1_ns), timestamps=ts_ns, scale=1)
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
import os
import threading
from collections.abc import Iterator
from concurrent.futures import Future
from pathlib import Path
from typing import Any

import numpy as np
import torch
from numpy.typing import ArrayLike, NDArray

from deblursr_core import compiled, render_cpu, voxel_cpu
from deblursr_core.checkpoint import load_checkpoint
from deblursr_core.contrast import (
    ThresholdSpec,
    ThresholdTracker,
    check_thresholds,
    scale_event_tensor,
)
from deblursr_core.errors import ConfigError, InputError, ModelNotAvailableError
from deblursr_core.events import (
    EVENT_DTYPE,
    make_events,
    normalized_time,
    slice_window,
    validate_events,
)
from deblursr_core.frame_noise import AUTO as FRAME_NOISE_AUTO
from deblursr_core.frame_noise import check_frame_noise, denoise_frame, estimate_frame_noise
from deblursr_core.network import layout_cpu
from deblursr_core.network.build import Network
from deblursr_core.network.config import ModelConfig
from deblursr_core.network.head import padded_width
from deblursr_core.network.model import autocast_dtype_for
from deblursr_core.spiking import heuristic_keypoints
from deblursr_core.threshold import estimate_thresholds
from deblursr_core.voxel import BinnedEvents, Voxelizer, bin_events, voxelize_events_torch

__all__ = [
    'ENSEMBLES',
    'INTERPOLATED_SCALES',
    'MODELS_DIR',
    'SHIPPED_MODELS',
    'Deblurrer',
    'check_exposure',
    'check_timestamps',
    'normalize_frame',
    'prepare_inputs',
    'resolve_device',
    'shipped_model_for',
    'shipped_scales',
]

MODELS_DIR = Path(__file__).resolve().parent / 'models'
SHIPPED_MODELS = {'default': 'default.pt', 'fast': 'fast.pt'}
# The scales above 1 a shipped deblurring model ('default', 'fast') renders itself, its parameters
# on the finer grid: 'default' through its per-pixel head at the finer pixels' coordinates (its
# last stage trained with x2 truth, the paper's HR supervision), 'fast' by interpolating its
# sub-pixel parameters (LR supervision). Both measured ahead of EDI + bicubic and of the
# fast-based checkpoints trained with high-resolution truth (an x2 and an x4 one, not shipped:
# docs/RESULTS.md, "Super-resolution at x2" and "at x4").
INTERPOLATED_SCALES: tuple[int, ...] = (2, 4)
# the largest per-pixel head result a Deblurrer keeps for a thread's next deblur (260 x 346:
# 69 MB; 1280 x 720, 708 MB, is allocated per call)
HEAD_BUFFER_BYTES = 256 * 1024 * 1024
_RENDER_CHUNK_PIXELS = 1 << 23  # frames x pixels per render pass: ~25 bytes each at the peak


def resolve_device(device: str | torch.device) -> torch.device:
    dev = torch.device(device)
    if dev.type == 'cuda' and not torch.cuda.is_available():
        raise InputError(
            f'device {str(device)!r} was asked for but CUDA is not available: use "cpu"'
        )
    return dev


def shipped_scales() -> tuple[int, ...]:
    """The output scales the shipped models render: 1 and INTERPOLATED_SCALES."""
    return (1, *INTERPOLATED_SCALES)


def check_scale(scale: Any) -> int:
    if not isinstance(scale, (int, np.integer)) or isinstance(scale, bool) or scale < 1:
        raise InputError(f'scale must be a positive integer (1, 2, 4), got {scale!r}')
    return int(scale)


def shipped_model_for(name: str, scale: int) -> str:
    """The shipped model that renders ``scale`` for a shipped ``name``: the model itself at 1
    and at INTERPOLATED_SCALES; an InputError naming the shipped scales where none renders it."""
    scale = check_scale(scale)
    if scale == 1 or scale in INTERPOLATED_SCALES:
        return name
    scales = ', '.join(str(s) for s in shipped_scales())
    raise InputError(
        f'no shipped model renders scale {scale}: the shipped scales are {scales} (pass the '
        'path of a checkpoint trained for that scale, or EDI for bicubic upsampling)'
    )


def normalize_frame(blurry: ArrayLike) -> NDArray[np.float32]:
    """A blurry frame as (H, W) float32 in [0, 1]: uint8 / 255, uint16 / 65535, floats checked."""
    if not isinstance(blurry, np.ndarray):
        raise InputError(f'blurry must be a numpy array (H, W), got {type(blurry).__name__}')
    if blurry.ndim != 2 or min(blurry.shape) < 1:
        raise InputError(
            f'blurry must be a 2-D (H, W) grayscale frame, got shape {blurry.shape}: '
            'convert colour frames to luminance first'
        )
    if blurry.dtype == np.uint8:
        return blurry.astype(np.float32) / 255.0
    if blurry.dtype == np.uint16:
        return blurry.astype(np.float32) / 65535.0
    if blurry.dtype not in (np.float32, np.float64, np.float16):
        raise InputError(
            f'blurry must be float32 in [0, 1], uint8 or uint16, got dtype {blurry.dtype}'
        )
    frame = blurry.astype(np.float32)
    if not np.all(np.isfinite(frame)):
        raise InputError(f'blurry holds {int(np.sum(~np.isfinite(frame)))} NaN/inf values')
    low, high = float(frame.min()), float(frame.max())
    if low < -1e-3 or high > 1.0 + 1e-3:
        raise InputError(
            f'a float blurry frame must be in [0, 1], found [{low:.4g}, {high:.4g}]: '
            'divide by the sensor maximum first'
        )
    return np.clip(frame, 0.0, 1.0)


def check_exposure(exposure: Any) -> tuple[int, int]:
    try:
        t0, t1 = exposure
    except (TypeError, ValueError) as error:
        raise InputError(f'exposure must be (t0_ns, t1_ns), got {exposure!r}') from error
    for name, value in (('t0', t0), ('t1', t1)):
        if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, np.integer)):
            raise InputError(f'exposure {name} must be an integer in ns, got {value!r}')
    t0, t1 = int(t0), int(t1)
    if t1 <= t0:
        raise InputError(f'exposure end t1={t1} ns must be after its start t0={t0} ns')
    return t0, t1


def check_timestamps(timestamps: ArrayLike, t0: int, t1: int) -> NDArray[np.int64]:
    ts = np.asarray(timestamps)
    if ts.ndim != 1:
        raise InputError(f'timestamps must be 1-D int64 ns, got shape {ts.shape}')
    if ts.dtype.kind not in 'iu':
        raise InputError(
            f'timestamps must be integer ns (int64), got dtype {ts.dtype}: '
            'convert with np.asarray(ts).astype(np.int64)'
        )
    ts = ts.astype(np.int64)
    outside = (ts < t0) | (ts > t1)
    if outside.any():
        bad = int(ts[outside][0])
        raise InputError(
            f'timestamp {bad} ns is outside the exposure [{t0}, {t1}] ns '
            f'({int(outside.sum())} of {ts.size}): render only inside the exposure'
        )
    return ts


def _moving_edge(h: int, w: int) -> tuple[NDArray[np.float32], NDArray, tuple[int, int], NDArray]:
    """A warm-up window for ``Deblurrer.warm_up``: an (h, w) ramp and 4 events a pixel (at
    least 4,000) along an edge that crosses half the frame in 1 ms, both polarities; 3 stamps."""
    frame = np.tile(np.linspace(0.2, 0.8, w, dtype=np.float32), (h, 1))
    rng = np.random.default_rng(0)
    n = max(4000, 4 * h * w)
    t = np.sort(rng.integers(0, 1_000_001, n))
    x = np.clip(t * (w // 2) // 1_000_000 + rng.integers(0, 4, n), 0, w - 1)
    edge = make_events(t, x, rng.integers(0, h, n), np.where(rng.random(n) < 0.5, 1, -1))
    return frame, edge, (0, 1_000_000), np.array([0, 500_000, 1_000_000])


def prepare_inputs(
    blurry: ArrayLike, events: NDArray, exposure: Any
) -> tuple[NDArray[np.float32], NDArray, tuple[int, int]]:
    """The checks every deblurring method makes on its inputs: the normalized frame, the events
    inside the exposure (a view, validated against the frame size) and (t0, t1)."""
    frame = normalize_frame(blurry)
    t0, t1 = check_exposure(exposure)
    if _inside(events, t0, t1):  # the usual window: one scan checks it all (0.16 ms a scan)
        validate_events(events, *frame.shape)
        return frame, events, (t0, t1)
    validate_events(events)  # time-sorted: the slicing's binary search needs it
    window = slice_window(events, t0, t1)
    validate_events(window, *frame.shape)
    return frame, window, (t0, t1)


def _inside(events: object, t0: int, t1: int) -> bool:
    """Whether ``events`` is a non-empty EVENT_DTYPE array whose first and last events lie in
    [t0, t1]: all of it, once validation has found it time-sorted."""
    return (
        isinstance(events, np.ndarray)
        and events.dtype == EVENT_DTYPE
        and events.ndim == 1
        and events.size > 0
        and t0 <= int(events['t'][0])
        and int(events['t'][-1]) <= t1
    )


ENSEMBLES = ('none', 'flips')


class Deblurrer:
    """A trained DeblurSR network behind the public ``deblur`` call."""

    def __init__(
        self,
        model: Network,
        cfg: ModelConfig,
        device: str | torch.device = 'cpu',
        meta: dict[str, Any] | None = None,
        precision: str = 'fp32',
        ensemble: str = 'none',
        frame_noise: float | str | None = None,
        contrast_threshold: ThresholdSpec = None,
        threshold_smoothing: float = 0.0,
        threshold_interval: int = 1,
    ) -> None:
        if ensemble not in ENSEMBLES:
            raise ConfigError(f'ensemble must be one of {list(ENSEMBLES)}, got {ensemble!r}')
        self.device = resolve_device(device)
        self.cfg = cfg
        self.meta = dict(meta or {})
        self.model = model.to(self.device).eval()
        # 'bf16': the backbone and head under bfloat16 autocast, the rendering in float32. Faster
        # where the CPU has AMX / AVX512-BF16 or on a recent GPU (docs/PERFORMANCE.md), slower on
        # other CPUs; default.pt's test PSNR moved by 0.001 dB.
        self.model.autocast_dtype = autocast_dtype_for(precision)
        self.precision = precision
        # 'flips': the geometric self-ensemble, the mean over the four mirror images of the input
        # (each output mirrored back): 4x the network and rendering, +0.1 dB on the test split
        # (docs/RESULTS.md). 'none': one pass.
        self.ensemble = ensemble
        # The blurry frame's read-noise std (frame units): the renderer's integral normalization
        # targets the frame after a bilateral filter for that noise (frame_noise.py), so the
        # noise is not copied into every sharp frame. None: the checkpoint's record (the read
        # noise of the frames it was trained on; 0 where it has none), 0: off (the paper's).
        self.frame_noise = check_frame_noise(
            self.meta.get('frame_noise', 0.0) if frame_noise is None else frame_noise
        )
        # The sensor's (ON, OFF) contrast thresholds, for a model that takes them
        # (cfg.threshold_reference > 0, contrast.py): a calibrated pair, or None to estimate c
        # from each frame and its events. ``last_threshold`` says what the last deblur used.
        self.contrast_threshold = check_thresholds(contrast_threshold)
        self.last_threshold: dict[str, Any] | None = None
        # The automatic estimate, smoothed over consecutive windows (0: per window; the node
        # smooths, a batch of unrelated frames should not), and with ``threshold_interval`` N > 1
        # estimated on every N-th window only (a stream of one camera).
        self.threshold_tracker = ThresholdTracker(threshold_smoothing, interval=threshold_interval)
        if self.device.type == 'cpu':
            self.model = self.model.to(memory_format=torch.channels_last)
        # On the CPU, decode and render in one compiled pass (render_cpu.py) where it applies:
        # 'auto' takes it where it measured faster (docs/PERFORMANCE.md: always with one torch
        # thread, and for k x k kernels; with 2 threads and k = 1 the torch path was ~10 % faster),
        # True always, False never (the torch renderer, the reference; CUDA always uses it).
        capable = (
            self.device.type == 'cpu'
            and render_cpu.AVAILABLE
            and cfg.representation == 'spike'
            and cfg.keypoints == 'auto'
            and cfg.sr_scale == 1
        )
        self.fused_render: bool | str = 'auto' if capable else False
        # On the CPU the event tensor is written into one reused buffer (voxel.Voxelizer: at
        # 1280 x 720 a fresh one costs more than the events); one deblur at a time uses it, a
        # concurrent call from another thread gets a fresh tensor.
        self._voxelizer: Voxelizer | None = None
        self._voxelizer_lock = threading.Lock()
        # On the CPU, where the network reads the events only in its backbone input's compiled
        # pass (``_binned_shift``: `fast`'s pooling, `default`'s layout), a window's events go
        # to it sorted by band of rows (voxel.BinnedEvents), the tensor never written: it is
        # 9 MB at 260 x 346, written, scaled and read back for 89 k events (docs/PERFORMANCE.md:
        # `fast` 0.89x, `default` 0.98x). False: always the tensor (the reference; the same
        # frames). The sort's slots are kept per thread: concurrent deblurs need no lock.
        self.binned_events = True
        self._bin_scratch = threading.local()
        # The per-pixel head's result at several threads (69 MB for ``default`` at 260 x 346;
        # on one its chunks are rendered as they come, ``_renders_chunks``), kept per thread for
        # the next deblur: a fresh one is above glibc's largest mmap threshold, so in a process
        # that has not called tune_allocator it is mapped and faulted in page by page on every
        # call (16.7 k faults; allocator.py). Up to HEAD_BUFFER_BYTES.
        self._head_buffers = threading.local()
        # The scale ``deblur`` renders when given none; ``shipped``: the shipped name it was
        # loaded by (its scales are the shipped ones, shipped_scales).
        self.scale = 1 if cfg.sr_scale == 1 else cfg.sr_scale
        self.shipped: str | None = None

    @classmethod
    def load(
        cls,
        model: str | os.PathLike[str] = 'default',
        device: str | torch.device = 'cpu',
        precision: str = 'fp32',
        ensemble: str = 'none',
        frame_noise: float | str | None = None,
        contrast_threshold: ThresholdSpec = None,
        threshold_smoothing: float = 0.0,
        scale: int | None = None,
        threshold_interval: int = 1,
    ) -> Deblurrer:
        """'default' | 'fast' (the shipped models) or the path of any checkpoint; ``scale`` the
        output scale ``deblur`` renders by default (None: the model's own, 1 but for a
        super-resolution checkpoint): a shipped model renders 2 and 4 itself (INTERPOLATED_SCALES;
        an InputError naming the shipped scales for any other); ``precision``
        'fp32' or 'bf16' (the network under bfloat16 autocast); ``ensemble`` 'none' or 'flips'
        (the mean over the input's four mirror images, 4x the compute); ``frame_noise`` the
        blurry frame's read-noise std for the normalization target, or 'auto' (estimated per
        frame; None: the checkpoint's record); ``contrast_threshold`` the sensor's contrast
        threshold, one for both polarities or (on, off), None: estimated per frame and, with
        ``threshold_smoothing`` in (0, 1), smoothed over consecutive frames, and with
        ``threshold_interval`` N > 1 estimated on every N-th frame only (the others use the
        smoothed value: a stream of one camera)."""
        name = str(model)
        scale = None if scale is None else check_scale(scale)
        options = {
            'device': device,
            'precision': precision,
            'ensemble': ensemble,
            'frame_noise': frame_noise,
            'contrast_threshold': contrast_threshold,
            'threshold_smoothing': threshold_smoothing,
            'threshold_interval': threshold_interval,
        }
        if name in SHIPPED_MODELS:
            path = MODELS_DIR / SHIPPED_MODELS[name]
            if not path.is_file():
                raise ModelNotAvailableError(
                    f'no trained {name!r} model ships yet ({path} is missing): train one with '
                    '`deblursr train`, or pass the path of a checkpoint to Deblurrer.load; '
                    'EDI() needs no training'
                )
        else:
            path = Path(name)
        net, cfg, meta = load_checkpoint(path, device=resolve_device(device))
        deblurrer = cls(net, cfg, meta=meta, **options)
        if name in SHIPPED_MODELS:
            deblurrer.shipped = name
        if scale is not None:
            # a scale the model does not render: the error now, not at the first deblur
            deblurrer._check_renders(scale)
            deblurrer.scale = scale
        return deblurrer

    @property
    def scales(self) -> tuple[int, ...] | None:
        """The scales this Deblurrer renders: a shipped model's the shipped scales
        (shipped_scales), a super-resolution checkpoint's its one scale, None (any: the
        parameters interpolated) for any other checkpoint."""
        if self.shipped is not None:
            return shipped_scales()
        return (self.cfg.sr_scale,) if self.cfg.sr_scale > 1 else None

    def _check_renders(self, scale: int) -> None:
        """An InputError naming the scales this Deblurrer renders where it does not render
        ``scale``."""
        own = self.cfg.sr_scale
        if self.shipped is not None:  # shipped_model_for raises for a scale nothing ships
            shipped_model_for(self.shipped, scale)
        elif own > 1 and scale != own:
            raise InputError(
                f'this is an x{own} super-resolution model: it renders scale {own} only, asked '
                f'for {scale} (the shipped models render '
                f'{", ".join(str(s) for s in shipped_scales())})'
            )

    def for_scale(self, scale: int) -> Deblurrer:
        """The Deblurrer that renders ``scale``: this one (every model renders its scales
        itself); an InputError naming the scales it renders where it does not. The node calls
        it at start-up, so a scale nothing renders is refused before the first window."""
        self._check_renders(check_scale(scale))
        return self

    @classmethod
    def from_model(
        cls,
        model: Network,
        cfg: ModelConfig,
        device: str | torch.device = 'cpu',
        precision: str = 'fp32',
        ensemble: str = 'none',
        frame_noise: float | str = 0.0,
        contrast_threshold: ThresholdSpec = None,
        threshold_smoothing: float = 0.0,
        threshold_interval: int = 1,
    ) -> Deblurrer:
        """Wrap an in-memory model. It is moved to ``device`` and switched to eval mode (and
        channels_last memory on the CPU): pass a copy if you go on training it."""
        return cls(
            model,
            cfg,
            device=device,
            precision=precision,
            ensemble=ensemble,
            frame_noise=frame_noise,
            contrast_threshold=contrast_threshold,
            threshold_smoothing=threshold_smoothing,
            threshold_interval=threshold_interval,
        )

    @property
    def takes_threshold(self) -> bool:
        """Whether the network's input depends on the sensor's contrast threshold."""
        return self.cfg.threshold_reference > 0

    def thresholds_for(
        self,
        frame: NDArray[np.float32],
        window: NDArray,
        exposure: tuple[int, int],
        contrast_threshold: ThresholdSpec = None,
    ) -> dict[str, Any]:
        """The (ON, OFF) thresholds a deblur of this window uses and where they come from:
        ``contrast_threshold`` (this call), else the Deblurrer's, else an estimate from the frame
        and events (smoothed by ``threshold_tracker``). {'on', 'off', 'source': 'given' |
        'estimated' | 'unused'}, and for an estimate 'estimate', this window's own (ON, OFF)
        (absent where ``threshold_interval`` held the smoothed value for this window)."""
        if not self.takes_threshold:
            return {'on': None, 'off': None, 'source': 'unused'}
        given = check_thresholds(contrast_threshold) or self.contrast_threshold
        if given is not None:
            return {'on': given[0], 'off': given[1], 'source': 'given'}
        tracker = self.threshold_tracker
        if not tracker.due():
            on, off = tracker.hold()
            return {'on': on, 'off': off, 'source': 'estimated'}
        estimate = estimate_thresholds(frame, window, *exposure)
        on, off = tracker.update(estimate, int(window.size))
        return {'on': on, 'off': off, 'source': 'estimated', 'estimate': estimate}

    def warm_up(self, size: tuple[int, int] | None = None) -> None:
        """Run tiny deblurs so that nothing is compiled or first loaded on the first real frame:
        the compiled kernels compile on first use (seconds the first time on a machine), and
        even from numba's cache each loads on its first call: the threshold estimate's ten
        took a stream's first 260 x 346 window from about 45 to 200 ms, and the node dropped
        the windows queued behind it. So one window without events and one with (a moving
        edge: every kernel of the estimate runs), on a throwaway threshold tracker: the
        Deblurrer's own history and ``last_threshold`` stay as they were. ``size``: (H, W) of
        the frames to come, warmed too: oneDNN builds its kernels per input shape (a first
        260 x 346 window of ``fast`` took 65 instead of 37 ms after the small warm-up), and the
        event tensor's buffer is made at that size. The ROS node calls this at start-up, and
        its inference workers ``warm_up_thread`` at the camera's size (``warm_up_size``)."""
        empty = np.empty(0, dtype=EVENT_DTYPE)
        kept = self.threshold_tracker, self.last_threshold
        self.threshold_tracker = ThresholdTracker(interval=1)
        try:
            self.deblur(np.zeros((16, 16), np.float32), empty, (0, 1000), np.array([0, 500, 1000]))
            self.deblur(*_moving_edge(24, 32))
            if size is not None:
                self.deblur(*_moving_edge(*size))
        finally:
            self.threshold_tracker, self.last_threshold = kept

    def warm_up_thread(self, size: tuple[int, int] | None = None) -> None:
        """One deblur on the calling thread, for a thread that will deblur (the node's inference
        workers): a thread's first deblur took 60 instead of 26 ms at 260 x 346 after the
        process's ``warm_up`` (its own malloc arena to fill, torch's and oneDNN's per-thread
        state). At ``size`` (default a small one), with the threshold given, so that no
        threshold history is read or written: safe on several threads at once. It leaves
        ``last_threshold`` to the warm-up's window."""
        given = self.cfg.threshold_reference if self.takes_threshold else None
        frame, events, exposure, stamps = _moving_edge(*(size or (24, 32)))
        self.deblur(frame, events, exposure, stamps, contrast_threshold=given)

    def prepare(
        self, blurry: ArrayLike, events: NDArray, exposure: Any
    ) -> tuple[NDArray[np.float32], NDArray, tuple[int, int]]:
        """Validate and normalize the inputs; returns (frame, events in the exposure, (t0, t1))."""
        return prepare_inputs(blurry, events, exposure)

    @torch.inference_mode()
    def deblur(
        self,
        blurry: ArrayLike,
        events: NDArray,
        exposure: tuple[int, int],
        timestamps: ArrayLike,
        scale: int | None = None,
        contrast_threshold: ThresholdSpec = None,
    ) -> NDArray[np.float32]:
        """Sharp frames (N, H*scale, W*scale) float32 in [0, 1] at ``timestamps`` (int64 ns in the
        closed exposure); events outside the exposure are ignored. ``scale``: None = the
        Deblurrer's (``scale`` of ``load``, else 1); an InputError naming the scales it renders
        for another. ``contrast_threshold``: this window's (ON, OFF) thresholds or one for both
        (None: the Deblurrer's, else estimated); ``last_threshold`` records what was used."""
        scale = check_scale(self.scale if scale is None else scale)
        self._check_renders(scale)
        frame, window, (t0, t1) = self.prepare(blurry, events, exposure)
        ts = check_timestamps(timestamps, t0, t1)
        h, w = frame.shape
        if ts.size == 0:
            return np.empty((0, h * scale, w * scale), dtype=np.float32)
        beside = self._beside()
        # Where the Deblurrer has a second thread: this window's thresholds (an estimate, where
        # it makes one) are found there beside the event tensor, which does not depend on them,
        # then the normalization's target (the frame's read noise, its filter) beside the network.
        thresholds = compiled.start(
            self.thresholds_for, frame, window, (t0, t1), contrast_threshold, beside=beside
        )
        binned = self._binned_shift(len(window), h, w, scale)
        with self._event_tensor(window, t0, t1, h, w, binned) as voxel_t:
            used = self.last_threshold = thresholds.result()
            target = compiled.start(self._normalization_target, frame, used, beside=beside)
            if used['source'] != 'unused':
                voxel_t = scale_event_tensor(
                    voxel_t, (used['on'], used['off']), self.cfg.threshold_reference
                )
            return self._deblur_tensor(frame, window, (t0, t1), ts, scale, voxel_t, target)

    def _binned_shift(self, events: int, h: int, w: int, scale: int) -> int | None:
        """log2 of the rows per band in which this deblur's events go to the network binned
        (``binned_events``), or None for the tensor: on the CPU, one fp32 pass through the fused
        renderer of a network whose only reader of the tensor is its backbone input's compiled
        pass (the sub-pixel head at a backbone scale 2**k, reading the pass's event cells, in a
        window sparse enough for the pass to keep them, else it would go back to the tensor; or
        the per-pixel head at backbone scale 1 without an input skip)."""
        cfg, s = self.cfg, self.cfg.backbone_scale
        if not (
            self.binned_events
            and self.device.type == 'cpu'
            and layout_cpu.AVAILABLE
            and self.fused_render
            and scale == 1
            and self.ensemble == 'none'
            and self.precision == 'fp32'
            and cfg.bins <= 16  # a bit a channel in the pass's masks
            and s & (s - 1) == 0
        ):
            return None
        if cfg.head_grid == 'output':
            return 0 if s == 1 and not cfg.input_skip else None
        if s == 1:
            return None
        channels = 2 * cfg.bins
        weights = events * (2 if cfg.voxel_mode == 'bilinear' else 1)  # the most non-empty cells
        if weights + s * s * channels > layout_cpu.SPARSE_LIMIT * h * w * channels:
            return None
        return s.bit_length() - 1

    def _beside(self) -> bool:
        """Whether work of a deblur's may run on a second thread (``compiled.start``): on the
        CPU with more than one torch thread."""
        return self.device.type == 'cpu' and torch.get_num_threads() > 1

    def _normalization_target(
        self, frame: NDArray[np.float32], used: dict[str, Any]
    ) -> NDArray[np.float32]:
        """The frame the renderer's integral normalization targets: after the read-noise filter
        (frame_noise.py) for this window's read noise; ``frame`` itself with none."""
        return denoise_frame(frame, self._frame_noise_for(frame, used))

    def _frame_noise_for(self, frame: NDArray[np.float32], used: dict[str, Any]) -> float:
        """The read noise this window's frame filter takes: the Deblurrer's, or with 'auto' an
        estimate from the frame, on a stream only on the windows whose threshold was estimated
        (``threshold_interval``): a camera's read noise does not change between windows either,
        and the others take the tracker's (``ThresholdTracker.frame_noise``)."""
        if self.frame_noise != FRAME_NOISE_AUTO:
            return float(self.frame_noise)
        if used['source'] != 'estimated':  # given or no threshold: no stream cadence to follow
            return estimate_frame_noise(frame)
        tracker = self.threshold_tracker
        if 'estimate' not in used and tracker.frame_noise is not None:  # a held window
            return tracker.frame_noise
        tracker.frame_noise = estimate_frame_noise(frame)
        return tracker.frame_noise

    @contextlib.contextmanager
    def _event_tensor(
        self, window: NDArray, t0: int, t1: int, h: int, w: int, binned: int | None = None
    ) -> Iterator[torch.Tensor | BinnedEvents]:
        """The (1, 2m, H, W) event tensor on the model's device, valid inside the ``with``; with
        ``binned`` (``_binned_shift``) on the CPU its events sorted by band of 2**binned rows
        instead (``BinnedEvents``, in this thread's scratch).

        On the CPU: (1, H, W, 2m) memory seen as (1, 2m, H, W), channels_last without a copy.
        unsqueeze before permute gives the batch stride H*W*2m: with any other batch stride
        some CPU kernels (avg_pool2d) fall back to a 15x slower path."""
        cfg = self.cfg
        on_cpu = self.device.type == 'cpu'
        if binned is not None:
            scratch = getattr(self._bin_scratch, 'slots', None)
            if scratch is None:
                scratch = self._bin_scratch.slots = voxel_cpu.BandScratch()
            yield bin_events(
                window, t0, t1, binned, h, w, cfg.bins, cfg.voxel_mode, scratch,
                torch.get_num_threads(),
            )  # fmt: skip
            return
        # a fresh tensor off the CPU, or while another thread holds the reused buffer
        if not on_cpu or not self._voxelizer_lock.acquire(blocking=False):
            voxel = voxelize_events_torch(
                window, t0, t1, h, w, cfg.bins, cfg.voxel_mode, self.device,
                'hwc' if on_cpu else 'chw',
            )  # fmt: skip
            yield voxel.unsqueeze(0).permute(0, 3, 1, 2) if on_cpu else voxel.unsqueeze(0)
            return
        try:
            vox = self._voxelizer
            if vox is None or (vox.height, vox.width) != (h, w):
                self._voxelizer = None  # free the old size's buffer first
                vox = self._voxelizer = Voxelizer(
                    h, w, cfg.bins, cfg.voxel_mode, channels_last=True
                )
            vox.threads = torch.get_num_threads()  # the network's threads; the banded pass's too
            grid = torch.from_numpy(vox(window, t0, t1, checked=True).transpose(1, 2, 0))
            yield grid.unsqueeze(0).permute(0, 3, 1, 2)
        finally:
            self._voxelizer_lock.release()

    def _deblur_tensor(
        self,
        frame: NDArray[np.float32],
        window: NDArray,
        exposure: tuple[int, int],
        ts: NDArray[np.int64],
        scale: int,
        voxel_t: torch.Tensor,
        target: Future,
    ) -> NDArray[np.float32]:
        """``deblur`` from the event tensor on: the network, then the renderer, normalizing to
        ``target`` (``_normalization_target``, being made); with the flip self-ensemble, the
        mean of the four passes on the mirrored inputs, each mirrored back."""
        cfg = self.cfg
        (t0, t1), (h, w) = exposure, frame.shape
        keypoints = None
        if cfg.representation == 'spike' and cfg.keypoints == 'heuristic':
            kp = heuristic_keypoints(window, t0, t1, h, w, cfg.n_segments)
            keypoints = torch.from_numpy(kp)[None].to(self.device)
        tau_np = normalized_time(ts, t0, t1).astype(np.float32)
        if self.ensemble == 'none':
            return self._single_pass(frame, target, voxel_t, keypoints, tau_np, scale)
        target = target.result()
        total = None
        # The event tensor is per pixel, so mirroring it is mirroring the events' coordinates.
        for dims in ((), (-1,), (-2,), (-2, -1)):  # the last axes: W, H, both (any layout)
            mirrored = np.ascontiguousarray(np.flip(frame, dims)) if dims else frame
            out = self._single_pass(
                mirrored,
                mirrored if target is frame else np.ascontiguousarray(np.flip(target, dims)),
                voxel_t.flip(dims) if dims else voxel_t,
                keypoints.flip(dims) if dims and keypoints is not None else keypoints,
                tau_np,
                scale,
            )
            out = np.flip(out, dims) if dims else out
            total = out.copy() if total is None else np.add(total, out, out=total)
        return np.multiply(total, 0.25, out=total)

    def _renders_chunks(self) -> bool:
        """Whether the fused renderer takes the per-pixel head's output a chunk of rows at a
        time (``DeblurSRNet.predict_chunks``): its CPU float32 inference on one thread. On more
        the renderer's bands of rows on every thread after the head measured faster than each
        chunk's rendered on one (`default` at 2 threads: 1.07x) or in bands (1.07-1.09x)."""
        return self._per_pixel_head_on_cpu() and torch.get_num_threads() == 1

    def _per_pixel_head_on_cpu(self) -> bool:
        """Whether the per-pixel head runs its row-wise CPU inference here: float32 on the CPU."""
        return (
            self.cfg.head_grid == 'output'
            and self.precision == 'fp32'
            and self.device.type == 'cpu'
        )

    def _head_buffer(self, hw: tuple[int, int]) -> torch.Tensor | None:
        """This thread's reused result buffer for the per-pixel head at ``hw`` (None for the
        sub-pixel head, other precisions, or above HEAD_BUFFER_BYTES: allocated per call)."""
        if not self._per_pixel_head_on_cpu():
            return None
        shape = (1, *hw, padded_width(self.model.head.out.out_channels))
        if 4 * math.prod(shape) > HEAD_BUFFER_BYTES:
            return None
        buffer = getattr(self._head_buffers, 'buffer', None)
        if buffer is None or tuple(buffer.shape) != shape:
            buffer = self._head_buffers.buffer = torch.empty(shape)
        return buffer

    def _single_pass(
        self,
        frame: NDArray[np.float32],
        target: NDArray[np.float32] | Future,
        voxel_t: torch.Tensor,
        keypoints: torch.Tensor | None,
        tau_np: NDArray[np.float32],
        scale: int,
    ) -> NDArray[np.float32]:
        """One pass: the network on ``frame``, the renderer normalizing to ``target`` (or the
        Future of it, waited for after the network)."""
        cfg = self.cfg
        h, w = frame.shape
        blurry_t = torch.from_numpy(frame)[None, None].to(self.device)
        # 'auto': the fused renderer wherever it can run (measured faster than the torch path at
        # 1 and 2 threads since the width logits' exponentials are vectorized)
        fused = self.fused_render
        if fused and scale == 1 and self._renders_chunks():
            # the per-pixel head's rows rendered a chunk at a time while in the cache; on one
            # thread the target was made before the network (nothing runs beside it)
            frames = np.empty((tau_np.size, h, w), dtype=np.float32)
            done = target.result() if isinstance(target, Future) else target

            def render(_: int, r0: int, r1: int, planes: torch.Tensor) -> None:
                render_cpu.render_planes(
                    planes.numpy(), r0, done, tau_np,
                    cfg.n_segments, cfg.kernel_size, cfg.normalization, frames,
                )  # fmt: skip

            self.model.predict_chunks(blurry_t, voxel_t, render)
            return frames
        if fused and scale == 1:
            out = self._head_buffer(blurry_t.shape[-2:])
            cells = self.model.predict_cells(blurry_t, voxel_t, out=out)[0].numpy()
            target = target.result() if isinstance(target, Future) else target
            return render_cpu.render_cells(
                cells,
                target,
                tau_np,
                cfg.n_segments,
                cfg.kernel_size,
                cfg.normalization,
                threads=torch.get_num_threads(),
            )
        rep = self.model.predict(blurry_t, voxel_t, scale=scale, keypoints=keypoints)
        target = target.result() if isinstance(target, Future) else target
        if target is not frame:
            target_t = torch.from_numpy(target)[None, None].to(self.device)
            target_t = self.model.output_frame(target_t, scale)
            if rep.detail is not None:  # a super-resolution model's residual on the frame
                target_t = target_t + rep.detail
            rep = dataclasses.replace(rep, blurry=target_t)
        tau = torch.from_numpy(tau_np).to(self.device)
        chunk = max(1, _RENDER_CHUNK_PIXELS // (h * w * scale * scale))
        # the usual single pass: the rendered tensor's memory is the result
        if tau_np.size <= chunk:
            return self.model.render(rep, tau)[0].clamp_(0.0, 1.0).cpu().numpy()
        out = np.empty((tau_np.size, h * scale, w * scale), dtype=np.float32)
        for start in range(0, tau_np.size, chunk):  # chunks bound memory
            frames = self.model.render(rep, tau[start : start + chunk])[0]
            out[start : start + chunk] = frames.clamp_(0.0, 1.0).cpu().numpy()
        return out
