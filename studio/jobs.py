"""Long work as jobs: sweep, train, fine-tune, eval.

A job has an id, a kind, a state (queued | running | succeeded | failed | cancelled),
progress ``{done, total, fraction, stage, info}``, a result, and an append-only event list
that the API streams as server-sent events. One worker thread runs one job at a time (a
2-core machine gains nothing from running two); the rest wait in FIFO order.

Jobs never touch the studio's live Workcell: each runs in a child process with its own
Workcell, built from a snapshot of the scene taken when it was submitted (see
`studio.job_runners`, `studio.job_process`). That keeps the live view and teleop smooth
while a job runs (no GIL shared with the sim thread), and makes a job reproducible from
its parameters alone. Cancelling sets the job's event, which the data and policy layers
poll between chunks; what was produced so far is kept.
"""
from __future__ import annotations

import itertools
import logging
import threading
import time
import traceback
import uuid
from collections import deque
from dataclasses import dataclass, field
from typing import Any, Callable

from studio.errors import Conflict, NotFound

log = logging.getLogger(__name__)

STATES = ("queued", "running", "succeeded", "failed", "cancelled")
TERMINAL = ("succeeded", "failed", "cancelled")


@dataclass
class Job:
    id: str
    kind: str
    params: dict
    state: str = "queued"
    created: float = field(default_factory=time.time)
    started: float | None = None
    finished: float | None = None
    progress: dict = field(default_factory=lambda: {"done": 0, "total": 0, "fraction": 0.0,
                                                    "stage": None, "info": {}})
    result: Any = None
    error: str | None = None
    events: list = field(default_factory=list)
    cancel: threading.Event = field(default_factory=threading.Event)
    run: Callable | None = field(default=None, repr=False)

    def to_dict(self) -> dict:
        return {"id": self.id, "kind": self.kind, "params": self.params, "state": self.state,
                "created": self.created, "started": self.started, "finished": self.finished,
                "wall_s": round((self.finished or time.time()) - self.started, 3) if self.started else None,
                "progress": dict(self.progress), "result": self.result, "error": self.error,
                "events": len(self.events)}


class JobContext:
    """What a running job sees: its cancel event, a progress reporter and a log."""

    def __init__(self, mgr: "JobManager", job: Job):
        self._mgr, self.job = mgr, job
        self.cancel = job.cancel
        self._last = 0.0

    def progress(self, done: int, total: int, stage: str | None = None, **info) -> None:
        """Report progress; events are throttled to about 10 per second (the last one
        and every stage change always go out)."""
        j = self.job
        stage_changed = stage != j.progress.get("stage")
        frac = (float(done) / total) if total else 0.0
        j.progress = {"done": int(done), "total": int(total), "fraction": round(min(max(frac, 0.0), 1.0), 4),
                      "stage": stage, "info": info}
        now = time.monotonic()
        if stage_changed or done >= total or now - self._last >= 0.1:
            self._last = now
            self._mgr._event(j, "progress", **j.progress)

    def log(self, message: str) -> None:
        self._mgr._event(self.job, "log", message=message)


class JobManager:
    """Queue and run jobs on one worker thread; thread-safe."""

    def __init__(self, max_pending: int = 16, keep_finished: int = 200):
        self._jobs: dict[str, Job] = {}
        self._order: deque[str] = deque()
        self._pending: deque[str] = deque()
        self._cv = threading.Condition()
        self._max_pending = max_pending
        self._keep = keep_finished
        self._stop = False
        self._seq = itertools.count(1)
        self._listeners: list[Callable[[Job, dict], None]] = []
        self._worker = threading.Thread(target=self._loop, name="studio-jobs", daemon=True)
        self._worker.start()

    # ------------------------------------------------------------------ public
    def add_listener(self, fn: Callable[[Job, dict], None]) -> None:
        """fn(job, event) for every event of every job (called on the emitting thread)."""
        self._listeners.append(fn)

    def submit(self, kind: str, params: dict, run: Callable[[JobContext], Any]) -> Job:
        """Queue run(ctx) -> result as a job. Conflict (409) when too many are waiting."""
        with self._cv:
            if len(self._pending) >= self._max_pending:
                raise Conflict(f"{len(self._pending)} jobs are already waiting; cancel some first", 429)
            job = Job(id=uuid.uuid4().hex[:12], kind=kind, params=params, run=run)
            self._jobs[job.id] = job
            self._order.append(job.id)
            self._pending.append(job.id)
            self._event(job, "state", state="queued")
            self._trim()
            self._cv.notify_all()
        return job

    def get(self, job_id: str) -> Job:
        with self._cv:
            j = self._jobs.get(job_id)
        if j is None:
            raise NotFound(f"unknown job id {job_id!r}")
        return j

    def list(self) -> list[Job]:
        with self._cv:
            return [self._jobs[i] for i in self._order]

    def running(self) -> Job | None:
        with self._cv:
            for i in self._order:
                if self._jobs[i].state == "running":
                    return self._jobs[i]
        return None

    def cancel(self, job_id: str) -> Job:
        """Cancel a queued job at once, or ask a running one to stop. Terminal jobs: no-op."""
        job = self.get(job_id)
        with self._cv:
            if job.state == "queued":
                self._pending.remove(job.id)
                job.state = "cancelled"
                job.finished = time.time()
                self._event(job, "state", state="cancelled")
            elif job.state == "running":
                job.cancel.set()
                self._event(job, "log", message="cancel requested")
        return job

    def events_since(self, job_id: str, after: int, timeout: float) -> tuple[list[dict], bool]:
        """Events with seq > after (waiting up to timeout for one), and whether the job is over."""
        job = self.get(job_id)
        deadline = time.monotonic() + timeout
        with self._cv:
            while True:
                new = [e for e in job.events if e["seq"] > after]
                done = job.state in TERMINAL
                if new or done:
                    return new, done
                left = deadline - time.monotonic()
                if left <= 0:
                    return [], False
                self._cv.wait(left)

    def wait(self, job_id: str, timeout: float | None = None) -> Job:
        job = self.get(job_id)
        end = None if timeout is None else time.monotonic() + timeout
        with self._cv:
            while job.state not in TERMINAL:
                left = None if end is None else end - time.monotonic()
                if left is not None and left <= 0:
                    break
                self._cv.wait(left)
        return job

    def shutdown(self, timeout: float = 5.0) -> None:
        with self._cv:
            self._stop = True
            for j in self._jobs.values():
                if j.state == "running":
                    j.cancel.set()
            self._cv.notify_all()
        self._worker.join(timeout)

    # ---------------------------------------------------------------- internal
    def _event(self, job: Job, etype: str, **data) -> None:
        ev = {"seq": next(self._seq), "t": round(time.time(), 3), "job": job.id, "type": etype, **data}
        with self._cv:
            job.events.append(ev)
            if len(job.events) > 5000:       # a long job keeps its first and latest events
                del job.events[100:1100]
            self._cv.notify_all()
        for fn in list(self._listeners):
            try:
                fn(job, ev)
            except Exception:  # a broken listener must not break the job
                log.exception("job listener failed")

    def _trim(self) -> None:
        done = [i for i in self._order if self._jobs[i].state in TERMINAL]
        for i in done[: max(0, len(done) - self._keep)]:
            self._order.remove(i)
            del self._jobs[i]

    def _loop(self) -> None:
        while True:
            with self._cv:
                while not self._pending and not self._stop:
                    self._cv.wait()
                if self._stop:
                    return
                job = self._jobs[self._pending.popleft()]
                job.state = "running"
                job.started = time.time()
            self._event(job, "state", state="running")
            ctx = JobContext(self, job)
            try:
                result = job.run(ctx)
                state = "cancelled" if job.cancel.is_set() else "succeeded"
                job.result = result
            except Exception as e:
                state = "cancelled" if job.cancel.is_set() else "failed"
                job.error = f"{type(e).__name__}: {e}"
                log.warning("job %s (%s) %s: %s", job.id, job.kind, state, job.error)
                self._event(job, "log", message=traceback.format_exc(limit=6))
            with self._cv:
                job.state = state
                job.finished = time.time()
                job.run = None
            self._event(job, "state", state=state, result=job.result, error=job.error)
