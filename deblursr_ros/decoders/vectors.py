"""Vector words (evt3 VECT_12 / VECT_8, libcaer_cmp VECT_8): a bit mask, bit i set = one event at
``base + i``; every vector word then advances the base by its width (12 or 8).

The base at a vector word is the last VECT_BASE value plus the advances of the vector words since:
anchored = VECT_BASE value - (advances before it), base = anchored + (advances before the word).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

__all__ = ['expand_event_words', 'vector_bases']


def vector_bases(
    ev: NDArray[np.intp],
    advance: NDArray[np.int64],
    base_pos: NDArray[np.intp],
    base_values: NDArray[np.int64],
    base_count: NDArray[np.int64],
    initial: int,
) -> tuple[NDArray[np.int64], int]:
    """(base at every vector word, base after the chunk), modulo 2^16 like the sensor's register.

    ``ev``: positions of the vector words (single-event words move no base); ``advance``: how
    far each moves the base (12 or 8); ``base_pos`` / ``base_values``: the VECT_BASE words
    (values of skipped ones already replaced by ``initial``); ``base_count``: number of
    VECT_BASE words up to each vector word.
    """
    after = np.cumsum(advance)
    before = after - advance
    # advances before each VECT_BASE word = advances of the vector words before it
    prior = np.searchsorted(ev, base_pos)
    advanced = np.concatenate([[0], after])[prior]
    anchored = np.empty(base_values.size + 1, dtype=np.int64)
    anchored[0] = initial
    anchored[1:] = base_values - advanced
    bases = (anchored[base_count] + before) & 0xFFFF
    total = int(after[-1]) if after.size else 0
    return bases, int(anchored[-1] + total) & 0xFFFF


def expand_event_words(
    vector_index: NDArray[np.intp],
    vector_masks: NDArray,
    vector_base: NDArray[np.int64],
    coord: NDArray,
) -> tuple[NDArray[np.intp], NDArray[np.int64]]:
    """Expand event words into events, in word order and bit order.

    ``coord``: the coordinate of every event word (that of a single-event word; ignored for a
    vector word); ``vector_index``: the positions of the vector words among the event words,
    ``vector_masks`` their bit masks and ``vector_base`` their base coordinates. Returns
    ``(owner, coord)``: ``owner[k]`` = index of the event word of event k, and its coordinate.
    """
    masks = vector_masks.astype('<u2')
    n_bits = np.bitwise_count(masks).astype(np.int64)
    counts = np.ones(coord.size, dtype=np.int64)
    counts[vector_index] = n_bits
    owner = np.repeat(np.arange(coord.size), counts)
    word_coord = coord.astype(np.int64)
    word_coord[vector_index] = vector_base
    out = word_coord[owner]
    # the set bits of every mask, word by word, low bit first: the order the events are in
    # (unpackbits gives 0/1 bytes; as bool, flatnonzero takes its fast path)
    bit = np.flatnonzero(np.unpackbits(masks.view(np.uint8), bitorder='little').view(bool))
    bit &= 15
    if vector_index.size == coord.size:  # every event word is a vector word
        out += bit
    else:  # the word's first event in the output + the bit's rank in the word
        first_out = (np.cumsum(counts) - counts)[vector_index]
        first_bit = np.cumsum(n_bits) - n_bits
        out[np.repeat(first_out - first_bit, n_bits) + np.arange(bit.size)] += bit
    return owner, out
