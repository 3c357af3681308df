"""Run one job's task in a child process (multiprocessing 'spawn'), reporting back to its
`studio.jobs.manager.JobContext`.

Why a process and not a thread: the work (sweep planning, IK, MuJoCo stepping, torch) is
Python-heavy and would contend for the GIL with the studio's sim thread and the viser
event loop; a child process shares nothing with them, runs at a lower CPU priority, and
can be killed if it ignores a cancel. The child gets a plain dict payload (a scene
snapshot, names resolved to paths), calls ``task(payload, progress=, cancel=)`` (a
module-level function of `studio.jobs.tasks`, pickled by reference) and sends
``progress`` / ``result`` / ``error`` messages over a queue; cancel is a multiprocessing
Event the data / policy layers poll between chunks.

The child never outlives the server. Two independent ways tell it that its parent died
(also after a SIGKILL of the server): the kernel sends SIGTERM (``prctl(PR_SET_PDEATHSIG)``,
Linux; it fires when the *thread* that started the child ends, the job worker thread here)
and a watchdog thread polls ``getppid()`` every `PARENT_POLL_S` (any POSIX system, and
independent of the main thread being busy). Either sets the child's own cancel (the task
closes its files at the next chunk) and arms ``alarm(CHILD_GRACE_S)`` with SIGALRM left at
its default action, so the kernel ends the process after the grace even if the task never
returns to the interpreter. SIGINT and SIGHUP from the terminal are ignored: the server
decides (a Ctrl-C in the terminal reaches the whole process group).

A child that exits after its parent died is reparented to the nearest subreaper or PID 1;
if that never reaps (some container inits), an exited child stays a process-table entry
(a zombie: no memory, no files) until the container ends. docs/RELIABILITY.md says what to
run the studio under.
"""
from __future__ import annotations

import ctypes
import math
import multiprocessing as mp
import os
import queue
import select
import signal
import threading
import time
import traceback

KILL_AFTER_CANCEL_S = 20.0     # a cancelled task that has not ended by then is terminated
SHUTDOWN_GRACE_S = 2.0         # the server is stopping: this long to close files, then SIGKILL
CHILD_GRACE_S = 5.0            # parent gone (SIGTERM): this long to close files, then exit
JOB_NICE = 15                  # the live sim (nice 0) wins the CPU whenever it wants it
PR_SET_PDEATHSIG = 1
PARENT_POLL_S = 0.5           # the watchdog's look at getppid()
NO_PDEATHSIG_ENV = "STUDIO_JOB_NO_PDEATHSIG"


class JobProcessError(RuntimeError):
    pass


def _die_with_parent(parent_pid: int, cancel) -> None:
    """Parent gone (SIGTERM from the kernel, or the watchdog sees a new parent pid): arm
    ``alarm(CHILD_GRACE_S)`` (SIGALRM at its default action: it ends the process whatever the
    task is doing, no Python code has to run for it) and set cancel.

    The SIGTERM handler does only signal-safe work (it runs in the main thread, which may
    hold cancel's lock inside ``cancel.is_set()``: setting cancel there could deadlock); it
    wakes the watchdog thread, which sets cancel. It also switches SIGTERM to SIG_IGN: the
    kernel sends the parent-death signal again each time the child is reparented from one
    dying thread of the server to another, and the interpreter's finalisation puts a Python
    handler back to SIG_DFL, so a late repeat would end a child that had closed its files
    with -SIGTERM instead of 0."""
    armed = threading.Lock()
    wake_r, wake_w = os.pipe()

    def arm() -> None:
        if armed.acquire(blocking=False):      # once: a second alarm() would restart the grace
            signal.alarm(int(math.ceil(CHILD_GRACE_S)))

    def on_sigterm(signum, frame) -> None:
        signal.signal(signal.SIGTERM, signal.SIG_IGN)
        arm()
        os.write(wake_w, b"x")

    def watch() -> None:
        while os.getppid() == parent_pid:
            if select.select([wake_r], [], [], PARENT_POLL_S)[0]:
                break
        arm()
        cancel.set()

    signal.signal(signal.SIGALRM, signal.SIG_DFL)
    signal.signal(signal.SIGTERM, on_sigterm)
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGHUP, signal.SIG_IGN)
    if os.environ.get(NO_PDEATHSIG_ENV) != "1":    # a test switches it off to check the watchdog alone
        try:
            libc = ctypes.CDLL(None, use_errno=True)
            libc.prctl(PR_SET_PDEATHSIG, int(signal.SIGTERM), 0, 0, 0)
        except (OSError, AttributeError):   # not Linux: the watchdog still sees the parent go
            pass
    # started before the check below: a parent that died before prctl took effect is seen too
    threading.Thread(target=watch, name="studio-job-parent-watch", daemon=True).start()


def _child(task, payload: dict, q, cancel, parent_pid: int) -> None:
    _die_with_parent(parent_pid, cancel)
    os.environ.setdefault("MUJOCO_GL", "egl")
    try:
        os.nice(JOB_NICE)
    except OSError:
        pass
    try:
        def progress(done, total, stage=None, **info):
            q.put(("progress", int(done), int(total), stage, info))

        res = task(payload, progress=progress, cancel=cancel)
        q.put(("result", res))
    except BaseException as e:  # everything goes back to the parent
        q.put(("error", f"{type(e).__name__}: {e}", traceback.format_exc(limit=8)))


def run_in_process(ctx, task, payload: dict):
    """Run task(payload, progress=, cancel=) in a child; returns its result.

    Raises JobProcessError with the child's message when it fails or dies. When the
    server stops (ctx.stopping) the child gets SHUTDOWN_GRACE_S, then SIGKILL."""
    mpx = mp.get_context("spawn")
    q = mpx.Queue()
    cancel = mpx.Event()
    p = mpx.Process(target=_child, args=(task, payload, q, cancel, os.getpid()),
                    name=f"studio-job-{ctx.job.id}", daemon=True)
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
                elif cancelled_at is not None:
                    waited = time.monotonic() - cancelled_at
                    if ctx.stopping.is_set() and waited > SHUTDOWN_GRACE_S:
                        p.kill()
                        raise JobProcessError("the studio stopped; job process killed") from None
                    if waited > KILL_AFTER_CANCEL_S:
                        p.terminate()
                        raise JobProcessError("job process ignored the cancel; terminated")
                    continue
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
        p.join(5 if not ctx.stopping.is_set() else 1)
        if p.is_alive():
            p.kill()
            p.join(2)
        q.close()
        q.join_thread()
