"""What each job kind does: validate its params now (4xx on bad input), run later.

`prepare(app, kind, params)` checks the params synchronously (so ``POST /api/jobs``
answers 400/409 at once) and returns ``(clean_params, run)``; ``run(ctx)`` executes on
the job worker thread (`studio.jobs`).

The work runs in a child process (`studio.job_process`, functions in `studio.job_work`)
and never touches the live Workcell: the sweep rebuilds the studio's current scene from a
snapshot taken at submit time, finetune and eval build their own seeded scenes as
`policy.finetune` / `policy.evaluate.run_eval` define them. Torch runs with
``threads`` intra-op threads (default 1) so the live sim keeps a core.
"""
from __future__ import annotations

import math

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


def _obj(spec) -> dict:
    return {"name": spec.name, "toml": spec.source, "path": spec.path, "split": spec.split}


def _in_process(target: str, payload: dict, after=None):
    from studio.job_process import run_in_process

    def run(ctx):
        res = run_in_process(ctx, target, payload)
        if after is not None and not ctx.cancel.is_set():
            after(res)
        return res

    return run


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
    payload = {"params": clean, "snapshot": snap, "out_dir": str(out)}
    return {**clean, "object": snap["object"]}, _in_process("studio.job_work:sweep", payload)


def _threads(p: _P) -> int:
    return p.int("threads", 1, 1, 64)


def _train(app, p: _P):
    obj = app.snapshot().get("object", "object")
    clean = {"datasets": p.names("datasets", [obj]), "steps": p.int("steps", 200, 1, 1_000_000),
             "batch": p.int("batch", 16, 1, 1024), "lr": p.float("lr", 3e-4, 1e-7, 1.0),
             "init": p.name("init", None, "checkpoint name"), "width": p.int("width", 32, 8, 128),
             "out": p.name("out", None, "checkpoint name"), "seed": p.int("seed", 0, 0, 2**31 - 1),
             "threads": _threads(p), "load_after": p.bool("load_after", False)}
    p.done()
    dirs = [str(app.store.dataset_dir(d)) for d in clean["datasets"]]
    init = str(app.store.checkpoint_path(clean["init"])) if clean["init"] else None
    clean["out"] = clean["out"] or f"{obj}-train"
    out = str(app.store.checkpoint_path(clean["out"], must_exist=False))
    payload = {"params": clean, "dirs": dirs, "init": init, "out": out, "image_size": app.cfg.image_size}
    after = (lambda res: app.submit("load_policy", checkpoint=clean["out"])) if clean["load_after"] else None
    return clean, _in_process("studio.job_work:train", payload, after)


def _finetune(app, p: _P):
    from policy.finetune import ROLLOUT_SEED_BASE, FinetuneConfig

    _FT = FinetuneConfig()
    snap = app.call("snapshot_scene")
    clean = {"init": p.name("init", _default_ckpt(app), "checkpoint name"),
             "out": p.name("out", f"{snap['object']}-ft", "checkpoint name"),
             "sim_minutes": p.float("sim_minutes", 4.0, 0.01, 60.0),
             "wiggle_fraction": p.float("wiggle_fraction", _FT.wiggle_fraction, 0.0, 0.9),
             "rollout_fraction": p.float("rollout_fraction", _FT.rollout_fraction, 0.0, 0.9),
             "rollout_rounds": p.int("rollout_rounds", _FT.rollout_rounds, 1, 10),
             "steps": p.int("steps", _FT.steps, 1, 200_000), "batch": p.int("batch", _FT.batch, 1, 1024),
             "lr": p.float("lr", _FT.lr, 1e-7, 1.0), "yaw_weight": p.float("yaw_weight", _FT.yaw_weight, 0.0, 100.0),
             "eval_trials": p.int("eval_trials", 10, 1, 200),
             "eval_seed": p.int("eval_seed", _FT.eval_seed, 0, ROLLOUT_SEED_BASE - 1), "skip_before": p.bool("skip_before", False),
             "threads": _threads(p), "load_after": p.bool("load_after", True)}
    p.done()
    try:    # the config's own cross-field rules (fractions, rounds vs steps, seed ranges)
        FinetuneConfig(**{k: clean[k] for k in ("sim_minutes", "wiggle_fraction", "rollout_fraction",
                                                "rollout_rounds", "steps", "eval_seed")}, seed=snap["seed"])
    except ValueError as e:
        raise BadRequest(f"finetune: {e}") from None
    if snap["goal"] is None:
        raise Conflict("register a goal first (POST /api/goal)")
    init = str(app.store.checkpoint_path(clean["init"]))
    out = str(app.store.checkpoint_path(clean["out"], must_exist=False))
    spec = app.store.resolve_object(snap["object"])
    payload = {"params": clean, "object": _obj(spec), "init": init, "out": out, "scene_seed": snap["seed"],
               "work_dir": None}

    def run(ctx):
        payload["work_dir"] = str(app.store.job_dir(ctx.job.id))
        res = _in_process("studio.job_work:finetune", payload)(ctx)
        res["studio_goal_error_mm"] = snap["goal"]["error_mm"]
        if clean["load_after"] and not ctx.cancel.is_set():
            app.submit("load_policy", checkpoint=clean["out"])
        return res

    return {**clean, "object": snap["object"]}, run


def _eval(app, p: _P):
    obj = app.snapshot().get("object")
    clean = {"controller": p.choice("controller", "c2f", ("c2f", "direct", "oracle")),
             "trials": p.int("trials", 10, 1, 500), "seed": p.int("seed", 0, 0, 2**31 - 1),
             "objects": p.names("objects", [obj]), "threads": _threads(p)}
    clean["checkpoint"] = (p.name("checkpoint", _default_ckpt(app), "checkpoint name")
                           if clean["controller"] != "oracle" else p.name("checkpoint", None))
    p.done()
    specs = [app.store.resolve_object(o) for o in clean["objects"]]
    ckpt = str(app.store.checkpoint_path(clean["checkpoint"])) if clean["controller"] != "oracle" else None
    payload = {"params": clean, "objects": [_obj(s) for s in specs], "checkpoint": ckpt}
    return clean, _in_process("studio.job_work:evaluate", payload)
