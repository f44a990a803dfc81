"""glibc's malloc told to keep freed memory for the next call, instead of handing it back to the
kernel and faulting it in again.

A deblur allocates and frees the same large tensors on every call. glibc's malloc serves a block
above its mmap threshold (adaptive, at most 32 MB) with a fresh ``mmap`` and unmaps it when freed,
and trims the heap's top once more than twice the threshold is free. The next call then touches
new pages: a page fault every 4 kB, each zero-filled by the kernel. ``default`` at 260 x 346 took
16.7-25 k faults a call (70-100 MB; 286 ms, 242 ms without them: one thread, an AMD EPYC VM,
where a fault costs about 5 us); ``fast`` at 1280 x 720 took 48.9 k (190 MB: 444 ms, 314 ms
without them).

``tune_allocator`` turns glibc's mmap for single blocks off (every block comes from a heap and goes
back to it: a frame size's blocks are found free on the next call) and fixes the trim threshold
at 1 GB, so a steady stream of deblurs runs at a steady resident size with no faults. A
process-wide setting: the node, ``deblur_bag``, the CLI and the benches call it at start; a
library user calls it once if the process is theirs to tune. The price: memory once used stays
with the process (its peak working set, plus what fragments between sizes).
"""

from __future__ import annotations

import ctypes
import ctypes.util
import functools

__all__ = ['TRIM_THRESHOLD', 'tune_allocator']

# mallopt's parameters (glibc's malloc.h)
_M_TRIM_THRESHOLD = -1
_M_MMAP_MAX = -4  # the most blocks mmap serves at once: 0 turns it off for single blocks
TRIM_THRESHOLD = 1024 * 1024 * 1024


@functools.cache
def tune_allocator() -> bool:
    """Turn glibc malloc's mmap for single blocks off and fix its trim threshold (module
    docstring), once per process; False where the C library is not glibc (musl, macOS) or
    refused a value."""
    name = ctypes.util.find_library('c')
    try:
        libc = ctypes.CDLL(name)
        mallopt = libc.mallopt
        libc.gnu_get_libc_version  # noqa: B018 - present in glibc only
    except (OSError, AttributeError, TypeError):
        return False
    mallopt.argtypes = [ctypes.c_int, ctypes.c_int]
    mallopt.restype = ctypes.c_int
    return bool(mallopt(_M_TRIM_THRESHOLD, TRIM_THRESHOLD) and mallopt(_M_MMAP_MAX, 0))
