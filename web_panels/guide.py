"""The operator's path in one line: load → register goal → sweep / record → fine-tune → run.

`next_step(snap, app)` reads the published snapshot (and the data folder's names, which is
cheap) and says what to do next, or what is running and how to stop it."""
from __future__ import annotations

import time

_cache: dict = {"at": 0.0, "key": None, "val": None}


def _has_data(app, obj: str) -> bool:
    """Any episode file in a dataset named after the object (cached 2 s: the UI runs at 4 Hz)."""
    now = time.monotonic()
    if _cache["key"] == obj and now - _cache["at"] < 2.0:
        return _cache["val"]
    val = False
    try:
        if obj in app.store.dataset_names():
            val = any(app.store.dataset_dir(obj).glob("*.mcap"))
    except Exception:
        val = False
    _cache.update(at=now, key=obj, val=val)
    return val


def next_step(snap: dict, app) -> str:
    obj = snap["object"]
    run, rec = snap["run"], snap["recording"]
    if run.get("status") == "running":
        return "▶ an insertion is running — **Stop insertion** (Run) or STOP (Teleop) ends it"
    if rec.get("active"):
        return f"● recording into `{rec['dataset']}` — wiggle the plug near the hole, then **Stop recording**"
    active = [j for j in app.jobs.list() if j.state in ("queued", "running")]
    if active:
        j = active[0]
        return f"⏳ {j.kind} job {j.state} ({100 * j.progress.get('fraction', 0):.0f}%) — follow it in its tab"
    if snap["policy"].get("state") == "loading":
        return f"⏳ loading policy `{snap['policy'].get('name')}`…"
    if snap["goal"] is None:
        return (f"**Next:** register the goal of `{obj}` (Goal tab: *auto*, or mate the plug by hand "
                "and *current pose*)")
    if not _has_data(app, obj):
        return "**Next:** collect data around the goal — Sweep (automatic) or Record (teleop wiggle)"
    if not str(snap["policy"].get("name") or "").startswith(f"{obj}-ft"):
        return "**Next:** Fine-tune on this object (or Run → Insert with the loaded policy)"
    return "**Next:** Run → Insert with the fine-tuned policy"
