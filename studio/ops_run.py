"""Run commands: load a policy, start and stop an insertion (SPEC §6 controller) in the
live scene, save the last one to rerun; and the insertion's life on the sim thread (the
per-tick hook that paces it and keeps answering commands, one controller iteration per
loop turn).

Each command is ``fn(app, **args)`` on the sim thread (`studio.app.StudioApp`).
"""
from __future__ import annotations

import logging
import threading
import time
from pathlib import Path

from studio import rollout_live
from studio.command import CommandSpec, read_only
from studio.errors import BadRequest, Conflict
from studio.validate import finite

log = logging.getLogger(__name__)


class Abort(Exception):
    """Raised inside the rollout hook to stop an insertion."""


# ------------------------------------------------------------------ policy
def start_policy_load(app, name_or_path: str | None) -> None:
    """Load a checkpoint (a name in the store, a path, or None: the shipped generalist if
    present) on a background thread; it reports back through the `policy_ready` command."""
    from studio.store import GENERALIST

    if name_or_path is None:
        if not GENERALIST.is_file():
            return
        name, path = "generalist", GENERALIST
    elif Path(name_or_path).suffix in (".safetensors", ".json") or "/" in name_or_path:
        path = Path(name_or_path).resolve()
        name = Path(name_or_path).stem.replace(".", "-").lower()[:64] or "checkpoint"
        app.store.extra_checkpoints[name] = path
    else:
        name, path = name_or_path, app.store.checkpoint_path(name_or_path)
    app.policy = {"name": name, "state": "loading", "error": None}

    def load():
        try:
            from policy.checkpoint import load_checkpoint
            from policy.rollout import PolicyPredictor

            pol, meta = load_checkpoint(path)
            pred = PolicyPredictor(pol, seed=0)
            info = {"image_size": pol.cfg.image_size, "head": pol.cfg.head,
                    "n_samples": pol.cfg.n_samples, "created_utc": meta.get("created_utc")}
            app.submit("policy_ready", name=name, predictor=pred, info=info)
        except Exception as e:       # reported in the state; the studio runs without a policy
            app.submit("policy_ready", name=name, predictor=None, info={"error": f"{type(e).__name__}: {e}"})

    threading.Thread(target=load, name="studio-policy-load", daemon=True).start()


def policy_ready(app, name, predictor, info) -> dict:
    app.predictor = predictor
    if predictor is None:
        app.policy = {"name": name, "state": "error", "error": info.get("error")}
        return dict(app.policy)
    app.policy = {"name": name, "state": "ready", "error": None, **info, "camera": predictor.camera}
    if predictor.camera != app.wc.cfg.camera():
        # A policy only makes sense on the views it was trained on: rebuild the same
        # scene with its cameras (between insertions; during one, at the next scene).
        app.camera = dict(predictor.camera)
        if app.rollout is None:
            app.build(app.spec, app.scene_seed)
    return dict(app.policy)


def load_policy(app, checkpoint: str) -> dict:
    app.store.checkpoint_path(checkpoint)       # 4xx now if unknown
    start_policy_load(app, checkpoint)
    return dict(app.policy)


# ------------------------------------------------------------------ insertion
def insert(app, controller: str = "c2f", seed: int | None = None, random_start: bool = True,
           speed: float = 2.0, n_samples: int | None = None, max_iters: int = 40) -> dict:
    """Start an insertion attempt from the current scene (SPEC §6 controller).

    random_start: teleport to a start drawn from the evaluation region (SPEC §7);
    else start from the current pose. speed: pacing in x real time (0 = as fast as
    possible). The scene (socket) is not re-randomised, so the goal stays valid."""
    from policy.rollout import CONTROLLERS, RolloutConfig
    from studio.ops_record import stop_recording

    if app.rollout is not None:
        raise Conflict("An insertion is already running; wait for it to end or press Stop insertion.")
    if controller not in CONTROLLERS:
        raise BadRequest(f"controller must be one of {CONTROLLERS}, got {controller!r}")
    if controller != "oracle" and app.predictor is None:
        st = app.policy["state"]
        raise Conflict(f"no policy loaded (state: {st}); load a checkpoint or use controller 'oracle'")
    speed = finite(speed, "speed", 0.0, 50.0)
    if isinstance(max_iters, bool) or not isinstance(max_iters, int) or not 1 <= max_iters <= 200:
        raise BadRequest("max_iters must be an integer in [1, 200]")
    if n_samples is not None and (isinstance(n_samples, bool) or not isinstance(n_samples, int)
                                  or not 1 <= n_samples <= 64):
        raise BadRequest("n_samples must be an integer in [1, 64]")
    if seed is None:
        seed = int(time.time() * 1000) % 2**31
    if isinstance(seed, bool) or not isinstance(seed, int) or not 0 <= seed < 2**31:
        raise BadRequest("seed must be an integer in [0, 2^31)")
    if app.recorder is not None:
        stop_recording(app)
    pred = app.predictor if controller != "oracle" else None
    if pred is not None:
        pred.n_samples = n_samples
    start = None if random_start else app.wc.tcp_pose()
    app.rollout = rollout_live.LiveRollout(app.wc, pred, RolloutConfig(controller=controller, max_iters=max_iters),
                                           seed=seed, randomize=False, start=start, hook=lambda: rollout_hook(app))
    app.aborting = False
    app.mode = "rollout"
    app.target = None
    app.run = {"status": "running", "controller": controller, "seed": seed, "speed": speed,
               "started": time.time(), "ticks": [], "summary": None,
               "_t0_wall": time.perf_counter(), "_t0_sim": float(app.wc.data.time)}
    app.notify_all("on_run_start", app.run)
    return {"status": "running", "controller": controller, "seed": seed}


def run_stop(app) -> dict:
    if app.rollout is None:
        return {"status": app.run["status"]}
    app.abort_run()
    return {"status": "stopping"}


def rollout_hook(app) -> None:
    """Called by the rollout on every control tick: pace, publish, answer commands."""
    r = app.run
    if r["speed"] > 0:
        ahead = (float(app.wc.data.time) - r["_t0_sim"]) / r["speed"] - (time.perf_counter() - r["_t0_wall"])
        while ahead > 0.002 and not app.aborting:
            app.drain(min(ahead, 0.02))
            ahead = (float(app.wc.data.time) - r["_t0_sim"]) / r["speed"] - (time.perf_counter() - r["_t0_wall"])
    else:
        app.drain(0.0)
    app.publish()
    if app.aborting or app.stopping():
        raise Abort()


def rollout_step(app) -> None:
    """One controller iteration of the running insertion (the sim loop's turn while one
    runs); ends it on success, failure, a stop or an error."""
    from dataclasses import asdict

    ro = app.rollout
    status = None
    try:
        if app.aborting:               # stopped between two controller iterations
            raise Abort()
        tick = ro.iterate()
        td = asdict(tick)
        app.run["ticks"].append(td)
        app.notify_all("on_tick", td)
        if ro.done:
            status = "success" if ro.success else "failure"
    except Abort:
        status = "aborted"
    except Exception as e:
        log.exception("insertion failed")
        status = "error"
        app.run["error"] = f"{type(e).__name__}: {e}"
    if status is not None:
        app.run["status"] = status
        app.run["summary"] = ro.summary()
        app.run["finished"] = time.time()
        app.last_rollout, app.rollout = ro, None
        app.mode = "idle"
        app.wc.p_cmd = app.wc.tcp_pose()
        app.wc.divergences.clear()
        app.move_listeners()
        app.notify_all("on_run_end", app.run)
    app.publish(force=True)


OPS = {
    "insert": CommandSpec(insert, rec_ok=False, what="start an insertion"),
    "run_stop": CommandSpec(run_stop, stop=True),
    "save_to_rerun": read_only(rollout_live.save_run_rrd, what="save the insertion to rerun"),
    "policy_ready": read_only(policy_ready),
    "load_policy": read_only(load_policy),
}
