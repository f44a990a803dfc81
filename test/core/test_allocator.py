"""glibc malloc's thresholds (allocator.py), checked in a fresh interpreter: the setting is
process-wide."""

from __future__ import annotations

import subprocess
import sys

import pytest

PROBE = """
import resource, sys
import numpy as np
from deblursr_core.allocator import tune_allocator
tuned = tune_allocator() if sys.argv[1] == 'tuned' else False
def faults():
    return resource.getrusage(resource.RUSAGE_SELF).ru_minflt
def step():  # a call's tensors, freed together: three of 10 MB, one of 40 MB (over 32 MB,
    # glibc's largest mmap threshold)
    blocks = [np.ones(n * 1024 * 1024 // 8) for n in (10, 10, 10, 40)]
    del blocks
for _ in range(2):  # the first steps grow the heap
    step()
before = faults()
for _ in range(10):
    step()
print(tuned, faults() - before)
"""


def _probe(mode: str) -> tuple[bool, int]:
    done = subprocess.run(
        [sys.executable, '-c', PROBE, mode], capture_output=True, text=True, check=True
    )
    tuned, faults = done.stdout.split()
    return tuned == 'True', int(faults)


@pytest.mark.skipif(not sys.platform.startswith('linux'), reason='glibc malloc: Linux only')
def test_tuned_malloc_reuses_freed_blocks_instead_of_faulting_them_in_again() -> None:
    tuned, tuned_faults = _probe('tuned')
    if not tuned:
        pytest.skip('the C library is not glibc')
    _, plain_faults = _probe('plain')
    # the plain allocator hands freed blocks back to the kernel and faults them in again
    # (measured: 15 k faults in the 10 steps); tuned, the heap keeps them (0)
    assert plain_faults > 5_000
    assert tuned_faults < 500


def test_tuning_twice_is_one_setting() -> None:
    from deblursr_core.allocator import tune_allocator

    assert tune_allocator() == tune_allocator()
