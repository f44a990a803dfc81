"""sensor_msgs/Image <-> numpy, without ROS: works on any object with Image's fields.

Input frames become (H, W) float32 luminance in [0, 1], the library's image convention; sharp
frames go back out as mono8, mono16 or 32FC1. Colour is reduced with the ITU-R BT.601 weights
(0.299, 0.587, 0.114), the ones OpenCV's RGB2GRAY uses, so a frame converted here matches what a
cv_bridge pipeline would feed a model.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from deblursr_core.compiled import numba

__all__ = [
    'INPUT_ENCODINGS',
    'LUMA_WEIGHTS',
    'OUTPUT_ENCODINGS',
    'ImageError',
    'ImageFields',
    'image_to_luminance',
    'luminance_stack_to_fields',
    'luminance_to_fields',
    'warm_up',
]

# encoding -> (numpy dtype (little-endian), channels, full-scale value); 32FC1 is taken as already
# in [0, 1].
_INPUT: dict[str, tuple[str, int, float]] = {
    'mono8': ('u1', 1, 255.0),
    '8UC1': ('u1', 1, 255.0),
    'mono16': ('<u2', 1, 65535.0),
    '16UC1': ('<u2', 1, 65535.0),
    'rgb8': ('u1', 3, 255.0),
    'bgr8': ('u1', 3, 255.0),
    '32FC1': ('<f4', 1, 1.0),
}
_OUTPUT: dict[str, tuple[str, float]] = {
    'mono8': ('u1', 255.0),
    'mono16': ('<u2', 65535.0),
    '32FC1': ('<f4', 1.0),
}
INPUT_ENCODINGS: tuple[str, ...] = tuple(_INPUT)
OUTPUT_ENCODINGS: tuple[str, ...] = tuple(_OUTPUT)
LUMA_WEIGHTS: tuple[float, float, float] = (0.299, 0.587, 0.114)  # R, G, B (BT.601)


class ImageError(ValueError):
    """An Image message that cannot be converted: the message says what was expected and what was
    found.
    """


@dataclass(frozen=True)
class ImageFields:
    """The fields of a sensor_msgs/Image (without the header), ready to copy into a message."""

    height: int
    width: int
    encoding: str
    is_bigendian: int
    step: int
    data: bytes


def _buffer(data: Any) -> NDArray[np.uint8]:
    """Zero-copy uint8 view of an Image's data (bytes, array.array, ndarray or a list of ints)."""
    try:
        return np.frombuffer(memoryview(data).cast('B'), dtype=np.uint8)
    except TypeError:
        return np.asarray(data, dtype=np.uint8).reshape(-1)


def image_to_luminance(msg: Any) -> NDArray[np.float32]:
    """Convert an Image-like message to (H, W) float32 luminance in [0, 1].

    Honours ``step`` (padded rows) and ``is_bigendian`` (16-bit and float data). Raises ImageError
    for an unknown encoding, a zero size, a step shorter than a row, truncated data, or non-finite
    float pixels.
    """
    encoding = str(msg.encoding)
    if encoding not in _INPUT:
        raise ImageError(
            f'unsupported image encoding {encoding!r}: expected one of '
            f'{", ".join(INPUT_ENCODINGS)}; '
            'convert the camera output (e.g. with image_proc) or set the driver to a mono encoding'
        )
    dtype_str, channels, full_scale = _INPUT[encoding]
    height, width, step = int(msg.height), int(msg.width), int(msg.step)
    dtype = np.dtype(dtype_str)
    if bool(msg.is_bigendian) and dtype.itemsize > 1:
        dtype = dtype.newbyteorder('>')
    row_bytes = width * channels * dtype.itemsize
    if height <= 0 or width <= 0:
        raise ImageError(
            f'image of size {width}x{height} ({encoding}): expected a non-empty image'
        )
    if step < row_bytes:
        raise ImageError(
            f'image step {step} is shorter than a row of {width} {encoding} pixels ({row_bytes} '
            'bytes): '
            'the message is malformed'
        )
    raw = _buffer(msg.data)
    needed = step * (height - 1) + row_bytes
    if raw.size < needed:
        raise ImageError(
            f'image data has {raw.size} bytes, expected at least {needed} for {width}x{height} '
            f'{encoding} '
            f'with step {step}: the message is truncated'
        )
    rows = np.lib.stride_tricks.as_strided(raw, shape=(height, row_bytes), strides=(step, 1))
    pixels = np.ascontiguousarray(rows).view(dtype).reshape(height, width, channels)
    if channels == 3:
        r, g, b = LUMA_WEIGHTS
        red, blue = (0, 2) if encoding == 'rgb8' else (2, 0)
        lum = (
            r * pixels[..., red].astype(np.float32)
            + g * pixels[..., 1].astype(np.float32)
            + b * pixels[..., blue].astype(np.float32)
        )
    else:
        lum = pixels[..., 0].astype(np.float32)
    if encoding == '32FC1' and not np.isfinite(lum).all():
        bad = int((~np.isfinite(lum)).sum())
        raise ImageError(
            f'32FC1 image has {bad} non-finite pixels (NaN or inf): expected finite values'
        )
    return np.clip(lum / np.float32(full_scale), 0.0, 1.0).astype(np.float32, copy=False)


def _quantize_numpy(arr: NDArray, dtype_str: str, full_scale: float) -> NDArray:
    """[0, 1] clipped (NaN -> 0), times ``full_scale`` and rounded to the nearest level (half to
    even) where it is not 1, as ``dtype_str``: the reference of the compiled pass."""
    # fmax / fmin return the number where the other operand is NaN: NaN becomes 0 in one pass
    values = np.fmax(arr.astype(np.float32, copy=False), np.float32(0.0))
    np.fmin(values, np.float32(1.0), out=values)
    if full_scale != 1.0:
        values *= np.float32(full_scale)
        np.rint(values, out=values)
    return values.astype(dtype_str)


def _quantize_kernel(src, full_scale, out):  # pragma: no cover - compiled
    flat = src.reshape(-1)
    dst = out.reshape(-1)
    zero = np.float32(0.0)
    one = np.float32(1.0)
    for i in range(flat.size):
        value = flat[i]
        value = min(value if value > zero else zero, one)  # NaN fails the test: 0
        if full_scale != one:
            value = np.rint(value * full_scale)
        dst[i] = value


_quantize_compiled = (
    numba.njit(cache=True, nogil=True)(_quantize_kernel) if numba is not None else None
)


def _quantize(arr: NDArray, dtype_str: str, full_scale: float) -> NDArray:
    """``_quantize_numpy`` in one compiled pass where numba is there (a window's 14 frames at
    346 x 260: numpy's five passes took 1.8 ms)."""
    dtype = np.dtype(dtype_str)
    if _quantize_compiled is None or not dtype.isnative:
        return _quantize_numpy(arr, dtype_str, full_scale)
    src = np.ascontiguousarray(arr, dtype=np.float32)
    out = np.empty(src.shape, dtype)
    _quantize_compiled(src, np.float32(full_scale), out)
    return out


def warm_up(encodings: tuple[str, ...] = OUTPUT_ENCODINGS) -> None:
    """Compile (or load from numba's cache) the conversion to each of ``encodings``, for frames
    of their own and for read-only ones (a static window's frame), which numba compiles apart:
    the node does it at start-up, so that its first published window is not held up by it."""
    frames = np.zeros((1, 2, 2), np.float32)
    for writable in (True, False):
        frames.setflags(write=writable)
        for encoding in encodings:
            luminance_stack_to_fields(frames, encoding)


def luminance_to_fields(image: NDArray[np.floating], encoding: str) -> ImageFields:
    """Convert (H, W) luminance in [0, 1] to Image fields in mono8, mono16 or 32FC1
    (little-endian).

    Values are clipped to [0, 1] and NaN becomes 0; integer encodings round to the nearest level.
    """
    arr = np.asarray(image)
    if arr.ndim != 2 or arr.size == 0:
        raise ImageError(f'expected a non-empty (H, W) image, got shape {arr.shape}')
    return luminance_stack_to_fields(arr[None], encoding)[0]


def luminance_stack_to_fields(frames: NDArray[np.floating], encoding: str) -> list[ImageFields]:
    """``luminance_to_fields`` of every frame of an (N, H, W) stack, converted in one pass (a
    window's 14 frames at 346 x 260, mono8: 0.25 ms compiled, 1.8 with numpy's passes)."""
    if encoding not in _OUTPUT:
        raise ImageError(
            f'unsupported output encoding {encoding!r}: expected one of '
            f'{", ".join(OUTPUT_ENCODINGS)}'
        )
    arr = np.asarray(frames)
    if arr.ndim != 3 or arr.size == 0:
        raise ImageError(f'expected a non-empty (N, H, W) stack of images, got shape {arr.shape}')
    dtype_str, full_scale = _OUTPUT[encoding]
    pixels = _quantize(arr, dtype_str, full_scale)
    _, height, width = pixels.shape
    return [
        ImageFields(
            height=height,
            width=width,
            encoding=encoding,
            is_bigendian=0,
            step=width * pixels.itemsize,
            data=plane.tobytes(),
        )
        for plane in pixels
    ]
