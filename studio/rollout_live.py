"""An insertion attempt that the studio can watch: `InsertionRollout` with a per-tick hook,
and the views it was driven by, so a finished run can be saved to rerun (`save_run_rrd`).

`policy.rollout.InsertionRollout.iterate()` blocks for the simulated motion of one
controller waypoint; it calls ``_track(StepInfo)`` on every control tick. The studio's
hook runs there (on the sim thread): it paces the motion to real time, publishes frames to
the browser, answers read-only commands, and raises to abort on Stop.
"""
from __future__ import annotations

import re
import time
from typing import Callable

import numpy as np

from policy.eval_recording import CapturingPredictor
from policy.rollout import InsertionRollout
from studio.errors import Conflict, NotFound
from studio.validate import check_name

ROLLOUTS_DIR = "rollouts"       # under DATA_DIR: the studio's saved .rrd recordings


class LiveRollout(InsertionRollout):
    """An insertion that also keeps, per finished controller iteration, the pair of wrist
    views (img_a, img_b), (H, W, 3) uint8 RGB, the controller decided from: the policy's
    own inputs, or for the oracle (which sees no image) a render at the same moment. It
    keeps the object, the true goal and the socket pose (x, y, z_top, yaw; m / rad world)
    as they were at each iteration, so the run can be saved after the scene changed."""

    def __init__(self, *args, hook: Callable[[], None], **kw):
        self._hook = hook
        super().__init__(*args, **kw)
        if self.predictor is not None:
            self.predictor = CapturingPredictor(self.predictor)
        self.views: list[tuple[np.ndarray, np.ndarray]] = []
        self.object_name = self.wc.spec.name
        self.symmetry = int(self.wc.symmetry)
        self._scene()

    def _scene(self) -> None:
        self.goal = np.array(self.wc.goal_true(), dtype=np.float64)
        self.socket = np.array(self.wc.socket_pose, dtype=np.float64)

    def _track(self, info) -> bool:
        super()._track(info)
        self._hook()
        return False

    def iterate(self):
        seen = self.wc.render() if self.predictor is None else None
        tick = super().iterate()      # an abort raises before the tick exists: views stay aligned
        self.views.append(seen if self.predictor is None else self.predictor.last)
        self._scene()
        return tick


def save_run_rrd(app, name: str | None = None) -> dict:
    """Save the studio's last insertion to ``DATA_DIR/rollouts/<name>.rrd`` with the entities
    of `studio eval --rrd` (data.rerun_export.log_trial: both views, TCP / goal / socket
    transforms, predicted vs true Δp, phase, diffusion samples, summary). Runs on the sim
    thread (the command `save_to_rerun`). name: [a-z0-9][a-z0-9_-]*, default
    ``<object>-seed<seed>-<start time>``; an existing file is refused (409), never overwritten.
    """
    from policy.eval_recording import save_rollout_rrd

    if app.rollout is not None:
        raise Conflict("An insertion is running; save it to rerun once it has ended (or press Stop insertion).")
    ro, run = getattr(app, "last_rollout", None), app.run
    if ro is None or not run.get("ticks"):
        raise Conflict("No finished insertion to save yet: press Insert (Run) or POST /api/run/insert first.")
    if name is None:
        stamp = time.strftime("%Y%m%d-%H%M%S", time.localtime(run.get("started", time.time())))
        obj = re.sub(r"[^a-z0-9_-]+", "-", ro.object_name.lower()).strip("-_")[:32] or "run"
        name = f"{obj}-seed{run['seed']}-{stamp}"
    name = check_name(name, "name")
    out = app.store.root / ROLLOUTS_DIR / f"{name}.rrd"
    if out.exists():
        raise Conflict(f"{out.name} exists already (in {out.parent}); give another name.")
    ticks = run["ticks"]
    views = ro.views if len(ro.views) == len(ticks) else None
    summary = {k: v for k, v in (run.get("summary") or {}).items() if k not in ("delta_p_pred", "delta_p_true")}
    summary.update(status=run["status"], controller=run["controller"])
    entity = save_rollout_rrd(out, ticks, views, goal=ro.goal, symmetry=ro.symmetry, object_name=ro.object_name,
                              socket=ro.socket, success=run["status"] == "success", summary=summary)
    return {"name": name, "rrd": str(out), "bytes": out.stat().st_size, "entity": entity,
            "iterations": len(ticks), "status": run["status"], "images": views is not None}


def rrd_path(app, name: str):
    """The saved recording ``DATA_DIR/rollouts/<name>.rrd`` (404 when there is none)."""
    p = app.store.root / ROLLOUTS_DIR / f"{check_name(name, 'name')}.rrd"
    if not p.is_file():
        raise NotFound(f"no saved rollout {name!r} (POST /api/run/rrd saves the last insertion)")
    return p
