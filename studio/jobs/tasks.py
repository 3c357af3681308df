"""The tasks: the work of each job kind, as it runs inside a job process (`studio.jobs.child`).

Every function takes a plain payload dict (validated and resolved by `studio.jobs.specs`),
a ``progress(done, total, stage, **info)`` callback and a ``cancel`` event, and returns a
JSON-able result. Nothing here knows about the studio's live state: the sweep rebuilds the
studio's scene from the snapshot in the payload. Checkpoints are written to the staging
path in the payload (the job's folder); the manager side moves them under their name only
when the job succeeded (`studio.store.Store.promote_checkpoint`).

A payload with ``resume: true`` continues an earlier job of the same payload
(`studio.jobs.specs.resume_job`): the sweep collects only what its tagged episodes lack, the
training continues from the state saved next to the staged checkpoint.

Workers (``params.workers`` of an eval or a sweep, default 1): 1 is the in-process path;
N > 1 spreads the units over this process and N - 1 actors of a local Ray cluster
(`data.workers.map_units`), which inherit this process's low CPU priority. An eval's units
are its (object, trial)s, each worker loading the checkpoint itself (`PredictorSpec`); a
sweep's are N slices of its samples in the same scene, each with its own seed
(`sweep_units`). Sweep units report progress and see the cancel through small files in a
fresh folder of the job's own folder. With ``$STUDIO_RAY_ADDRESS`` set in the studio's
environment (`RAY_ADDRESS_ENV`), a job of N > 1 workers runs its units on N actors of that
cluster instead (its nodes must share the studio's data folder, and run at the priority
the cluster was started with).
"""
from __future__ import annotations

import os
import shutil
import tempfile
import threading
import time
from pathlib import Path

import numpy as np


def workcell_from_snapshot(snap: dict):
    """A new Workcell showing the snapshot's scene. Returns (wc, spec, goal)."""
    import mujoco

    from data.goal import GoalRecord
    from sim.objects import parse_object
    from sim.scene import WorkcellConfig
    from sim.workcell import Workcell

    spec = parse_object(snap["object_toml"], path=snap["object_path"] or "<snapshot>", split=snap["split"])
    wc = Workcell(spec, WorkcellConfig.from_dict(snap["workcell_cfg"]), seed=snap["seed"])
    m, d = wc.model, wc.data
    wc.set_socket_pose(np.asarray(snap["socket_pose"]))
    d.mocap_pos[:] = snap["mocap_pos"]
    d.mocap_quat[:] = snap["mocap_quat"]
    wc.n_distractors = snap["n_distractors"]
    for k in ("geom_rgba", "mat_rgba", "mat_texrepeat", "light_diffuse", "light_pos", "light_dir"):
        getattr(m, k)[:] = snap[k]
    mujoco.mj_forward(m, d)
    wc.teleport(np.asarray(snap["tcp_pose"]))
    goal = None if snap["goal"] is None else GoalRecord(**snap["goal"])
    return wc, spec, goal


def _spec(payload: dict):
    from sim.objects import parse_object

    o = payload["object"]
    return parse_object(o["toml"], path=o["path"] or "<studio>", split=o["split"])


def _threads(n: int) -> None:
    import torch

    torch.set_num_threads(n)


def tagged_samples(out_dir, object_name: str, tag: str) -> tuple[int, int]:
    """(samples, files) in the sweep episodes of `out_dir` whose tags hold `tag` (the
    episodes of one job and its resumes). Unreadable files count 0."""
    from data.episode import EpisodeReader

    n = files = 0
    for f in sorted(Path(out_dir).glob(f"{object_name}_sweep_s*.mcap")):
        try:
            with EpisodeReader(f) as r:
                if tag in r.meta.tags:
                    n += len(r)
                    files += 1
        except (OSError, ValueError):
            continue
    return n, files


RAY_ADDRESS_ENV = "STUDIO_RAY_ADDRESS"


def ray_address(workers: int) -> str | None:
    """The Ray cluster a job of `workers` joins: ``$STUDIO_RAY_ADDRESS`` when workers > 1,
    else None (one worker runs in the job's process; N > 1 start a local cluster)."""
    return (os.environ.get(RAY_ADDRESS_ENV) or None) if workers > 1 else None


SWEEP_POLL_S = 0.5      # how often sweep units write their count and look for the cancel


def sweep_unit_seed(seed: int, k: int) -> int:
    """The seed of unit k of a sweep on several workers: its own stream drawn from (seed, k),
    so the units sample different targets and name different episode files."""
    return int(np.random.SeedSequence([seed, k]).generate_state(1)[0] % 2**31)


def sweep_units(samples: int, seed: int, workers: int) -> list[tuple[int, int, int]]:
    """The units of a sweep of `samples` over `workers`: [(k, samples_k, seed_k)], the
    samples split as evenly as they go (never a unit of 0 samples)."""
    m = max(1, min(workers, samples))
    return [(k, samples // m + (k < samples % m), sweep_unit_seed(seed, k)) for k in range(m)]


class _FlagFile:
    """A cancel event for a sweep unit in another process: set once `path` exists (looked
    at every SWEEP_POLL_S at most; collect_sweep asks once per target)."""

    def __init__(self, path: Path):
        self.path, self._next, self._set = path, 0.0, False

    def is_set(self) -> bool:
        now = time.monotonic()
        if not self._set and now >= self._next:
            self._next = now + SWEEP_POLL_S
            self._set = self.path.exists()
        return self._set


def _sweep_unit_setup(snapshot: dict, cfg_kw: dict, out_dir: str, control_dir: str) -> dict:
    return {"snapshot": snapshot, "cfg_kw": cfg_kw, "out_dir": out_dir, "control": Path(control_dir)}


def _sweep_unit(state: dict, unit: tuple[int, int, int]) -> dict:
    """One sweep unit on a worker: a fresh workcell of the snapshot's scene, `samples_k`
    samples from seed_k; its count goes to ``control/unit-k.json`` as it grows."""
    from data.collect import CollectConfig, collect_sweep
    from sim.files import atomic_write_json

    k, n, seed = unit
    ctl = state["control"]
    count = ctl / f"unit-{k}.json"
    last = [0.0]

    def prog(done, total, info):
        if time.monotonic() - last[0] >= SWEEP_POLL_S:
            last[0] = time.monotonic()
            atomic_write_json(count, {"samples": int(done)})

    wc, spec, goal = workcell_from_snapshot(state["snapshot"])
    try:
        res = collect_sweep(wc, state["out_dir"], n, goal, seed=seed, cfg=CollectConfig(**state["cfg_kw"]),
                            cancel=_FlagFile(ctl / "cancel"), progress=prog)
    finally:
        wc.close()
    atomic_write_json(count, {"samples": int(res["samples"])})
    return res


def _unit_count(path: Path) -> int:
    import json

    try:
        return int(json.loads(path.read_text())["samples"])
    except (OSError, ValueError, KeyError, TypeError):
        return 0            # not written yet


def _sweep_on_workers(payload: dict, cfg_kw: dict, left: int, seed: int, before: int, total: int, workers: int,
                      progress, cancel) -> dict:
    """`left` samples of the sweep over `workers` units (map_units); the merged result."""
    from data.workers import map_units

    units = sweep_units(left, seed, workers)
    # the job's folder (a record from before it had one: the temp folder, fine for local workers)
    ctl = Path(tempfile.mkdtemp(prefix="sweep-units-", dir=payload.get("work_dir") or None))
    finished = threading.Event()

    def watch():
        # progress from the units' counts, and the cancel passed on to every unit
        while not finished.wait(SWEEP_POLL_S):
            if cancel.is_set():
                (ctl / "cancel").touch()
            n = sum(_unit_count(ctl / f"unit-{k}.json") for k, _, _ in units)
            progress(before + n, total, "sweep", workers=workers)

    watcher = threading.Thread(target=watch, name="sweep-units-watch", daemon=True)
    watcher.start()
    try:
        out = map_units(_sweep_unit_setup, (payload["snapshot"], cfg_kw, payload["out_dir"], str(ctl)), _sweep_unit,
                        units, workers=workers, address=ray_address(workers), cancel=cancel,
                        label=lambda u: f"sweep unit {u[0]} ({u[1]} samples, seed {u[2]})")
    finally:
        finished.set()
        watcher.join()
        shutil.rmtree(ctl, ignore_errors=True)
    got = [r for r in out if r is not None]
    res = {"kind": "sweep", **{key: sum(r[key] for r in got) for key in ("samples", "targets", "rejected_in_contact",
                                                                          "divergences")},
           "files": [f for r in got for f in r["files"]], "cancelled": bool(cancel.is_set()),
           "sim_time_s": round(sum(r["sim_time_s"] for r in got), 2), "workers": workers,
           "units": [{"seed": u[2], "samples_asked": u[1], "samples": None if r is None else r["samples"]}
                     for u, r in zip(units, out)]}
    return res


def sweep(payload: dict, progress, cancel) -> dict:
    from data.collect import CollectConfig, collect_sweep

    p = payload["params"]
    workers = int(p.get("workers", 1))     # a payload recorded before the param ran on one
    tag = payload.get("job_tag")
    total, seed, before, before_files = p["samples"], p["seed"], 0, 0
    if payload.get("resume") and tag:
        from data.episode import recover

        recover(payload["out_dir"])      # what a killed child left (a live writer's file is skipped)
        before, before_files = tagged_samples(payload["out_dir"], payload["snapshot"]["object"], tag)
        # new targets, not a replay of the ones already collected (the episodes name this seed)
        seed = (p["seed"] + before) % 2**31
    left = total - before
    if left <= 0:
        return {"kind": "sweep", "samples": before, "resumed_from": before, "files": [], "dataset": p["dataset"],
                "cancelled": False, "targets": 0}
    cfg_kw = {"hz": p["hz"], "shuffle_every": p["shuffle_every"], "tags": ["studio-sweep"] + ([tag] if tag else [])}
    if workers > 1:
        progress(before, total, "sweep", workers=workers)
        res = _sweep_on_workers(payload, cfg_kw, left, seed, before, total, workers, progress, cancel)
    else:
        wc, spec, goal = workcell_from_snapshot(payload["snapshot"])
        try:
            cfg = CollectConfig(**cfg_kw)
            progress(before, total, "sweep")
            res = collect_sweep(wc, payload["out_dir"], left, goal, seed=seed, cfg=cfg, cancel=cancel,
                                progress=lambda d, t, info: progress(before + d, total, "sweep", **info))
        finally:
            wc.close()
    res["files"] = [Path(f).name for f in res["files"]]
    res["dataset"] = p["dataset"]
    if payload.get("resume"):
        res.update(samples=before + res["samples"], resumed_from=before, files_before=before_files)
    return res


def train(payload: dict, progress, cancel) -> dict:
    from data.dataset import DeltaPoseDataset
    from policy.model import PolicyConfig
    from policy.train import TrainConfig, train as run_train

    p = payload["params"]
    ds = DeltaPoseDataset(payload["dirs"])
    if len(ds) == 0:
        raise ValueError(f"no samples in datasets {p['datasets']}")
    init = payload["init"]
    pcfg = None if init else PolicyConfig(width=p["width"], image_size=payload["image_size"])
    tcfg = TrainConfig(steps=p["steps"], batch=p["batch"], lr=p["lr"], seed=p["seed"], threads=p["threads"],
                       show_progress=False, resume=bool(payload.get("resume")),
                       ckpt_every=max(50, p["steps"] // 4),
                       val_every=max(p["steps"], 1), warmup=min(100, p["steps"] // 10))
    progress(0, p["steps"], "train")
    s = run_train(tcfg, pcfg, ds, payload["out"], init_ckpt=init, cancel=cancel,
                  progress=lambda step, tot, loss, val: progress(step, tot, "train", loss=round(float(loss), 5)))
    return {"checkpoint": p["out"], "samples": len(ds),
            **{k: v for k, v in s.items() if k in ("steps", "start_step", "steps_run", "wall_s", "final_loss",
                                                    "samples_per_s", "cancelled", "resumed", "val")}}


def finetune(payload: dict, progress, cancel) -> dict:
    from policy.finetune import FinetuneConfig, finetune as run_finetune

    p = payload["params"]
    _threads(p["threads"])
    # seed = the studio scene's seed: finetune() rebuilds and re-registers that same scene.
    kw = {"threads": p["threads"]} if "threads" in FinetuneConfig.__dataclass_fields__ else {}
    cfg = FinetuneConfig(sim_minutes=p["sim_minutes"], wiggle_fraction=p["wiggle_fraction"],
                         rollout_fraction=p.get("rollout_fraction", FinetuneConfig.rollout_fraction),
                         rollout_rounds=p.get("rollout_rounds", FinetuneConfig.rollout_rounds), steps=p["steps"],
                         batch=p["batch"], lr=p["lr"], eval_trials=p["eval_trials"], eval_seed=p["eval_seed"],
                         seed=payload["scene_seed"], skip_before=p["skip_before"],
                         yaw_weight=p.get("yaw_weight", FinetuneConfig.yaw_weight),
                         freeze_stages=p.get("freeze_stages", FinetuneConfig.freeze_stages),
                         # never in parallel here: a job runs in a daemonic process, which may
                         # not start one of its own, and the second core is the live scene's
                         parallel_collect=False, **kw)
    res = run_finetune(_spec(payload), payload["init"], payload["out"], payload["work_dir"], cfg, cancel=cancel,
                       progress=lambda stage, d, t, info: progress(d, t, stage, **info))
    res["checkpoint"] = p["out"]
    return res


def evaluate(payload: dict, progress, cancel) -> dict:
    p = payload["params"]
    workers = int(p.get("workers", 1))     # a job recorded before the param ran on one
    if workers > 1:
        from data.workers import prestart

        prestart(workers, ray_address(workers))     # a local cluster comes up while torch loads
    from sim.objects import parse_object
    from policy.evaluate import PredictorSpec, run_eval

    _threads(p["threads"])
    specs = [parse_object(o["toml"], path=o["path"] or "<studio>", split=o["split"]) for o in payload["objects"]]
    predictor = pspec = None
    if payload["checkpoint"] is not None and workers > 1:
        # every worker, this process included, loads the checkpoint itself; each trial reseeds
        # its sampler from (seed, object, trial), so the results equal the one-worker path's
        pspec = PredictorSpec(payload["checkpoint"])
    elif payload["checkpoint"] is not None:
        from policy.checkpoint import load_checkpoint
        from policy.rollout import PolicyPredictor

        pol, _ = load_checkpoint(payload["checkpoint"])
        predictor = PolicyPredictor(pol, seed=p["seed"])
    total = p["trials"] * len(specs)
    done = [0]
    progress(0, total, "eval")

    def on_trial(name, t, s):
        done[0] += 1
        progress(done[0], total, "eval", object=name, success=bool(s["success"]))

    rows, trials = run_eval(specs, p["trials"], controller=p["controller"], predictor=predictor, seed=p["seed"],
                            on_trial=on_trial, cancel=cancel, workers=workers, address=ray_address(workers),
                            predictor_spec=pspec)
    n = sum(r["trials"] for r in rows)
    succ = sum(r["successes"] for r in rows)
    return {"objects": rows, "trials": n, "successes": succ, "success_rate": round(succ / n, 4) if n else 0.0,
            "trial_summaries": [{k: t[k] for k in ("object", "seed", "success", "steps", "proximity_mm")}
                                for t in trials]}
