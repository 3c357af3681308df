"""What each job kind does: validate its params now (4xx on bad input), run later.

`prepare(app, kind, params)` checks the params synchronously (so ``POST /api/jobs``
answers 400/409 at once) and returns ``(clean_params, run)``; ``run(ctx)`` executes on
the job worker thread (`studio.jobs`).

Sim jobs (sweep, and the workcells inside finetune / eval) never touch the live
Workcell: the sweep rebuilds the studio's current scene from a snapshot taken at submit
time (`studio.app.workcell_from_snapshot`), finetune and eval build their own seeded
scenes as `policy.finetune` / `studio.cli_policy.run_eval` define them. Torch runs with
``threads`` intra-op threads (default 1) so the live sim keeps a core.
"""
from __future__ import annotations

import math
from pathlib import Path

from studio.errors import BadRequest, Conflict
from studio.validate import check_name

KINDS = ("sweep", "train", "finetune", "eval")


# ------------------------------------------------------------------ validation
class _P:
    """Strict reader of one params dict: unknown keys, wrong types, NaN, ranges → 400."""

    def __init__(self, kind: str, params):
        if params is None:
            params = {}
        if not isinstance(params, dict):
            raise BadRequest("params must be an object")
        self.kind, self.d, self.used = kind, params, set()

    def _get(self, k, default):
        self.used.add(k)
        return self.d.get(k, default)

    def int(self, k, default, lo, hi):
        v = self._get(k, default)
        if v is None and default is None:
            return None
        if isinstance(v, bool) or not isinstance(v, int) or not lo <= v <= hi:
            raise BadRequest(f"{self.kind}.{k} must be an integer in [{lo}, {hi}], got {v!r}")
        return v

    def float(self, k, default, lo, hi):
        v = self._get(k, default)
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or not lo <= v <= hi:
            raise BadRequest(f"{self.kind}.{k} must be a finite number in [{lo}, {hi}], got {v!r}")
        return float(v)

    def bool(self, k, default):
        v = self._get(k, default)
        if not isinstance(v, bool):
            raise BadRequest(f"{self.kind}.{k} must be true or false, got {v!r}")
        return v

    def choice(self, k, default, options):
        v = self._get(k, default)
        if v not in options:
            raise BadRequest(f"{self.kind}.{k} must be one of {list(options)}, got {v!r}")
        return v

    def name(self, k, default, what=None):
        v = self._get(k, default)
        if v is None and default is None:
            return None
        return check_name(v, f"{self.kind}.{k}" + (f" ({what})" if what else ""))

    def names(self, k, default):
        v = self._get(k, default)
        if isinstance(v, str):
            v = [v]
        if not isinstance(v, list) or not v or len(v) > 32:
            raise BadRequest(f"{self.kind}.{k} must be a non-empty list of names")
        return [check_name(x, f"{self.kind}.{k}[]") for x in v]

    def done(self):
        extra = set(self.d) - self.used
        if extra:
            raise BadRequest(f"unknown {self.kind} params {sorted(extra)}; allowed: {sorted(self.used)}")


def _default_ckpt(app) -> str:
    if app.policy.get("state") == "ready" and app.policy.get("name"):
        return app.policy["name"]
    return "generalist"


# ------------------------------------------------------------------- prepare
def prepare(app, kind: str, params) -> tuple[dict, callable]:
    if kind not in KINDS:
        raise BadRequest(f"kind must be one of {list(KINDS)}, got {kind!r}")
    return {"sweep": _sweep, "train": _train, "finetune": _finetune, "eval": _eval}[kind](app, _P(kind, params))


def _sweep(app, p: _P):
    snap = app.call("snapshot_scene")
    clean = {"samples": p.int("samples", 300, 1, 100_000), "seed": p.int("seed", snap["seed"], 0, 2**31 - 1),
             "dataset": p.name("dataset", snap["object"], "dataset name"),
             "hz": p.float("hz", 15.0, 1.0, 60.0), "shuffle_every": p.int("shuffle_every", 8, 1, 1000)}
    p.done()
    if snap["goal"] is None:
        raise Conflict("register a goal first (POST /api/goal): the sweep samples poses around it")
    out = app.store.dataset_dir(clean["dataset"], create=True)

    def run(ctx):
        from data.collect import CollectConfig, collect_sweep
        from studio.app import workcell_from_snapshot

        wc, spec, goal = workcell_from_snapshot(snap)
        try:
            cfg = CollectConfig(hz=clean["hz"], shuffle_every=clean["shuffle_every"], tags=["studio-sweep"])
            ctx.progress(0, clean["samples"], "sweep")
            res = collect_sweep(wc, out, clean["samples"], goal, seed=clean["seed"], cfg=cfg, cancel=ctx.cancel,
                                progress=lambda d, t, info: ctx.progress(d, t, "sweep", **info))
        finally:
            wc.close()
        res["files"] = [Path(f).name for f in res["files"]]
        res["dataset"] = clean["dataset"]
        return res

    return {**clean, "object": snap["object"]}, run


def _torch_threads(p: _P) -> int:
    return p.int("threads", 1, 1, 64)


def _train(app, p: _P):
    obj = app.snapshot().get("object", "object")
    clean = {"datasets": p.names("datasets", [obj]), "steps": p.int("steps", 200, 1, 1_000_000),
             "batch": p.int("batch", 16, 1, 1024), "lr": p.float("lr", 3e-4, 1e-7, 1.0),
             "init": p.name("init", None, "checkpoint name"), "width": p.int("width", 32, 8, 128),
             "out": p.name("out", None, "checkpoint name"), "seed": p.int("seed", 0, 0, 2**31 - 1),
             "threads": _torch_threads(p), "load_after": p.bool("load_after", False)}
    p.done()
    dirs = [app.store.dataset_dir(d) for d in clean["datasets"]]
    init = app.store.checkpoint_path(clean["init"]) if clean["init"] else None
    out_name = clean["out"] or f"{obj}-train"
    out = app.store.checkpoint_path(out_name, must_exist=False)
    clean["out"] = out_name

    def run(ctx):
        from data.dataset import DeltaPoseDataset
        from policy.model import PolicyConfig
        from policy.train import TrainConfig, train

        ds = DeltaPoseDataset(dirs)
        if len(ds) == 0:
            raise ValueError(f"no samples in datasets {clean['datasets']}")
        pcfg = None if init else PolicyConfig(width=clean["width"], image_size=app.cfg.image_size)
        tcfg = TrainConfig(steps=clean["steps"], batch=clean["batch"], lr=clean["lr"], seed=clean["seed"],
                           threads=clean["threads"], show_progress=False, resume=False,
                           ckpt_every=max(50, clean["steps"] // 4), val_every=max(clean["steps"], 1),
                           warmup=min(100, clean["steps"] // 10))
        ctx.progress(0, clean["steps"], "train")
        s = train(tcfg, pcfg, ds, out, init_ckpt=init, cancel=ctx.cancel,
                  progress=lambda step, tot, loss, val: ctx.progress(step, tot, "train", loss=round(float(loss), 5)))
        if clean["load_after"] and not ctx.cancel.is_set():
            app.submit("load_policy", checkpoint=out_name)
        return {"checkpoint": out_name, "samples": len(ds),
                **{k: v for k, v in s.items() if k in ("steps", "steps_run", "wall_s", "final_loss",
                                                        "samples_per_s", "cancelled", "val")}}

    return clean, run


def _finetune(app, p: _P):
    snap = app.call("snapshot_scene")
    clean = {"init": p.name("init", _default_ckpt(app), "checkpoint name"),
             "out": p.name("out", f"{snap['object']}-ft", "checkpoint name"),
             "sim_minutes": p.float("sim_minutes", 4.0, 0.01, 60.0),
             "wiggle_fraction": p.float("wiggle_fraction", 0.2, 0.0, 0.9),
             "steps": p.int("steps", 600, 1, 200_000), "batch": p.int("batch", 32, 1, 1024),
             "lr": p.float("lr", 1e-4, 1e-7, 1.0), "eval_trials": p.int("eval_trials", 10, 1, 200),
             "eval_seed": p.int("eval_seed", 100, 0, 2**31 - 1), "skip_before": p.bool("skip_before", False),
             "threads": _torch_threads(p), "load_after": p.bool("load_after", True)}
    p.done()
    if snap["goal"] is None:
        raise Conflict("register a goal first (POST /api/goal)")
    init = app.store.checkpoint_path(clean["init"])
    out = app.store.checkpoint_path(clean["out"], must_exist=False)
    spec = app.store.resolve_object(snap["object"])

    def run(ctx):
        import torch

        from policy.finetune import FinetuneConfig, finetune

        work = app.store.job_dir(ctx.job.id)
        # seed = the studio scene's seed: finetune() rebuilds and re-registers the same scene.
        cfg = FinetuneConfig(sim_minutes=clean["sim_minutes"], wiggle_fraction=clean["wiggle_fraction"],
                             steps=clean["steps"], batch=clean["batch"], lr=clean["lr"],
                             eval_trials=clean["eval_trials"], eval_seed=clean["eval_seed"],
                             seed=snap["seed"], skip_before=clean["skip_before"])
        prev = torch.get_num_threads()
        torch.set_num_threads(clean["threads"])
        try:
            res = finetune(spec, init, out, work, cfg, cancel=ctx.cancel,
                           progress=lambda stage, d, t, info: ctx.progress(d, t, stage, **info))
        finally:
            torch.set_num_threads(prev)
        res["studio_goal_error_mm"] = snap["goal"]["error_mm"]
        res["checkpoint"] = clean["out"]
        if clean["load_after"] and not ctx.cancel.is_set():
            app.submit("load_policy", checkpoint=clean["out"])
        return res

    return {**clean, "object": snap["object"]}, run


def _eval(app, p: _P):
    obj = app.snapshot().get("object")
    clean = {"controller": p.choice("controller", "c2f", ("c2f", "direct", "oracle")),
             "trials": p.int("trials", 10, 1, 500), "seed": p.int("seed", 0, 0, 2**31 - 1),
             "objects": p.names("objects", [obj]), "threads": _torch_threads(p)}
    clean["checkpoint"] = (p.name("checkpoint", _default_ckpt(app), "checkpoint name")
                           if clean["controller"] != "oracle" else p.name("checkpoint", None))
    p.done()
    specs = [app.store.resolve_object(o) for o in clean["objects"]]
    ckpt = app.store.checkpoint_path(clean["checkpoint"]) if clean["controller"] != "oracle" else None

    def run(ctx):
        import torch

        from studio.cli_policy import run_eval

        prev = torch.get_num_threads()
        torch.set_num_threads(clean["threads"])
        try:
            predictor = None
            if ckpt is not None:
                from policy.checkpoint import load_checkpoint
                from policy.rollout import PolicyPredictor

                pol, _ = load_checkpoint(ckpt)
                predictor = PolicyPredictor(pol, seed=clean["seed"])
            total = clean["trials"] * len(specs)
            done = [0]
            ctx.progress(0, total, "eval")

            def on_trial(name, t, s):
                done[0] += 1
                ctx.progress(done[0], total, "eval", object=name, success=bool(s["success"]))

            rows, trials = run_eval(specs, clean["trials"], controller=clean["controller"], predictor=predictor,
                                    seed=clean["seed"], on_trial=on_trial, cancel=ctx.cancel)
        finally:
            torch.set_num_threads(prev)
        n = sum(r["trials"] for r in rows)
        succ = sum(r["successes"] for r in rows)
        return {"objects": rows, "trials": n, "successes": succ,
                "success_rate": round(succ / n, 4) if n else 0.0,
                "trial_summaries": [{k: t[k] for k in ("object", "seed", "success", "steps", "proximity_mm")}
                                    for t in trials]}

    return clean, run
