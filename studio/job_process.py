"""Run one job's work in a child process (multiprocessing 'spawn'), reporting back to its
`studio.jobs.JobContext`.

Why a process and not a thread: the work (sweep planning, IK, MuJoCo stepping, torch) is
Python-heavy and would contend for the GIL with the studio's sim thread and the viser
event loop; a child process shares nothing with them, runs at a lower CPU priority
(nice +5), and can be killed if it ignores a cancel. The child gets a plain dict payload
(a scene snapshot, names resolved to paths), calls ``module:function(payload, progress,
cancel)`` and sends ``progress`` / ``result`` / ``error`` messages over a queue; cancel is
a multiprocessing Event the data / policy layers poll between chunks.
"""
from __future__ import annotations

import multiprocessing as mp
import os
import queue
import time
import traceback

KILL_AFTER_CANCEL_S = 20.0
JOB_NICE = 15          # the live sim (nice 0) wins the CPU whenever it wants it


class JobProcessError(RuntimeError):
    pass


def _child(target: str, payload: dict, q, cancel) -> None:
    os.environ.setdefault("MUJOCO_GL", "egl")
    try:
        os.nice(JOB_NICE)
    except OSError:
        pass
    try:
        import importlib

        mod, fn = target.split(":")
        func = getattr(importlib.import_module(mod), fn)

        def progress(done, total, stage=None, **info):
            q.put(("progress", int(done), int(total), stage, info))

        res = func(payload, progress=progress, cancel=cancel)
        q.put(("result", res))
    except BaseException as e:  # everything goes back to the parent
        q.put(("error", f"{type(e).__name__}: {e}", traceback.format_exc(limit=8)))


def run_in_process(ctx, target: str, payload: dict):
    """Run target(payload, progress=, cancel=) in a child; returns its result.

    Raises JobProcessError with the child's message when it fails or dies."""
    mpx = mp.get_context("spawn")
    q = mpx.Queue()
    cancel = mpx.Event()
    p = mpx.Process(target=_child, args=(target, payload, q, cancel), name=f"studio-job-{ctx.job.id}", daemon=True)
    p.start()
    ctx.log(f"job process pid {p.pid}")
    cancelled_at = None
    try:
        while True:
            if ctx.cancel.is_set() and cancelled_at is None:
                cancel.set()
                cancelled_at = time.monotonic()
            try:
                msg = q.get(timeout=0.2)
            except queue.Empty:
                if not p.is_alive():
                    # drain a message that raced the exit
                    try:
                        msg = q.get(timeout=0.5)
                    except queue.Empty:
                        raise JobProcessError(f"job process exited with code {p.exitcode}") from None
                elif cancelled_at is not None and time.monotonic() - cancelled_at > KILL_AFTER_CANCEL_S:
                    p.terminate()
                    raise JobProcessError("job process ignored the cancel; terminated")
                else:
                    continue
            kind = msg[0]
            if kind == "progress":
                _, done, total, stage, info = msg
                ctx.progress(done, total, stage, **info)
            elif kind == "result":
                return msg[1]
            elif kind == "error":
                ctx.log(msg[2])
                raise JobProcessError(msg[1])
    finally:
        p.join(5)
        if p.is_alive():
            p.kill()
            p.join(2)
        q.close()
