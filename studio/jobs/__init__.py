"""The job system: long work (sweep, train, fine-tune, eval) off the sim thread.

- `manager`: `JobManager` — ids, states, progress, cancel, events, one worker thread, and
  a ``job.json`` per job on disk (a job outlives the server; after a stop it reads
  ``interrupted`` and can be re-run, or resumed where its work is kept in pieces).
- `specs`: the one registry of job kinds, ``JOB_KINDS`` (kind -> typed params whose
  defaults come from the owning config dataclasses -> the task), and `submit_job`, the
  entry point of the API, the panels and the CLI.
- `tasks`: what each kind does, inside the job's child process.
- `child`: the child process (spawned, nice, dies with its parent, killed when it ignores
  a cancel or the server stops).
"""
from __future__ import annotations

from studio.jobs.manager import ACTIVE, STATES, TERMINAL, Job, JobContext, JobManager

_SPECS = ("JOB_KINDS", "KINDS", "JobKind", "parse_params", "prepare", "rerun_job", "resume_job", "submit_job")


def __getattr__(name):
    # The registry imports the config dataclasses (torch among them); a job's child process
    # unpickling a task of `studio.jobs.tasks` should not pay for that, so it loads on use.
    if name in _SPECS:
        from studio.jobs import specs

        return getattr(specs, name)
    raise AttributeError(f"module 'studio.jobs' has no attribute {name!r}")

__all__ = ["ACTIVE", "JOB_KINDS", "KINDS", "STATES", "TERMINAL", "Job", "JobContext", "JobKind", "JobManager",
           "parse_params", "prepare", "rerun_job", "resume_job", "submit_job"]
