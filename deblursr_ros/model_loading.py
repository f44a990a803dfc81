"""The node's model loader, shared with the offline ``deblur_bag``: plain Python, no rclpy import,
so processing a bag needs no ROS middleware.
"""

from __future__ import annotations

from typing import Any, Protocol

__all__ = [
    'Model',
    'ModelLoadError',
    'load_model',
    'load_model_for',
    'prepare_scale',
    'threshold_report',
]


class Model(Protocol):
    """What the node and ``deblur_bag`` call: ``Deblurrer`` and ``EDI`` both fit."""

    def deblur(
        self, blurry: Any, events: Any, exposure: tuple[int, int], timestamps: Any, scale: int = 1
    ) -> Any: ...


class ModelLoadError(RuntimeError):
    """The model named by the ``model`` parameter could not be loaded: the node does not start."""


def load_model(
    name: str,
    device: str = 'cpu',
    precision: str = 'fp32',
    frame_noise: float = -1.0,
    contrast_threshold: float = 0.0,
    contrast_threshold_off: float = 0.0,
    threshold_smoothing: float = 0.0,
    threshold_interval: int = 1,
) -> Model:
    """'edi' (no weights), 'fast', 'default' or a checkpoint path, on ``device`` (``precision``:
    the network's, 'fp32' or 'bf16'; ``frame_noise``: the frames' read noise for the
    normalization target, < 0 = the checkpoint's record; EDI has neither).
    ``contrast_threshold`` (and ``contrast_threshold_off`` where OFF differs): the sensor's
    thresholds, 0 = estimated per window and smoothed with ``threshold_smoothing`` (on every
    ``threshold_interval``-th window only). The node's inference workers warm the model at
    the camera's size on their own threads (``Deblurrer.warm_up_thread``, ``warm_up_size``)."""
    thresholds = None
    if contrast_threshold > 0:
        thresholds = (contrast_threshold, contrast_threshold_off or contrast_threshold)
    try:
        if name == 'edi':
            from deblursr_core import EDI

            # numpy: runs on the CPU whatever the device; one c for both polarities
            return EDI(c=None if thresholds is None else (thresholds[0] * thresholds[1]) ** 0.5)
        from deblursr_core import Deblurrer

        deblurrer = Deblurrer.load(
            model=name,
            device=device,
            precision=precision,
            frame_noise=None if frame_noise < 0 else frame_noise,
            contrast_threshold=thresholds,
            threshold_smoothing=threshold_smoothing,
            threshold_interval=threshold_interval,
        )
        deblurrer.warm_up()  # compile before the first frame, not on it
        return deblurrer
    except Exception as error:  # any failure to load is fatal at start, with its reason
        raise ModelLoadError(
            f'cannot load model {name!r} on device {device!r}: {error} '
            "(set the parameter model to 'fast', 'default', 'edi' or the path of a checkpoint, "
            "and device to 'cpu' where there is no GPU)"
        ) from error


def load_model_for(params: Any) -> Model:
    """The model the node's parameters (NodeParams) name, with their threshold settings."""
    return load_model(
        params.model,
        params.device,
        params.precision,
        params.frame_noise,
        params.contrast_threshold,
        params.contrast_threshold_off,
        params.threshold_smoothing,
        params.threshold_interval,
    )


def prepare_scale(model: Model, scale: int) -> str:
    """Check, before the first window, what renders ``scale`` and say what that is: a shipped
    model renders 2 and 4 itself (Deblurrer.for_scale), EDI upsamples bicubically. Raises the
    InputError that names the supported scales where nothing renders it: the node logs it and
    stays up (every window is then skipped with that error), ``deblur_bag`` stops with it."""
    for_scale = getattr(model, 'for_scale', None)
    if for_scale is None:
        return f'scale {scale}: {type(model).__name__}' + (' + bicubic' if scale > 1 else '')
    chosen = for_scale(scale)
    name = getattr(chosen, 'shipped', None) or 'the given checkpoint'
    return f'scale {scale}: model {name}'


def threshold_report(model: Model) -> dict[str, object]:
    """What the last window used as the contrast threshold, for /diagnostics: {} before the
    first window or for a model that takes none."""
    used = getattr(model, 'last_threshold', None)
    if used is None:
        c = getattr(model, 'last_c', None)  # EDI
        if c is None:
            return {}
        fixed = getattr(model, 'c', None) is not None
        used = {'on': c, 'off': c, 'source': 'given' if fixed else 'estimated'}
    if used.get('source') == 'unused':
        return {'contrast_threshold_source': 'not used by this model'}
    report: dict[str, object] = {
        'contrast_threshold_on': round(float(used['on']), 4),
        'contrast_threshold_off': round(float(used['off']), 4),
        'contrast_threshold_source': used['source'],
    }
    if 'estimate' in used:
        estimate = used['estimate']
        on, off = (estimate, estimate) if isinstance(estimate, (int, float)) else estimate
        report['contrast_threshold_window_estimate_on'] = round(float(on), 4)
        report['contrast_threshold_window_estimate_off'] = round(float(off), 4)
    return report
