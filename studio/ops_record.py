"""Recording commands: a teleop episode recorded from the live stream into a dataset,
labelled against the registered goal (SPEC §4), and what the sim loop calls while one runs.

Each command is ``fn(app, **args)`` on the sim thread (`studio.app.StudioApp`).
"""
from __future__ import annotations

import logging
import time
from pathlib import Path

from studio.command import CommandSpec
from studio.errors import BadRequest, Conflict
from studio.validate import check_name

log = logging.getLogger(__name__)


def rec_start(app, dataset: str | None = None, tags: list | None = None) -> dict:
    """Start a wiggle episode recorded from the teleop stream (needs a goal)."""
    from data.collect import CollectConfig, Collector

    if app.recorder is not None:
        raise Conflict("already recording")
    if app.goal is None:
        raise Conflict("register a goal first: recordings are labelled against it")
    name = check_name(dataset or app.spec.name, "dataset")
    tags = list(tags or [])
    for t in tags:
        if not isinstance(t, str) or not t.strip() or len(t) > 64:
            raise BadRequest(f"tags must be non-empty strings (<= 64 chars), got {t!r}")
    out = app.store.dataset_dir(name, create=True)
    # One recording is one episode (its success label belongs to the whole attempt),
    # not 30-s files as for the sweeps.
    cfg = CollectConfig(tags=["teleop", *tags], episode_samples=10**7)
    app.recorder = Collector(app.wc, out, "wiggle", app.goal, seed=app.scene_seed, cfg=cfg)
    app.recorder.resync()
    app.rec = {"active": True, "dataset": name, "samples": 0, "started_wall": time.time(),
               "started_sim": float(app.wc.data.time), "rate_hz_sim": 0.0, "rate_hz_wall": 0.0,
               "files": []}
    return dict(app.rec)


def rec_stop(app) -> dict:
    if app.recorder is None:
        raise Conflict("not recording")
    return stop_recording(app)


def stop_recording(app) -> dict:
    """End the running recording (a scene change or an insertion ends one too)."""
    c = app.recorder
    c.close()
    app.recorder = None
    app.rec = dict(app.rec, active=False, files=[Path(f).name for f in c.files], samples=c.samples)
    return app.rec


def on_sample(app) -> None:
    """The recorder took a sample: the counters and the rates in the state."""
    r, c = app.rec, app.recorder
    r["samples"] = c.samples
    sim_el = float(app.wc.data.time) - r["started_sim"]
    wall_el = time.time() - r["started_wall"]
    r["rate_hz_sim"] = round(c.samples / sim_el, 2) if sim_el > 0 else 0.0
    r["rate_hz_wall"] = round(c.samples / wall_el, 2) if wall_el > 0 else 0.0


def on_write_error(app, e: OSError) -> None:
    """A recording that cannot write: stop it with the error in its state; the episode
    file stays ``.partial`` (`studio dataset recover` / the next start repair it)."""
    log.error("recording stopped: %s", e)
    c, app.recorder = app.recorder, None
    try:
        c.close()
    except OSError:
        pass
    app.rec = dict(app.rec, active=False, files=[Path(f).name for f in c.files], samples=c.samples,
                   error=f"recording stopped, the episode could not be written: {e}")


OPS = {
    "rec_start": CommandSpec(rec_start, what="start a recording"),
    "rec_stop": CommandSpec(rec_stop, live_ok=True),
}
