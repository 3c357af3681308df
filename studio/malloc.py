"""glibc allocator settings for the long-running studio server.

Why: every websocket client that connects gets the whole scene replayed (meshes, images,
GUI state), serialised into large buffers on viser's event loop thread and freed when it
is sent. glibc raises its mmap threshold dynamically after the first large free (up to
32 MiB), so from then on those buffers come from the heap arenas, and freed heap memory
above the arenas' live data is not given back to the OS: the server's RSS stepped up by
12-41 MB per 200 reconnects although no Python object outlived its client (tracemalloc
and gc counts flat; ``malloc_trim(0)`` gave all of it back). A fixed threshold turns the
dynamic adjustment off: allocations of `MMAP_THRESHOLD_BYTES` and more are always
mmap-ed, and unmapped (returned) when freed. Measured in docs/RELIABILITY.md.
"""
from __future__ import annotations

import ctypes
import ctypes.util
import os

M_TRIM_THRESHOLD = -1
M_MMAP_THRESHOLD = -3
#: 1 MiB: the per-client replay buffers are larger; camera frames (192 x 192 RGB, 110 kB)
#: and JSON answers stay on the heap, so the sim and the API pay no extra mmap calls.
MMAP_THRESHOLD_BYTES = 1 << 20
#: give the top of the heap back once 4 MiB of it is free (glibc's default is 128 kB but
#: it grows dynamically with the mmap threshold; fixing one fixes both).
TRIM_THRESHOLD_BYTES = 4 << 20
#: set to 1 to keep glibc's dynamic thresholds (the "before" of `bench/bench_soak.py --reconnects`)
KEEP_DEFAULTS_ENV = "STUDIO_GLIBC_MALLOC_DEFAULTS"


def fix_malloc_thresholds(mmap_bytes: int = MMAP_THRESHOLD_BYTES, trim_bytes: int = TRIM_THRESHOLD_BYTES) -> bool:
    """Set glibc's mmap and trim thresholds to fixed values (process-wide, for allocations
    made from now on). Returns False where the C library has no ``mallopt`` (not glibc) or
    `KEEP_DEFAULTS_ENV` is 1."""
    if os.environ.get(KEEP_DEFAULTS_ENV) == "1":
        return False
    name = ctypes.util.find_library("c")
    try:
        libc = ctypes.CDLL(name or None)
        mallopt = libc.mallopt
    except (OSError, AttributeError):
        return False
    mallopt.argtypes = [ctypes.c_int, ctypes.c_int]
    mallopt.restype = ctypes.c_int
    return bool(mallopt(M_MMAP_THRESHOLD, int(mmap_bytes))) and bool(mallopt(M_TRIM_THRESHOLD, int(trim_bytes)))
