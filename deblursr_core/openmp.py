"""torch's OpenMP threads told to spin briefly when a parallel region ends, then sleep.

GNU OpenMP (libgomp, which torch's Linux wheels ship) keeps its idle threads spinning after every
parallel region for ``GOMP_SPINCOUNT`` rounds (300 000 when nothing is set), in case another
region follows at once. A deblur at several threads alternates torch's regions (convolutions, the
head's products) with compiled passes that split their rows over threads of their own
(``compiled.run_parallel``: the pooling, the sparse event input, the renderer; the frame's filter
beside the network), and there the spinning threads hold the cores those passes need.

Measured on a 2-vCPU AMD EPYC VM, 2 threads, 260 x 346 (``bench/bench_ratio.py --cases fast_c
default_c --threads 2 --rounds 7``, three processes for each setting, alternating): ``fast_c``
0.57-0.64 of ResNet-18 with libgomp's default, 0.52-0.53 at ``GOMP_SPINCOUNT=10000``, 0.53-0.55
with ``OMP_WAIT_POLICY=PASSIVE`` (no spinning); ``default_c``, whose head runs many short regions
back to back, 3.22-3.33 / 2.98-3.25 / 3.25-3.75. 10 000 rounds (about a quarter of a millisecond
there) keep the threads awake between back-to-back regions and hand the cores over soon after.
One thread has no parallel regions: nothing changes there.

libgomp reads the count once, when torch loads it, so it can only be set before torch is
imported: ``deblursr_core`` sets ``GOMP_SPINCOUNT`` on import where torch is not loaded yet and
the environment names no wait policy of its own (``OMP_WAIT_POLICY`` or ``GOMP_SPINCOUNT``: a
user's setting wins). A process that imported torch first keeps libgomp's default; setting
``GOMP_SPINCOUNT=10000`` in its environment gives it the same. Other OpenMP runtimes ignore it.
"""

from __future__ import annotations

import os
import sys

__all__ = ['SET_HERE', 'SPIN_COUNT', 'quiet_openmp']

SPIN_COUNT = '10000'
_USERS = ('OMP_WAIT_POLICY', 'GOMP_SPINCOUNT')


def quiet_openmp() -> bool:
    """Set ``GOMP_SPINCOUNT`` to ``SPIN_COUNT`` unless torch is loaded or the environment names
    a wait policy; True where it was set."""
    if 'torch' in sys.modules or any(name in os.environ for name in _USERS):
        return False
    os.environ['GOMP_SPINCOUNT'] = SPIN_COUNT
    return True


SET_HERE = quiet_openmp()  # on deblursr_core's import, before anything of it loads torch
