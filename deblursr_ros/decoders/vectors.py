"""Vector words (evt3 VECT_12 / VECT_8, libcaer_cmp VECT_8): a bit mask, bit i set = one event at
``base + i``; every vector word then advances the base by its width (12 or 8).

The base at a vector word is the last VECT_BASE value plus the advances of the vector words since:
anchored = VECT_BASE value - (advances before it), base = anchored + (advances before the word).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

__all__ = ['expand_event_words', 'vector_bases']

_BIT = np.arange(12, dtype=np.uint16)


def vector_bases(
    ev: NDArray[np.intp],
    advance: NDArray[np.int64],
    base_pos: NDArray[np.intp],
    base_values: NDArray[np.int64],
    base_count: NDArray[np.int64],
    initial: int,
) -> tuple[NDArray[np.int64], int]:
    """(base at every event word, base after the chunk), modulo 2^16 like the sensor's register.

    ``ev``: positions of the event words; ``advance``: how far each moves the base (0 for single
    events); ``base_pos`` / ``base_values``: the VECT_BASE words (values of skipped ones already
    replaced by ``initial``); ``base_count``: number of VECT_BASE words up to each event word.
    """
    after = np.cumsum(advance)
    before = after - advance
    # advances before each VECT_BASE word = advances of the event words before it
    prior = np.searchsorted(ev, base_pos)
    advanced = np.concatenate([[0], after])[prior]
    anchored = np.empty(base_values.size + 1, dtype=np.int64)
    anchored[0] = initial
    anchored[1:] = base_values - advanced
    bases = (anchored[base_count] + before) & 0xFFFF
    total = int(after[-1]) if after.size else 0
    return bases, int(anchored[-1] + total) & 0xFFFF


def expand_event_words(
    is_vector: NDArray[np.bool_], masks: NDArray, base: NDArray[np.int64]
) -> tuple[NDArray | None, NDArray[np.int64]]:
    """Expand event words into events, in word order and bit order.

    ``is_vector``, ``masks`` and ``base`` have one entry per event word: a single-event word has
    ``is_vector`` false and its coordinate in ``base``; a vector word has its bit mask in
    ``masks``. Returns ``(owner, coord)``: ``owner[k]`` = index of the event word of event k
    (``None`` when every word is a single event, then owner is the identity) and its coordinate.
    """
    if not is_vector.any():
        return None, base
    vmask = masks[is_vector].astype(np.uint16)
    counts = np.ones(is_vector.size, dtype=np.int64)
    counts[is_vector] = np.bitwise_count(vmask)
    owner = np.repeat(np.arange(is_vector.size), counts)
    coord = base[owner]
    # row-major nonzero = word order, then bit order: the order the events are in
    _, bit = np.nonzero((vmask[:, None] >> _BIT) & 1)
    coord[is_vector[owner]] += bit
    return owner, coord
