"""The compiled (numba) evt3 and libcaer_cmp decoders equal the vectorized numpy ones: events,
triggers, drop counts, errors and the stream state after every packet, on random word streams cut
into random packets (every word type, wraps, words before the first valid time, vectors running
off the sensor, unknown types) and on the real recordings."""

from __future__ import annotations

import dataclasses
import itertools
import subprocess
import sys

import numpy as np
import pytest
from recordings import needs, real

from deblursr_ros import EventDecoder
from deblursr_ros.bagio import open_bag
from deblursr_ros.decoders import DecodeError, jit
from deblursr_ros.decoders.evt3 import Evt3Stream
from deblursr_ros.decoders.libcaer_cmp import LibcaerCmpState, LibcaerCmpStream

pytestmark = pytest.mark.skipif(not jit.AVAILABLE, reason='numba is not installed')
REAL = real('ros_event_camera_py')
W, H = 346, 260


def random_words(rng: np.random.Generator, n: int, types: list[int], bad: float) -> np.ndarray:
    """Words of the given types with random payloads; ``bad``: chance that a packet holds one
    word of type 0xB (unknown to both encodings' decoders... for libcaer_cmp any of 6-15)."""
    code = rng.choice(types, n)
    payload = rng.integers(0, 1 << 12, n)
    # keep coordinates mostly on the sensor so most events survive, some off it
    small = rng.random(n) < 0.9
    payload = np.where(small, payload % 300 | (payload & 0x800), payload)
    words = (code << 12 | payload).astype(np.uint16)
    if rng.random() < bad and n:
        words[rng.integers(0, n)] = 0xB000 | rng.integers(0, 1 << 12)
    return words


def cuts(rng: np.random.Generator, n: int) -> list[slice]:
    edges = np.unique(np.concatenate([[0, n], rng.integers(0, n + 1, rng.integers(0, 6))]))
    return [slice(a, b) for a, b in itertools.pairwise(edges)]


def same_packet(a, b) -> None:
    np.testing.assert_array_equal(a.events, b.events)
    np.testing.assert_array_equal(a.triggers, b.triggers)
    assert a.n_out_of_bounds == b.n_out_of_bounds


def carried(state) -> dict:
    """The state that carries over to the next packet (libcaer_cmp's time offset restarts at
    every packet, so the numpy decoder's last offset is scratch)."""
    fields = dataclasses.asdict(state)
    if isinstance(state, LibcaerCmpState):
        return {k: fields[k] for k in jit.LIBCAER_CMP_STATE}
    return fields


def run_both(make, decode, packets) -> None:
    compiled, reference = make(True), make(False)
    for words in packets:
        outcome = []
        for stream in (compiled, reference):
            try:
                outcome.append(decode(stream, words))
            except DecodeError as err:
                outcome.append(str(err))
        if isinstance(outcome[0], str) or isinstance(outcome[1], str):
            assert outcome[0] == outcome[1]
        else:
            same_packet(*outcome)
        assert carried(compiled.state) == carried(reference.state)


EVT3_TYPES = [0x0, 0x2, 0x3, 0x4, 0x5, 0x6, 0x7, 0x8, 0x9, 0xA, 0xE, 0xF]


@pytest.mark.parametrize('seed', range(120))
def test_evt3_compiled_equals_numpy(seed: int) -> None:
    rng = np.random.default_rng(seed)
    # weight the types: many time and event words; TIME_HIGH payloads wander so wraps happen
    types = [*EVT3_TYPES, 2, 2, 4, 6, 8, 0]
    words = random_words(rng, int(rng.integers(0, 3000)), types, bad=0.15)
    size = (0, 0) if seed % 7 == 0 else (W, H)  # 0 x 0: size unknown, nothing dropped
    run_both(
        Evt3Stream,
        lambda s, w: s.decode(w, *size),
        [words[c] for c in cuts(rng, words.size)],
    )


@pytest.mark.parametrize('seed', range(120))
def test_libcaer_cmp_compiled_equals_numpy_one_by_one_and_batched(seed: int) -> None:
    rng = np.random.default_rng(1000 + seed)
    types = [0, 1, 2, 3, 4, 5, 1, 2, 3, 3, 5]
    words = random_words(rng, int(rng.integers(0, 3000)), types, bad=0.15)
    packets = [words[c] for c in cuts(rng, words.size)]
    bases = [int(b) for b in 10**9 + np.sort(rng.integers(0, 10**9, len(packets)))]
    run_both(
        LibcaerCmpStream,
        lambda s, w: s.decode(w, bases[0], W, H),
        packets,
    )
    # a batch: same events, same state as the reference's batch
    batch = []
    for compiled in (True, False):
        stream = LibcaerCmpStream(compiled)
        try:
            batch.append((stream.decode_batch(packets, bases, W, H), stream.state))
        except DecodeError as err:
            batch.append((str(err), stream.state))
    if isinstance(batch[0][0], str):
        # the word index differs: the numpy batch counts the restart words it inserts between
        # packets (EventDecoder.decode_many names the bad message by decoding one by one)
        assert isinstance(batch[1][0], str) and 'unknown type' in batch[0][0]
    else:
        same_packet(batch[0][0], batch[1][0])
    assert carried(batch[0][1]) == carried(batch[1][1])


def test_a_bad_word_leaves_the_compiled_stream_as_it_was() -> None:
    stream = Evt3Stream(compiled=True)
    stream.decode(np.array([0x8001, 0x6002, 0x0005, 0x3010], np.uint16), W, H)
    before = dataclasses.replace(stream.state)
    with pytest.raises(DecodeError, match=r'evt3 word 2 of 3 .* unknown type 0xb'):
        stream.decode(np.array([0x8002, 0x0007, 0xB000], np.uint16), W, H)
    assert stream.state == before


@needs(REAL)
@pytest.mark.parametrize('name', ['test_events_1', 'test_events_2'])
def test_the_real_recordings_decode_identically_compiled_and_numpy(name: str) -> None:
    with open_bag(REAL / name) as bag:
        msgs = [bag.deserialize(raw, mt) for _, mt, _, raw in bag.messages()]
    outputs = []
    for compiled in (True, False):
        dec = EventDecoder(compiled)
        one_by_one = np.concatenate([dec.decode(m) for m in msgs])
        outputs.append((one_by_one, EventDecoder(compiled).decode_many(msgs)))
    for a, b in zip(outputs[0], outputs[1], strict=True):
        np.testing.assert_array_equal(a, b)
    assert outputs[0][0].size == {'test_events_1': 343_474, 'test_events_2': 571_266}[name]


def test_warm_up_compiles_every_kernel() -> None:
    # in a fresh interpreter: here the other tests have compiled them already
    check = (
        'from deblursr_ros.decoders import jit; jit.warm_up(); '
        'kernels = (jit._evt3_decode, jit._evt3_count, jit._cmp_decode, jit._cmp_count); '
        'missing = [k.__name__ for k in kernels if not k.signatures]; '
        'assert not missing, missing'
    )
    done = subprocess.run(
        [sys.executable, '-c', check], capture_output=True, text=True, timeout=120
    )
    assert done.returncode == 0, done.stderr
