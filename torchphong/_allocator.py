"""Keep glibc's ``malloc`` from handing a frame's memory back to the kernel after every frame.

A frame allocates and frees a few megabytes of temporaries. glibc returns freed memory
at the top of its heap to the kernel once it exceeds a *trim threshold*, and serves
blocks above an *mmap threshold* with fresh ``mmap``s; both start small (128 KiB) and
grow, by glibc's own rule, to the size of the largest ``mmap``-served block a process
frees (at most 32 MiB on 64-bit). A process that has never freed a block that large
(a fresh one rendering small frames, say) gives its memory back after every frame and
takes it again, page by page, in the next: about 1,100 page faults per 128x128 frame of
a 1.3k-face sphere, ~1 ms of its ~8 ms (measured).

`settle_malloc_thresholds` frees one block of nearly that maximum once per process,
which moves glibc's thresholds where any process that has freed a large tensor already
has them: blocks up to 32 MiB come from the heap, and up to 64 MiB freed at its top is
kept for reuse. It sets no option (glibc's adaptive rule stays on) and touches no page
of the block; under another C library it does nothing, and under an allocator put in
glibc's place (jemalloc, tcmalloc) it is one allocation freed at once.
"""

from __future__ import annotations

import ctypes
import functools
import os

#: Just under glibc's largest adaptive mmap threshold (``DEFAULT_MMAP_THRESHOLD_MAX``,
#: 32 MiB on 64-bit), so that freeing the block still moves the thresholds.
PRIMING_BYTES = 31 << 20


def _is_glibc() -> bool:
    try:
        return os.confstr("CS_GNU_LIBC_VERSION").startswith("glibc")
    except (AttributeError, ValueError, OSError):  # not a GNU C library (or no confstr at all)
        return False


@functools.cache
def settle_malloc_thresholds() -> bool:
    """Once per process, on glibc: ``malloc`` and ``free`` one `PRIMING_BYTES` block
    (see the module docstring). Returns whether it did."""
    if not _is_glibc():
        return False
    libc = ctypes.CDLL(None)  # the process's malloc, whichever library provides it
    libc.malloc.restype, libc.malloc.argtypes = ctypes.c_void_p, [ctypes.c_size_t]
    libc.free.restype, libc.free.argtypes = None, [ctypes.c_void_p]
    libc.free(libc.malloc(PRIMING_BYTES))
    return True
