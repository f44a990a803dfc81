"""The registers of a sequential word decoder (current y, time high, ...) evaluated at every
event word at once, without a loop.

The value of a register at word i is that of its last setter word at or before i. With ``k``
= the number of setters up to i, it is ``table[k]`` where ``table = [initial, setter values...]``.
The counts of up to four registers come from ONE cumulative sum: each setter word adds 1 to its
own 16-bit field of an int64 (``SETTER_INCREMENT``), so chunks hold at most 2^16 - 1 words.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from deblursr_ros.decoders.errors import MalformedPacketError

__all__ = [
    'CHUNK_WORDS',
    'checked_type_counts',
    'count_field',
    'increment_table',
    'register_table',
    'unknown_type_error',
    'word_type_counts',
]

FIELD_BITS = 16
CHUNK_WORDS = (1 << FIELD_BITS) - 1  # the most the fields hold: fewer numpy calls per word (faster
# than 16384 on the real recordings, measured in docs/PERFORMANCE.md); its int64 arrays fit in L2
_FIELD_MASK = (1 << FIELD_BITS) - 1


def increment_table(registers: dict[int, int], valid: NDArray[np.bool_]) -> NDArray[np.int64]:
    """16-entry lookup: word type -> packed increment. ``registers`` maps a word type to its
    field (0-3); word types that are not ``valid`` get -1 (found with one ``min()``)."""
    table = np.zeros(16, dtype=np.int64)
    for word_type, index in registers.items():
        table[word_type] = 1 << (FIELD_BITS * index)
    table[~valid] = -1
    return table


def count_field(packed: NDArray[np.int64], index: int) -> NDArray[np.int64]:
    """The count of register ``index`` from packed cumulative sums."""
    return (packed >> (FIELD_BITS * index)) & _FIELD_MASK


def register_table(initial: int, values: NDArray) -> NDArray[np.int64]:
    """``[initial, values...]`` as int64: index it with a setter count."""
    table = np.empty(values.size + 1, dtype=np.int64)
    table[0] = initial
    table[1:] = values
    return table


def word_type_counts(code: NDArray) -> NDArray[np.int64]:
    """(chunks, 16) histograms of the word types of each CHUNK_WORDS chunk (one chunk when there
    are no words): tell each chunk whether it needs the slower vector / trigger paths."""
    return np.stack(
        [
            np.bincount(code[a : a + CHUNK_WORDS], minlength=16)
            for a in range(0, max(code.size, 1), CHUNK_WORDS)
        ]
    )


def checked_type_counts(
    words: NDArray[np.uint16],
    code: NDArray,
    known: NDArray[np.bool_],
    encoding: str,
    type_text: str,
) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """``word_type_counts`` and their totals, refusing a packet with a word of unknown type.

    ``type_text`` formats the bad type for the message (e.g. ``'0x{:x}'``); the error names the
    word and tells the caller to drop the packet (the stream state is not touched yet).
    """
    chunk_counts = word_type_counts(code)
    counts = chunk_counts.sum(axis=0)
    if counts[~known].any():
        raise unknown_type_error(words, int(np.argmax(~known[code])), encoding, type_text)
    return chunk_counts, counts


def unknown_type_error(
    words: NDArray[np.uint16], i: int, encoding: str, type_text: str
) -> MalformedPacketError:
    """The error for word ``i`` of a packet, whose type (top 4 bits) is not one of ``encoding``'s."""
    return MalformedPacketError(
        f'{encoding} word {i} of {words.size} (0x{int(words[i]):04x}) has unknown type '
        f'{type_text.format(int(words[i]) >> 12)}: the packet is not {encoding} or is corrupt; '
        'drop it and decode the next one'
    )
