"""The parallel kernels under concurrent callers: numba's workqueue threading layer aborts the
whole process when two threads launch parallel kernels at once, so ``ParallelKernel`` runs the
parallel build for one thread at a time and the serial build for every other caller."""

from __future__ import annotations

import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from deblursr_core import compiled

numba = pytest.importorskip('numba')
REPO = Path(__file__).resolve().parents[2]


def _row_sums(a, out):  # pragma: no cover - compiled
    for i in numba.prange(a.shape[0]):
        out[i] = a[i].sum()


def test_the_serial_build_runs_while_another_thread_holds_the_parallel_one() -> None:
    kernel = compiled.ParallelKernel(_row_sums, nogil=True)
    a = np.arange(12.0).reshape(4, 3)
    expected = a.sum(1)
    for holder in (False, True):
        if holder:
            assert compiled.PARALLEL_LOCK.acquire(blocking=False)
        try:
            out = np.zeros(4)
            kernel(a, out)
            np.testing.assert_array_equal(out, expected)
        finally:
            if holder:
                compiled.PARALLEL_LOCK.release()
    assert kernel.serial.signatures  # the held lock sent the call to the serial build
    assert not compiled.PARALLEL_LOCK.locked()


def test_two_threads_deblurring_at_once_neither_abort_the_process_nor_change_the_frames() -> None:
    # In a child process: before ParallelKernel this aborted (SIGABRT) with "Concurrent access
    # has been detected" from numba's workqueue layer.
    script = textwrap.dedent(
        """
        import threading
        import numpy as np
        import torch
        from deblursr_core import Deblurrer
        from deblursr_core.compiled import numba
        from deblursr_core.data.generate import generate_sample
        from deblursr_core.data.synth import SampleConfig

        torch.set_num_threads(2)
        s = generate_sample('test', 0, 3, SampleConfig(height=96, width=128, internal_rate=3))
        window = tuple(int(t) for t in s['exposure_ns'])
        stamps = np.linspace(*window, 6).astype(np.int64)
        d = Deblurrer.load('fast')
        ref = d.deblur(s['blurry'], s['events'], window, stamps)
        results = []

        def work():
            numba.set_num_threads(2)  # each thread its own: the parallel build is in play
            for _ in range(6):
                results.append(np.array_equal(d.deblur(s['blurry'], s['events'], window, stamps), ref))

        threads = [threading.Thread(target=work) for _ in range(3)]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        print('equal', sum(results), 'of', len(results))
        """
    )
    done = subprocess.run(
        [sys.executable, '-c', script], cwd=REPO, capture_output=True, text=True, timeout=300
    )
    assert done.returncode == 0, done.stderr[-2000:]
    assert 'equal 18 of 18' in done.stdout


def test_parallel_and_serial_builds_agree_on_the_renderer() -> None:
    from deblursr_core import render_cpu

    rng = np.random.default_rng(0)
    n, taps = 3, 1
    cells = rng.normal(0, 1, (6, 7, 2, 2, n + 2 * n * taps)).astype(np.float32)
    blurry = rng.random((12, 14)).astype(np.float32)
    tau = np.linspace(-1, 1, 5).astype(np.float32)
    outs = []
    for holder in (False, True):
        if holder:
            assert compiled.PARALLEL_LOCK.acquire(blocking=False)
        try:
            outs.append(render_cpu.render_cells(cells, blurry, tau, n, 1, 'exact', threads=2))
        finally:
            if holder:
                compiled.PARALLEL_LOCK.release()
    np.testing.assert_array_equal(outs[0], outs[1])
