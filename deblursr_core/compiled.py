"""numba for the library's compiled CPU kernels, configured once (``None`` where not installed).

numba's OpenMP threading layer spins its idle threads, and beside torch's own OpenMP pool that
made every torch call in the process 20-30x slower (measured: a 96 x 128 deblur 0.29 s instead of
0.010 s). The workqueue layer sleeps when idle, so the parallel kernels (``render_cpu``, the
threshold's) use it; NUMBA_THREADING_LAYER, if set, still wins.

The workqueue layer runs one parallel kernel at a time per process: a second thread launching one
meanwhile aborts the whole process ("Concurrent access has been detected"). Two deblurs at once
(two nodes in one component container, a user's thread pool, a pipelined node) are normal, so
every parallel kernel is a ``ParallelKernel``: compiled parallel and serial, the parallel one run
by one thread at a time (``PARALLEL_LOCK``), any other caller, and any thread with one numba
thread, running the serial one at once.
"""

from __future__ import annotations

import os
import threading
import types
from collections.abc import Callable
from typing import Any

try:
    import numba
except ImportError:  # numba is a requirement; without it the numpy / torch paths are used
    numba = None
else:
    if 'NUMBA_THREADING_LAYER' not in os.environ:
        numba.config.THREADING_LAYER = 'workqueue'

__all__ = ['PARALLEL_LOCK', 'ParallelKernel', 'numba']

PARALLEL_LOCK = threading.Lock()  # held while a parallel kernel runs: one per process


class ParallelKernel:
    """``fn`` (with ``numba.prange`` loops) compiled twice with ``options``: parallel=True and
    serial (prange runs as range). A call takes the parallel one where the calling thread's numba
    thread count is above 1 and no other parallel kernel is running, else the serial one, so
    calls from several threads never meet in the threading layer and none waits for another."""

    def __init__(self, fn: Callable[..., Any], **options: Any) -> None:
        self.parallel = numba.njit(parallel=True, **options)(fn)
        self.serial = numba.njit(**options)(_renamed(fn, '_serial'))

    def __call__(self, *args: Any) -> Any:
        if numba.get_num_threads() > 1 and PARALLEL_LOCK.acquire(blocking=False):
            try:
                return self.parallel(*args)
            finally:
                PARALLEL_LOCK.release()
        return self.serial(*args)


def _renamed(fn: Callable[..., Any], suffix: str) -> Callable[..., Any]:
    """The same function under another name, for the serial build: numba's on-disk cache finds
    a function's machine code by its qualified name and signature, and under the one name the
    serial build ran the cached parallel code (measured: it still aborted beside a parallel
    kernel)."""
    copy = types.FunctionType(
        fn.__code__, fn.__globals__, fn.__name__ + suffix, fn.__defaults__, fn.__closure__
    )
    copy.__qualname__ = fn.__qualname__ + suffix
    copy.__module__ = fn.__module__
    copy.__doc__ = fn.__doc__
    return copy
