"""The node's model loader, shared with the offline ``deblur_bag``: plain Python, no rclpy import,
so processing a bag needs no ROS middleware.
"""

from __future__ import annotations

from typing import Any, Protocol

__all__ = ['Model', 'ModelLoadError', 'load_model']


class Model(Protocol):
    """What the node and ``deblur_bag`` call: ``Deblurrer`` and ``EDI`` both fit."""

    def deblur(
        self, blurry: Any, events: Any, exposure: tuple[int, int], timestamps: Any, scale: int = 1
    ) -> Any: ...


class ModelLoadError(RuntimeError):
    """The model named by the ``model`` parameter could not be loaded: the node does not start."""


def load_model(
    name: str, device: str = 'cpu', precision: str = 'fp32', frame_noise: float = -1.0
) -> Model:
    """'edi' (no weights), 'fast', 'default' or a checkpoint path, on ``device`` (``precision``:
    the network's, 'fp32' or 'bf16'; ``frame_noise``: the frames' read noise for the
    normalization target, < 0 = the checkpoint's record; EDI has neither)."""
    try:
        if name == 'edi':
            from deblursr_core import EDI

            return EDI()  # numpy: runs on the CPU whatever the device
        from deblursr_core import Deblurrer

        deblurrer = Deblurrer.load(
            model=name,
            device=device,
            precision=precision,
            frame_noise=None if frame_noise < 0 else frame_noise,
        )
        deblurrer.warm_up()  # compile before the first frame, not on it
        return deblurrer
    except Exception as error:  # any failure to load is fatal at start, with its reason
        raise ModelLoadError(
            f'cannot load model {name!r} on device {device!r}: {error} '
            "(set the parameter model to 'fast', 'default', 'edi' or the path of a checkpoint, "
            "and device to 'cpu' where there is no GPU)"
        ) from error
