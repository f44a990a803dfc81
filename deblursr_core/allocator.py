"""glibc's malloc told to keep freed memory for the next call, instead of handing it back to the
kernel and faulting it in again.

A deblur allocates and frees the same large tensors on every call. glibc's malloc serves a large
block with a fresh ``mmap`` whenever the heap cannot, returns a freed one above its mmap threshold
(adaptive: it follows the largest block freed) to the kernel, and trims the heap's top once more
than twice that is free. The next call then touches new pages: a page fault every 4 kB, each
zero-filled by the kernel. ``default`` at 260 x 346 took 18-25 k faults a call (70-100 MB) and
286 ms, 242 ms without them (one thread, an AMD EPYC VM, where a fault is expensive); ``fast``
reuses its smaller blocks and faults none at that size, but at 1280 x 720 its tensors pass the
threshold too.

``tune_allocator`` fixes the mmap threshold at its largest value (32 MB: blocks up to it come
from the heap) and the trim threshold at 1 GB, so a steady stream of deblurs runs at a steady
resident size with no faults. A process-wide setting: the node, ``deblur_bag``, the CLI and the
benches call it at start; a library user calls it once if the process is theirs to tune. The
price: memory freed below the top of the heap stays with the process (its peak working set).
"""

from __future__ import annotations

import ctypes
import ctypes.util
import functools

__all__ = ['MMAP_THRESHOLD', 'TRIM_THRESHOLD', 'tune_allocator']

# mallopt's parameters (glibc's malloc.h)
_M_TRIM_THRESHOLD = -1
_M_MMAP_THRESHOLD = -3
MMAP_THRESHOLD = 32 * 1024 * 1024  # glibc's largest (HEAP_MAX_SIZE / 2 on 64-bit systems)
TRIM_THRESHOLD = 1024 * 1024 * 1024


@functools.cache
def tune_allocator() -> bool:
    """Set glibc malloc's mmap and trim thresholds (module docstring) once per process; False
    where the C library is not glibc (musl, macOS) or refused a value, and nothing changed."""
    name = ctypes.util.find_library('c')
    try:
        libc = ctypes.CDLL(name)
        mallopt = libc.mallopt
        libc.gnu_get_libc_version  # noqa: B018 - present in glibc only
    except (OSError, AttributeError, TypeError):
        return False
    mallopt.argtypes = [ctypes.c_int, ctypes.c_int]
    mallopt.restype = ctypes.c_int
    return bool(
        mallopt(_M_MMAP_THRESHOLD, MMAP_THRESHOLD) and mallopt(_M_TRIM_THRESHOLD, TRIM_THRESHOLD)
    )
