"""One-off probe (PERFORMANCE.md section 2): does backing the 1280 x 720 event tensor with 2 MB
transparent huge pages speed up the compiled add + sparse clear of 1 M events? (It did not pay: 3-5 %.)

    tools/run.sh .venv/bin/python bench/probe_hugepages.py
"""

import mmap
import re
import time

import numpy as np

from deblursr_core.events import EVENT_DTYPE
from deblursr_core.voxel_cpu import clear_cells, clear_step, voxelize_into

H, W, B = 720, 1280, 13
n = 1_000_000
size = 2 * B * H * W


def plain():
    return np.zeros(size, np.float32)


def huge():
    m = mmap.mmap(-1, size * 4 + (2 << 20), flags=mmap.MAP_PRIVATE | mmap.MAP_ANONYMOUS)
    m.madvise(mmap.MADV_HUGEPAGE)
    a = np.frombuffer(m, dtype=np.uint8)
    off = (-a.ctypes.data) % (2 << 20)
    g = a[off : off + size * 4].view(np.float32)
    g[:] = 0
    return g, m


rng = np.random.default_rng(0)
sets = []
for _ in range(3):
    ev = np.zeros(n, EVENT_DTYPE)
    ev['t'] = np.sort(rng.integers(0, 100_000_000, n))
    ev['x'] = rng.integers(0, W, n)
    ev['y'] = rng.integers(0, H, n)
    ev['p'] = rng.choice([-1, 1], n)
    sets.append(ev)
gp = plain()
gh, m = huge()

print(
    'AnonHugePages',
    re.search(r'AnonHugePages:\s+(\d+)', open('/proc/self/smaps_rollup').read()).group(1),
    'kB',
)
for name, g in (('4K pages', gp), ('huge pages', gh), ('4K pages', gp), ('huge pages', gh)):
    for bil in (False, True):
        touched = np.empty(n, np.uint32)
        ts = []
        for r in range(9):
            ev = sets[r % 3]
            t = time.perf_counter()
            voxelize_into(ev, 0, 100_000_000, W, H * W, B, bil, False, g, touched)
            t1 = time.perf_counter()
            clear_cells(g, touched, clear_step(H * W, bil, False))
            t2 = time.perf_counter()
            ts.append((t1 - t, t2 - t1))
        a = np.array(ts)
        print(
            f'{name:10s} bilinear={bil!s:5s} add {1e3 * a[:, 0].min():6.1f} ms  clear {1e3 * a[:, 1].min():6.1f} ms  -> {n / 1e6 / (a.sum(1).min()):5.1f} M ev/s'
        )
