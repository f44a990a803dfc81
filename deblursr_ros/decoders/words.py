"""Turning a message's ``events`` field into fixed-size words in the message's byte order."""

from __future__ import annotations

import array
from typing import Any

import numpy as np
from numpy.typing import NDArray

from deblursr_ros.decoders.errors import MalformedPacketError

__all__ = ['as_byte_array', 'as_words']


def as_byte_array(data: Any) -> NDArray[np.uint8]:
    """The bytes of an EventPacket's ``events`` field as a 1-D uint8 array (zero-copy where the
    input allows: bytes, bytearray, memoryview, array.array, uint8 ndarray; lists are copied).
    """
    if isinstance(data, np.ndarray):
        if data.dtype == np.uint8:
            return np.ascontiguousarray(data.reshape(-1))
        return _checked_uint8(data)
    if isinstance(data, (bytes, bytearray, memoryview)):
        return np.frombuffer(data, dtype=np.uint8)
    if isinstance(data, array.array):
        if data.typecode in ('B', 'b'):
            return np.frombuffer(data, dtype=np.uint8)
        return _checked_uint8(np.asarray(data))
    if isinstance(data, (list, tuple)):
        return _checked_uint8(np.asarray(data))
    raise MalformedPacketError(
        f'events field must be bytes, array.array, a list of ints or a numpy array, got '
        f"{type(data).__name__}: pass the message's uint8[] events field as it is"
    )


def _checked_uint8(values: NDArray) -> NDArray[np.uint8]:
    if values.size == 0:
        return np.empty(0, dtype=np.uint8)
    if values.dtype.kind not in 'iu':
        raise MalformedPacketError(
            f'events field must hold integers 0-255, got dtype {values.dtype}: '
            "pass the message's uint8[] events field as it is"
        )
    lo, hi = int(values.min()), int(values.max())
    if lo < 0 or hi > 255:
        raise MalformedPacketError(
            f'events field must hold bytes 0-255, found values in [{lo}, {hi}]: '
            "pass the message's uint8[] events field as it is"
        )
    return values.astype(np.uint8).reshape(-1)


def as_words(
    data: NDArray[np.uint8], word_dtype: str, *, is_bigendian: bool, encoding: str
) -> NDArray:
    """View ``data`` as words of ``word_dtype`` (e.g. ``'<u2'``), in the message's byte order.

    A byte count that is not a whole number of words is a truncated packet and raises.
    """
    dtype = np.dtype(word_dtype)
    if is_bigendian:
        dtype = dtype.newbyteorder('>')
    if data.size % dtype.itemsize:
        raise MalformedPacketError(
            f'{encoding} packet has {data.size} bytes, not a multiple of its '
            f'{dtype.itemsize}-byte word ({data.size % dtype.itemsize} trailing bytes): the '
            'packet is truncated; drop it and decode the next one'
        )
    words = data.view(dtype)
    if not dtype.isnative:
        return words.astype(dtype.newbyteorder('='))
    # a view into a message's bytes starts where its field does (e.g. 4-aligned in CDR): the
    # compiled decoders take aligned words
    return words if words.flags.aligned else words.copy()
