"""numba for the library's compiled CPU kernels (``None`` where not installed), and the thread
pool that runs them on several threads at once.

The kernels are compiled serial and release the GIL (``nogil=True``); a pass that takes several
threads splits its work into independent parts (bands of rows, chunks of events) and hands them
to ``run_parallel``, which runs them on the calling thread and on one shared pool, each thread
taking the next part as it finishes one; ``start`` runs one piece of work beside the caller's
(a deblur's threshold estimate beside its event tensor). They pay only where torch's idle OpenMP
threads do not spin through them: ``openmp.py``. numba's own parallel kernels (``prange``) are not used: its workqueue threading layer gave
no speed-up at 2 threads on a 2-vCPU AMD EPYC VM (the renderer 4.08 ms against 4.20 on one
thread, where two bands on this pool took 2.46), aborts the process when two threads launch
parallel kernels at once ("Concurrent access has been detected"), and its OpenMP layer spins its
idle threads beside torch's (every torch call 20-30x slower). The workqueue layer is still
configured, for any caller's own parallel kernels; NUMBA_THREADING_LAYER, if set, wins.
"""

from __future__ import annotations

import itertools
import os
import threading
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor, wait

try:
    import numba
except ImportError:  # numba is a requirement; without it the numpy / torch paths are used
    numba = None
else:
    if 'NUMBA_THREADING_LAYER' not in os.environ:
        numba.config.THREADING_LAYER = 'workqueue'

__all__ = ['BANDS_PER_THREAD', 'numba', 'row_bands', 'run_parallel', 'start', 'thread_bands']


class _Pool:
    """One thread pool for every split pass of the process, grown to the most workers asked."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._workers = 0
        self._executor: ThreadPoolExecutor | None = None

    def get(self, workers: int) -> ThreadPoolExecutor:
        with self._lock:
            if self._executor is None or self._workers < workers:
                old, self._workers = self._executor, workers
                self._executor = ThreadPoolExecutor(
                    workers, thread_name_prefix='deblursr', initializer=_mark_worker
                )
                if old is not None:
                    old.shutdown(wait=False)  # its running calls finish; it takes no new ones
            return self._executor

    def forget(self) -> None:
        """In a forked child: the parent's worker threads do not exist there; start afresh."""
        self._lock = threading.Lock()
        self._workers, self._executor = 0, None


# A pass split over several threads takes this many bands a thread, so that a slower thread (a
# vCPU its host is busy with) takes fewer of them (run_parallel).
BANDS_PER_THREAD = 4
_POOL = _Pool()
os.register_at_fork(after_in_child=_POOL.forget)
_LOCAL = threading.local()


def _mark_worker() -> None:
    _LOCAL.worker = True


def run_parallel(calls: list[tuple[Callable[..., object], tuple]], threads: int = 0) -> None:
    """Run ``fn(*args)`` for each call on this thread and ``threads - 1`` of the shared pool's
    (default: one thread a call), and return when all have finished; the first error is raised
    after that. The threads take the calls in order from one list, each its next as it
    finishes one: more calls than threads balance a slower thread (a vCPU its host is busy
    with), and where the pool's threads have not started, this one runs every call itself.
    Any number of threads may call at once. Called on a pool thread (inside work handed to
    ``start``) it runs every call there: waiting there for helpers queued behind that very
    work could wait forever."""
    if len(calls) == 1 or getattr(_LOCAL, 'worker', False):
        for fn, args in calls:
            fn(*args)
        return
    taken = itertools.count()  # next() is atomic under the GIL: each call is taken once
    errors: list[BaseException] = []

    def take() -> None:
        for k in iter(taken.__next__, None):
            if k >= len(calls):
                return
            fn, args = calls[k]
            try:
                fn(*args)
            except BaseException as error:  # noqa: BLE001 - raised by the caller after all
                errors.append(error)

    helpers = min(threads or len(calls), len(calls)) - 1
    futures = [_POOL.get(helpers).submit(take) for _ in range(helpers)]
    take()
    wait(futures)
    if errors:
        raise errors[0]


def start(fn: Callable[..., object], *args: object, beside: bool = True) -> Future:
    """``fn(*args)`` started on the shared pool, to run beside the caller's own work (GIL-free
    kernels); with ``beside`` False (one thread) it runs here, now. The Future holds its result
    or error."""
    if beside:
        return _POOL.get(1).submit(fn, *args)
    done: Future = Future()
    try:
        done.set_result(fn(*args))
    except BaseException as error:  # noqa: BLE001 - handed to the caller through the Future
        done.set_exception(error)
    return done


def row_bands(rows: int, parts: int, least: int = 1) -> list[tuple[int, int]]:
    """``rows`` split into at most ``parts`` contiguous (first, last) bands of near-equal size,
    each of at least ``least`` rows where there are more than one (one band for ``rows`` <
    2 * ``least`` or ``parts`` <= 1)."""
    parts = max(1, min(int(parts), rows // max(1, least)))
    return [(rows * k // parts, rows * (k + 1) // parts) for k in range(parts)]


def thread_bands(rows: int, threads: int, least: int = 1) -> list[tuple[int, int]]:
    """``row_bands`` for a pass on ``threads`` threads: ``BANDS_PER_THREAD`` bands a thread where
    there are several, one band on one thread."""
    return row_bands(rows, threads * BANDS_PER_THREAD if threads > 1 else 1, least)
