"""torch's OpenMP threads told to sleep when a parallel region ends, not to spin.

By default GNU OpenMP (libgomp, which torch's Linux wheels ship) keeps its idle threads spinning
for a while after every parallel region, in case another follows at once. A deblur at several
threads alternates torch's regions (the convolutions, the head's products) with compiled passes
that split their rows over threads of their own (``compiled.run_parallel``: the pooling, the
sparse event input, the renderer; the frame's filter beside the network), and there the spinning
threads hold the cores those passes need. Measured on a 2-vCPU AMD EPYC VM, `fast` at 260 x 346,
2 threads: the split passes gave 1.02-1.04x (no gain) with the spinning default and 0.78-0.83x
under ``OMP_WAIT_POLICY=PASSIVE`` (paired in one process, three processes each); ``fast_c`` went
from 0.65-0.69 to 0.49-0.50 of ResNet-18 (``bench/bench_ratio.py``). One thread has no parallel
regions: nothing changes there.

The policy is read once, when torch loads libgomp, so it can only be set before torch is
imported: ``deblursr_core`` sets ``OMP_WAIT_POLICY=PASSIVE`` on import where torch is not loaded
yet and the environment names no policy of its own (``OMP_WAIT_POLICY`` or ``GOMP_SPINCOUNT``:
a user's setting wins). A process that imported torch first keeps its policy; setting
``OMP_WAIT_POLICY=PASSIVE`` in its environment gives it the same.
"""

from __future__ import annotations

import os
import sys

__all__ = ['POLICY', 'SET_HERE', 'quiet_openmp']

POLICY = 'PASSIVE'
_USERS = ('OMP_WAIT_POLICY', 'GOMP_SPINCOUNT')


def quiet_openmp() -> bool:
    """Set ``OMP_WAIT_POLICY`` to ``POLICY`` unless torch is loaded or the environment names a
    policy; True where it was set."""
    if 'torch' in sys.modules or any(name in os.environ for name in _USERS):
        return False
    os.environ['OMP_WAIT_POLICY'] = POLICY
    return True


SET_HERE = quiet_openmp()  # on deblursr_core's import, before anything of it loads torch
