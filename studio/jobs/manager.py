"""The job manager: ids, states, progress, results, cancel, events, and a record on disk.

A job has an id, a kind, a state (queued | running | succeeded | failed | cancelled |
interrupted), progress ``{done, total, fraction, stage, info}``, a result, and an
append-only event list that the API streams as server-sent events. One worker thread runs
one job at a time (a 2-core machine gains nothing from running two); the rest wait in FIFO
order.

Every job is recorded in ``DIR/<id>/job.json`` (written atomically at each state change
and every few seconds of progress), so a job outlives the server: one that was queued or
running when the server stopped, however it stopped (SIGTERM, SIGKILL, a crash), reads
``interrupted`` after the next start and can be re-run with the parameters it was asked
for (`JobManager.request_of`), or resumed where its work is kept in pieces (a sweep goes on
into the same dataset, a training from its last saved step: `studio.jobs.specs.resume_job`;
``resume_of`` links the two). Cancelling sets the job's event, which the work polls
between chunks; what was produced so far is kept. `shutdown()` interrupts the running job
(its child process gets a short grace, then is killed) and the queued ones.
"""
from __future__ import annotations

import itertools
import json
import logging
import threading
import time
import traceback
import uuid
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

from sim.files import atomic_write_json
from studio.errors import Conflict, NotFound

log = logging.getLogger(__name__)

STATES = ("queued", "running", "succeeded", "failed", "cancelled", "interrupted")
TERMINAL = ("succeeded", "failed", "cancelled", "interrupted")
ACTIVE = ("queued", "running")
JOB_FILE = "job.json"
SAVE_PROGRESS_EVERY_S = 2.0


def _again(job_id: str) -> str:
    return (f"resume it (POST /api/jobs/{job_id}/resume: a sweep or a training goes on where it stopped) "
            f"or re-run it (POST /api/jobs/{job_id}/rerun)")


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
    request: dict = field(default_factory=dict)      # the params as asked (for a re-run)
    rerun_of: str | None = None
    resume_of: str | None = None                     # the interrupted job this one continues
    dir: Path | None = None                          # DIR/<id>: job.json and the job's own files
    # set by shutdown(): the server is stopping; the job ends as 'interrupted', its child
    # process is killed after a short grace
    stopping: threading.Event = field(default_factory=threading.Event)
    _n_events: int = 0                               # events of a job loaded from disk

    def to_dict(self) -> dict:
        return {"id": self.id, "kind": self.kind, "params": self.params, "state": self.state,
                "created": self.created, "started": self.started, "finished": self.finished,
                "wall_s": round((self.finished or time.time()) - self.started, 3) if self.started else None,
                "progress": dict(self.progress), "result": self.result, "error": self.error,
                "events": len(self.events) or self._n_events, "rerun_of": self.rerun_of,
                "resume_of": self.resume_of}


class JobContext:
    """What a running job sees: its cancel event, a progress reporter and a log."""

    def __init__(self, mgr: "JobManager", job: Job):
        self._mgr, self.job = mgr, job
        self.cancel = job.cancel
        self.stopping = job.stopping
        self._last = 0.0
        self._last_save = time.monotonic()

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
        if now - self._last_save >= SAVE_PROGRESS_EVERY_S:
            self._last_save = now
            self._mgr._save(j)

    def log(self, message: str) -> None:
        self._mgr._event(self.job, "log", message=message)


class JobManager:
    """Queue and run jobs on one worker thread; thread-safe.

    persist_dir: where each job's folder and ``job.json`` go (DATA_DIR/jobs); None keeps
    jobs in memory only (tests)."""

    def __init__(self, persist_dir: str | Path | None = None, max_pending: int = 16, keep_finished: int = 200):
        self._jobs: dict[str, Job] = {}
        self._order: deque[str] = deque()
        self._pending: deque[str] = deque()
        self._cv = threading.Condition()
        self._max_pending = max_pending
        self._keep = keep_finished
        self._stop = False
        self._seq = itertools.count(1)
        self._listeners: list[Callable[[Job, dict], None]] = []
        self._dir = Path(persist_dir) if persist_dir is not None else None
        self.loaded: list[Job] = []           # jobs found on disk at start
        if self._dir is not None:
            self._dir.mkdir(parents=True, exist_ok=True)
            self._load()
        self._worker = threading.Thread(target=self._loop, name="studio-jobs", daemon=True)
        self._worker.start()

    # ------------------------------------------------------------------ public
    def add_listener(self, fn: Callable[[Job, dict], None]) -> None:
        """fn(job, event) for every event of every job (called on the emitting thread)."""
        self._listeners.append(fn)

    def new_id(self) -> str:
        return uuid.uuid4().hex[:12]

    def submit(self, kind: str, params: dict, run: Callable[[JobContext], Any], *,
               request: dict | None = None, job_id: str | None = None, rerun_of: str | None = None,
               resume_of: str | None = None) -> Job:
        """Queue run(ctx) -> result as a job. Conflict (429) when too many are waiting.
        request: the params as the client sent them (kept for a re-run)."""
        with self._cv:
            if self._stop:
                raise Conflict("the studio is shutting down", 503)
            if len(self._pending) >= self._max_pending:
                raise Conflict(f"{len(self._pending)} jobs are already waiting; cancel some first", 429)
            jid = job_id or self.new_id()
            job = Job(id=jid, kind=kind, params=params, run=run, request=dict(request or {}), rerun_of=rerun_of,
                      resume_of=resume_of, dir=None if self._dir is None else self._dir / jid)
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
            raise NotFound(f"unknown job id {job_id[:64]!r}")
        return j

    def list(self) -> list[Job]:
        with self._cv:
            return [self._jobs[i] for i in self._order]

    def active(self) -> list[Job]:
        return [j for j in self.list() if j.state in ACTIVE]

    def running(self) -> Job | None:
        with self._cv:
            for i in self._order:
                if self._jobs[i].state == "running":
                    return self._jobs[i]
        return None

    def request_of(self, job_id: str) -> tuple[str, dict]:
        """(kind, params as asked) of a finished job, for a re-run. Conflict while it is active."""
        j = self.get(job_id)
        if j.state in ACTIVE:
            raise Conflict(f"job {j.id} is {j.state}; re-run it once it has ended")
        return j.kind, dict(j.request)

    def cancel(self, job_id: str) -> Job:
        """Cancel a queued job at once, or ask a running one to stop. Terminal jobs: no-op."""
        job = self.get(job_id)
        with self._cv:
            if job.state == "queued":
                self._pending.remove(job.id)
                job.state = "cancelled"
                job.finished = time.time()
                job.run = None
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

    def shutdown(self, timeout: float = 10.0) -> list[Job]:
        """Stop: queued jobs and the running one end as 'interrupted' (the running job's
        child gets a short grace to close its files, then is killed). Returns those jobs."""
        with self._cv:
            self._stop = True
            hit = []
            while self._pending:
                j = self._jobs[self._pending.popleft()]
                j.state, j.finished, j.run = "interrupted", time.time(), None
                j.error = f"the studio stopped before this job ran; {_again(j.id)}"
                hit.append(j)
            for j in self._jobs.values():
                if j.state == "running":
                    j.stopping.set()
                    j.cancel.set()
                    hit.append(j)
            self._cv.notify_all()
        for j in hit:
            if j.state == "interrupted":
                self._event(j, "state", state="interrupted", result=None, error=j.error)
        self._worker.join(timeout)
        return hit

    # ---------------------------------------------------------------- internal
    def _event(self, job: Job, etype: str, **data) -> None:
        ev = {"seq": next(self._seq), "t": round(time.time(), 3), "job": job.id, "type": etype, **data}
        with self._cv:
            job.events.append(ev)
            if len(job.events) > 5000:       # a long job keeps its first and latest events
                del job.events[100:1100]
            self._cv.notify_all()
        if etype == "state":
            self._save(job)
        for fn in list(self._listeners):
            try:
                fn(job, ev)
            except Exception:  # a broken listener must not break the job
                log.exception("job listener failed")

    def _save(self, job: Job) -> None:
        if job.dir is None:
            return
        rec = {**job.to_dict(), "request": job.request, "format": 1}
        try:
            job.dir.mkdir(parents=True, exist_ok=True)
            atomic_write_json(job.dir / JOB_FILE, rec)
        except (OSError, TypeError, ValueError) as e:   # a full disk must not kill the job
            log.warning("could not record job %s: %s", job.id, e)

    def _load(self) -> None:
        """Jobs recorded on disk; those that were queued or running become 'interrupted'."""
        found = []
        for f in self._dir.glob(f"*/{JOB_FILE}"):
            try:
                d = json.loads(f.read_text())
                job = Job(id=str(d["id"]), kind=str(d["kind"]), params=dict(d.get("params") or {}),
                          state=str(d["state"]), created=float(d.get("created") or 0.0),
                          started=d.get("started"), finished=d.get("finished"),
                          progress=dict(d.get("progress") or {}), result=d.get("result"), error=d.get("error"),
                          request=dict(d.get("request") or {}), rerun_of=d.get("rerun_of"),
                          resume_of=d.get("resume_of"), dir=f.parent,
                          _n_events=int(d.get("events") or 0))
            except (OSError, ValueError, KeyError, TypeError) as e:
                log.warning("unreadable job record %s: %s", f, e)
                continue
            if job.id != f.parent.name or job.state not in STATES:
                log.warning("job record %s does not match its folder; skipped", f)
                continue
            if job.state in ACTIVE:
                was = job.state
                job.state = "interrupted"
                job.finished = job.finished or time.time()
                job.error = (f"the studio stopped while this job was {was} (its partial episodes are recovered "
                             f"at start); {_again(job.id)}")
                self._save(job)
            # the final state as the one event of a job from an earlier run (the stream replays it)
            job.events.append({"seq": next(self._seq), "t": round(time.time(), 3), "job": job.id, "type": "state",
                               "state": job.state, "result": job.result, "error": job.error})
            found.append(job)
        found.sort(key=lambda j: j.created)
        for job in found[-self._keep:]:
            self._jobs[job.id] = job
            self._order.append(job.id)
        self.loaded = found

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
            if job.stopping.is_set():
                state = "interrupted"
                job.error = (job.error + "; " if job.error else "") + \
                    f"the studio stopped while this job ran; {_again(job.id)}"
            with self._cv:
                job.state = state
                job.finished = time.time()
                job.run = None
            self._event(job, "state", state=state, result=job.result, error=job.error)
