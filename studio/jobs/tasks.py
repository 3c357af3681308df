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
"""
from __future__ import annotations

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


def sweep(payload: dict, progress, cancel) -> dict:
    from data.collect import CollectConfig, collect_sweep

    p = payload["params"]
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
    wc, spec, goal = workcell_from_snapshot(payload["snapshot"])
    try:
        cfg = CollectConfig(hz=p["hz"], shuffle_every=p["shuffle_every"],
                            tags=["studio-sweep"] + ([tag] if tag else []))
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
                         yaw_weight=p.get("yaw_weight", FinetuneConfig.yaw_weight), **kw)
    res = run_finetune(_spec(payload), payload["init"], payload["out"], payload["work_dir"], cfg, cancel=cancel,
                       progress=lambda stage, d, t, info: progress(d, t, stage, **info))
    res["checkpoint"] = p["out"]
    return res


def evaluate(payload: dict, progress, cancel) -> dict:
    from sim.objects import parse_object
    from policy.evaluate import run_eval

    p = payload["params"]
    _threads(p["threads"])
    specs = [parse_object(o["toml"], path=o["path"] or "<studio>", split=o["split"]) for o in payload["objects"]]
    predictor = None
    if payload["checkpoint"] is not None:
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
                            on_trial=on_trial, cancel=cancel)
    n = sum(r["trials"] for r in rows)
    succ = sum(r["successes"] for r in rows)
    return {"objects": rows, "trials": n, "successes": succ, "success_rate": round(succ / n, 4) if n else 0.0,
            "trial_summaries": [{k: t[k] for k in ("object", "seed", "success", "steps", "proximity_mm")}
                                for t in trials]}
