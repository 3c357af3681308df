"""glibc allocator settings for the long-running studio server.

Why: every websocket client that connects gets the whole scene replayed (meshes, images,
GUI state), serialised into large buffers on viser's event loop thread and freed when it
is sent. glibc raises its mmap threshold dynamically after the first large free (up to
32 MiB), so from then on those buffers come from the heap arenas, and freed heap memory
above the arenas' live data is not given back to the OS. A fixed threshold turns the
dynamic adjustment off: allocations of `MMAP_THRESHOLD_BYTES` and more are always
mmap-ed, and unmapped (returned) when freed. Most of the reconnect growth turned out to be
live garbage instead (each client's state in a reference cycle, broken by
`studio.web._clearing_frame`); with that fixed the thresholds matter little (4.1 vs 7.3 kB
per reconnect). Measured in docs/RELIABILITY.md; `memory_report` below is the tool.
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


#: Opt-in memory report (a debugging aid, off by default and not reachable from the API):
#: with ``STUDIO_MEMORY_DUMP=/some/file.jsonl`` in its environment, the page server
#: (`studio.web.WebView`, so `studio serve` without --headless) appends one JSON line of
#: `memory_report()` to that file on every SIGUSR1. Used by the reconnect test and
#: `bench/bench_soak.py --reconnects` (docs/RELIABILITY.md).
MEMORY_DUMP_ENV = "STUDIO_MEMORY_DUMP"


def _rss_kb() -> int:
    with open("/proc/self/status") as f:
        return int(next(ln for ln in f if ln.startswith("VmRSS")).split()[1])


def memory_report(top: int = 15) -> dict:
    """What the process holds, in this order: RSS; the objects only reference cycles keep
    (what a full garbage collection finds unreachable, by type, and the code of the frames
    among them), after which they are freed; RSS again; RSS after ``malloc_trim(0)`` (the
    free heap glibc kept). Collecting and trimming change the process: call it to
    diagnose, not in the normal path."""
    import collections
    import gc
    import types

    out: dict = {"unix": round(__import__("time").time(), 3), "rss_kb": _rss_kb()}
    flags = gc.get_debug()
    gc.set_debug(gc.DEBUG_SAVEALL)
    try:
        out["gc_unreachable"] = gc.collect()
        kinds = collections.Counter(type(o).__qualname__ for o in gc.garbage)
        frames = collections.Counter(o.f_code.co_qualname for o in gc.garbage if isinstance(o, types.FrameType))
    finally:
        gc.garbage.clear()
        gc.set_debug(flags)
    gc.collect()                # now frees what the saved list held
    out["garbage_types"] = dict(kinds.most_common(top))
    out["garbage_frames"] = dict(frames.most_common(top))
    out["python_objects"] = len(gc.get_objects())
    out["rss_kb_after_gc"] = _rss_kb()
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or None)
        libc.malloc_trim(0)
        out["rss_kb_after_malloc_trim"] = _rss_kb()
    except (OSError, AttributeError):
        pass
    out["threads"] = len(os.listdir("/proc/self/task"))
    return out


def install_memory_dump(path: str | None = None) -> bool:
    """With `path` (default: $STUDIO_MEMORY_DUMP) set, append `memory_report()` as a JSON
    line to it on SIGUSR1. Returns False (and installs nothing) without a path or off the
    main thread (where signal handlers cannot be set)."""
    import json
    import signal
    import threading

    path = path or os.environ.get(MEMORY_DUMP_ENV)
    if not path or threading.current_thread() is not threading.main_thread():
        return False

    def dump(_sig, _frame) -> None:
        line = json.dumps(memory_report())
        with open(path, "a") as f:
            f.write(line + "\n")

    signal.signal(signal.SIGUSR1, dump)
    return True
