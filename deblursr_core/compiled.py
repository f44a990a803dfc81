"""numba for the library's compiled CPU kernels, configured once (``None`` where not installed).

numba's OpenMP threading layer spins its idle threads, and beside torch's own OpenMP pool that
made every torch call in the process 20-30x slower (measured: a 96 x 128 deblur 0.29 s instead of
0.010 s). The workqueue layer sleeps when idle, so the parallel kernels (``render_cpu``,
``voxel_cpu``) use it; NUMBA_THREADING_LAYER, if set, still wins. The workqueue layer runs one
parallel kernel at a time per process: the library calls them from one thread at a time.
"""

from __future__ import annotations

import os

try:
    import numba
except ImportError:  # numba is a requirement; without it the numpy / torch paths are used
    numba = None
else:
    if 'NUMBA_THREADING_LAYER' not in os.environ:
        numba.config.THREADING_LAYER = 'workqueue'

__all__ = ['numba']
