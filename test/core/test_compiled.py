"""The shared pool of the compiled passes (``compiled.run_parallel``): parts run at once, errors
surface after every part has finished, several callers at once neither abort nor change results,
and a pass split into bands gives the frames of one band."""

from __future__ import annotations

import itertools
import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from deblursr_core import compiled

REPO = Path(__file__).resolve().parents[2]


def test_a_failing_worker_call_is_raised_after_every_call_has_finished() -> None:
    finished = []

    def slow() -> None:
        time.sleep(0.05)
        finished.append('slow')

    def failing() -> None:
        raise RuntimeError('worker failed')

    with pytest.raises(RuntimeError, match='worker failed'):
        compiled.run_parallel([(slow, ()), (failing, ()), (slow, ())])
    assert finished == ['slow', 'slow']


def test_the_parts_run_at_once_on_separate_threads() -> None:
    # Each part waits until every part has started: run one after another this would time out.
    barrier = threading.Barrier(3, timeout=10)
    names = []

    def part() -> None:
        names.append(threading.current_thread().name)
        barrier.wait()

    compiled.run_parallel([(part, ())] * 3)
    assert len(set(names)) == 3
    assert names.count(threading.current_thread().name) == 1  # the first part ran here


def test_work_handed_to_start_may_split_its_own_parts_without_waiting_forever() -> None:
    # on the pool's one thread, parts queued behind the running work would never start
    ran = []

    def part(k: int) -> None:
        ran.append(k)

    def work() -> str:
        compiled.run_parallel([(part, (k,)) for k in range(3)])
        return threading.current_thread().name

    name = compiled.start(work).result(timeout=10)
    assert name.startswith('deblursr') and ran == [0, 1, 2]
    done = compiled.start(work, beside=False)  # one thread: run here, now
    assert done.done() and done.result() == threading.current_thread().name


def test_an_error_in_work_handed_to_start_is_raised_by_its_result() -> None:
    def failing() -> None:
        raise RuntimeError('beside failed')

    for beside in (True, False):
        with pytest.raises(RuntimeError, match='beside failed'):
            compiled.start(failing, beside=beside).result(timeout=10)


@pytest.mark.parametrize(
    ('rows', 'parts', 'least', 'count'),
    [(10, 1, 1, 1), (10, 2, 1, 2), (10, 3, 1, 3), (2, 4, 1, 2), (1, 2, 1, 1), (0, 2, 1, 1),
     (10, 3, 4, 2), (10, 2, 6, 1), (16, 2, 8, 2)],
)  # fmt: skip
def test_row_bands_cover_the_rows_once_in_order(rows, parts, least, count) -> None:
    bands = compiled.row_bands(rows, parts, least)
    assert len(bands) == count
    assert count == 1 or min(hi - lo for lo, hi in bands) >= least
    assert bands[0][0] == 0 and bands[-1][1] == rows
    assert all(a[1] == b[0] for a, b in itertools.pairwise(bands))
    sizes = [hi - lo for lo, hi in bands]
    assert max(sizes) - min(sizes) <= 1
    assert rows == 0 or min(sizes) >= 1


@pytest.mark.parametrize(('taps', 'normalization'), [(1, 'exact'), (3, 'discrete'), (3, 'none')])
def test_the_renderer_gives_the_same_frames_on_any_number_of_threads(taps, normalization) -> None:
    render_cpu = pytest.importorskip('deblursr_core.render_cpu')
    if not render_cpu.AVAILABLE:
        pytest.skip('numba is not installed')
    rng = np.random.default_rng(0)
    n = 3
    cells = rng.normal(0, 1, (7, 7, 2, 2, n + 2 * n * taps * taps)).astype(np.float32)
    blurry = rng.random((13, 14)).astype(np.float32)  # an odd height: bands end inside a cell
    tau = np.linspace(-1, 1, 5).astype(np.float32)
    outs = [
        render_cpu.render_cells(cells, blurry, tau, n, taps, normalization, threads=t)
        for t in (1, 2, 3, 20)
    ]
    for out in outs[1:]:
        np.testing.assert_array_equal(out, outs[0])


def test_two_threads_deblurring_at_once_neither_abort_the_process_nor_change_the_frames() -> None:
    # In a child process: with numba's parallel kernels this aborted (SIGABRT) with "Concurrent
    # access has been detected" from its workqueue layer; the pool takes any number of callers.
    script = textwrap.dedent(
        """
        import threading
        import numpy as np
        import torch
        from deblursr_core import Deblurrer
        from deblursr_core.data.generate import generate_sample
        from deblursr_core.data.synth import SampleConfig

        torch.set_num_threads(2)  # the Deblurrer's passes split in two: the pool is in play
        s = generate_sample('test', 0, 3, SampleConfig(height=96, width=128, internal_rate=3))
        window = tuple(int(t) for t in s['exposure_ns'])
        stamps = np.linspace(*window, 6).astype(np.int64)
        d = Deblurrer.load('fast')
        ref = d.deblur(s['blurry'], s['events'], window, stamps)
        results = []

        def work():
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
