"""Job kinds, the one registry: kind -> typed params -> the task that runs it.

``JOB_KINDS[kind]`` is a `JobKind`: a pydantic model of its params (strict: unknown keys,
wrong types, NaN / inf, out-of-range numbers and malformed names are refused; defaults are
read from the config dataclass that owns them: `data.collect.CollectConfig`,
`policy.train.TrainConfig`, `policy.finetune.FinetuneConfig`, `policy.evaluate.EvalConfig`),
a ``prepare`` that resolves names against the studio now (so ``POST /api/jobs`` answers
400 / 404 / 409 at once) and the task function of `studio.jobs.tasks` that runs in the
job's child process. `submit_job(app, kind, params)` is the one entry point: the REST
API, the browser panels and the CLI all validate and queue jobs through it.

Outputs never overwrite a finished artefact unless asked: a checkpoint is written to the
job's folder and moved under its name only when the job succeeded; a default output name
is the first free one (``<object>-train``, ``<object>-train-2``, ...); an explicit name that
exists is refused (409) unless ``overwrite: true``.

Resume (`resume_job`, ``POST /api/jobs/{id}/resume``): a job of a kind in `RESUMABLE` that
ran records the payload it ran with (``payload.json`` in its folder, atomic), so an
interrupted or cancelled one can go on with exactly that payload, whatever the studio's
scene is now: a sweep counts the samples its episodes (tagged with the first job's id) hold
on disk, recovered partials included, and collects only the rest into the same dataset; a
training continues from the last state it saved in the first job's folder
(`policy.train`'s resume). Other kinds are re-run (``/rerun``).
"""
from __future__ import annotations

import json
from dataclasses import dataclass
from typing import Annotated, Any, Callable, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from data.collect import CollectConfig
from policy.evaluate import EvalConfig
from policy.finetune import MAX_ROUNDS, ROLLOUT_SEED_BASE, FinetuneConfig
from policy.resnet import ResNet18GN
from policy.rollout import CONTROLLERS
from policy.train import TrainConfig
from sim.files import atomic_write_json
from studio.errors import BadRequest, Conflict
import studio.jobs.tasks as tasks
from studio.validate import NAME_PATTERN, check_name

Name = Annotated[str, Field(pattern=rf"^{NAME_PATTERN}$", description=NAME_PATTERN)]
Seed = Annotated[int, Field(ge=0, le=2**31 - 1)]
# Torch threads of a job: 1 by default, so the live simulation keeps a core to itself.
Threads = Annotated[int, Field(ge=1, le=64, description="torch CPU threads (1 leaves the live sim a core)")]
# Worker processes of an eval / sweep job (data.workers): 1 runs in the job's own process
# (no Ray); N > 1 adds a local Ray cluster of N - 1 actors, each at the job's low CPU priority.
Workers = Annotated[int, Field(ge=1, le=8, description="worker processes (1: the job's own process, no Ray)")]


def _f(default, lo: float, hi: float, **kw):
    return Field(default, ge=lo, le=hi, allow_inf_nan=False, **kw)


class _Params(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True)


class SweepParams(_Params):
    samples: Annotated[int, Field(ge=1, le=100_000)] = 300
    seed: Seed | None = Field(None, description="default: the scene's seed")
    dataset: Name | None = Field(None, description="default: the object's name")
    hz: float = _f(CollectConfig.hz, 1.0, 60.0)
    shuffle_every: int = Field(CollectConfig.shuffle_every, ge=1, le=1000)
    workers: Workers = 1


# The studio's quick training (a click trains in about a minute on 2 cores): fewer steps,
# a smaller batch and a narrower network than `studio train` (TrainConfig / PolicyConfig).
QUICK_TRAIN_STEPS, QUICK_TRAIN_BATCH, QUICK_TRAIN_WIDTH = 200, 16, 32


class TrainParams(_Params):
    datasets: Annotated[list[Name], Field(min_length=1, max_length=32)] | Name | None = Field(
        None, description="default: [object]")
    steps: int = Field(QUICK_TRAIN_STEPS, ge=1, le=1_000_000)
    batch: int = Field(QUICK_TRAIN_BATCH, ge=1, le=1024)
    lr: float = _f(TrainConfig.lr, 1e-7, 1.0)
    init: Name | None = Field(None, description="checkpoint to fine-tune from")
    width: int = Field(QUICK_TRAIN_WIDTH, ge=8, le=128)
    out: Name | None = Field(None, description="default: the first free <object>-train[-N]")
    overwrite: bool = Field(False, description="replace an existing checkpoint named out")
    seed: Seed = TrainConfig.seed
    threads: Threads = 1
    load_after: bool = False


class FinetuneParams(_Params):
    init: Name | None = Field(None, description="default: the loaded policy, else generalist")
    out: Name | None = Field(None, description="default: the first free <object>-ft[-N]")
    overwrite: bool = Field(False, description="replace an existing checkpoint named out")
    sim_minutes: float = _f(FinetuneConfig.sim_minutes, 0.01, 60.0)
    wiggle_fraction: float = _f(FinetuneConfig.wiggle_fraction, 0.0, 0.9)
    rollout_fraction: float = _f(FinetuneConfig.rollout_fraction, 0.0, 0.9)
    rollout_rounds: int = Field(FinetuneConfig.rollout_rounds, ge=1, le=min(10, MAX_ROUNDS))
    steps: int = Field(FinetuneConfig.steps, ge=1, le=200_000)
    batch: int = Field(FinetuneConfig.batch, ge=1, le=1024)
    lr: float = _f(FinetuneConfig.lr, 1e-7, 1.0)
    yaw_weight: float = _f(FinetuneConfig.yaw_weight, 0.0, 100.0)
    freeze_stages: int = Field(FinetuneConfig.freeze_stages, ge=0, le=len(ResNet18GN.STAGES),
                               description="encoder stages kept as the init checkpoint has them")
    eval_trials: int = Field(FinetuneConfig.eval_trials, ge=1, le=200)
    eval_seed: int = Field(FinetuneConfig.eval_seed, ge=0, le=ROLLOUT_SEED_BASE - 1)
    skip_before: bool = FinetuneConfig.skip_before
    threads: Threads = 1
    load_after: bool = True

    @model_validator(mode="after")
    def _config_rules(self):
        # the config's own cross-field rules (fractions, rounds vs steps); its seed is the scene's
        FinetuneConfig(**self.config_fields())
        return self

    def config_fields(self) -> dict:
        return {k: getattr(self, k) for k in ("sim_minutes", "wiggle_fraction", "rollout_fraction", "rollout_rounds",
                                              "steps", "eval_seed", "freeze_stages")}


class EvalParams(_Params):
    controller: Literal[CONTROLLERS] = EvalConfig.controller
    trials: int = Field(EvalConfig.trials, ge=1, le=500)
    seed: Seed = EvalConfig.seed
    objects: Annotated[list[Name], Field(min_length=1, max_length=32)] | Name | None = Field(
        None, description="default: [object]")
    checkpoint: Name | None = Field(None, description="default: the loaded policy, else generalist; none for oracle")
    threads: Threads = 1
    workers: Workers = 1


@dataclass
class Prepared:
    """A validated, resolved job: `params` as shown (defaults filled in), `payload` for the
    task (names resolved to paths), and `finish(ctx, result)` run on the manager side after
    the task (move the checkpoint under its name, load it)."""

    params: dict
    payload: dict
    finish: Callable[[Any, dict, dict], dict] | None = None
    out_name: str | None = None


@dataclass(frozen=True)
class JobKind:
    kind: str
    params: type[_Params]
    prepare: Callable[[Any, Any], Prepared]
    task: Callable[..., dict]
    summary: str


# --------------------------------------------------------------------- prepare
def _default_ckpt(app) -> str:
    if app.policy.get("state") == "ready" and app.policy.get("name"):
        return app.policy["name"]
    return "generalist"


def _obj(spec) -> dict:
    return {"name": spec.name, "toml": spec.source, "path": spec.path, "split": spec.split}


def _names(v, default: str) -> list[str]:
    if v is None:
        return [check_name(default, "name")]
    return [v] if isinstance(v, str) else list(v)


def _out_name(app, kind: str, out: str | None, overwrite: bool, default_base: str) -> str:
    """The checkpoint name a job writes: `out` if free (or overwrite asked), else 409; the
    first free `<default_base>[-N]` when out is None."""
    reserved = {j.params.get("out") for j in app.jobs.active()}
    if out is None:
        return app.store.free_checkpoint_name(default_base, reserved)
    why = app.store.checkpoint_taken(out)
    if out == "generalist" or out in app.store.extra_checkpoints:
        raise Conflict(f"{kind}.out: {why}; choose another name")
    if out in reserved:
        raise Conflict(f"{kind}.out: a queued or running job already writes checkpoint {out!r}")
    if why and not overwrite:
        raise Conflict(f"{kind}.out: {why}; choose another name or pass overwrite: true")
    return out


def _checkpoint_finish(app, out: str, overwrite: bool, load_after: bool):
    """After a train / fine-tune task: a finished checkpoint goes under its name; a
    cancelled or interrupted one stays in the job's folder."""

    def finish(ctx, payload: dict, res: dict) -> dict:
        staged = payload["out"]
        if ctx.cancel.is_set() or res.get("cancelled"):
            res["checkpoint"] = None
            res["partial_checkpoint"] = staged
            return res
        app.store.promote_checkpoint(staged, out, overwrite=overwrite)
        res["checkpoint"] = out
        if load_after:
            app.submit("load_policy", checkpoint=out)
        return res

    return finish


def _check_workers(kind: str, workers: int) -> None:
    """A bad $STUDIO_RAY_ADDRESS is the studio's setting, not the request's: say which."""
    from data.workers import check_workers

    try:
        check_workers(workers, tasks.ray_address(workers))
    except ValueError as e:
        raise BadRequest(f"{kind}.workers: ${tasks.RAY_ADDRESS_ENV} of the studio: {e}") from None


def _prep_sweep(app, p: SweepParams) -> Prepared:
    _check_workers("sweep", p.workers)
    snap = app.call("snapshot_scene")
    clean = {"samples": p.samples, "seed": snap["seed"] if p.seed is None else p.seed,
             "dataset": p.dataset or check_name(snap["object"], "sweep.dataset"), "hz": p.hz,
             "shuffle_every": p.shuffle_every, "workers": p.workers}
    if snap["goal"] is None:
        raise Conflict("register a goal first (POST /api/goal): the sweep samples poses around it")
    out = app.store.dataset_dir(clean["dataset"], create=True)
    return Prepared({**clean, "object": snap["object"]}, {"params": clean, "snapshot": snap, "out_dir": str(out),
                                                          "work_dir": None})


def _prep_train(app, p: TrainParams) -> Prepared:
    obj = app.snapshot().get("object", "object")
    datasets = _names(p.datasets, obj)
    dirs = [str(app.store.dataset_dir(d)) for d in datasets]
    init = str(app.store.checkpoint_path(p.init)) if p.init else None
    out = _out_name(app, "train", p.out, p.overwrite, f"{obj}-train")
    clean = {**p.model_dump(), "datasets": datasets, "out": out}
    payload = {"params": clean, "dirs": dirs, "init": init, "out": None, "image_size": app.cfg.image_size}
    return Prepared(clean, payload, _checkpoint_finish(app, out, p.overwrite, p.load_after), out)


def _prep_finetune(app, p: FinetuneParams) -> Prepared:
    snap = app.call("snapshot_scene")
    try:    # the scene's seed joins the config's rules
        FinetuneConfig(**p.config_fields(), seed=snap["seed"])
    except ValueError as e:
        raise BadRequest(f"finetune: {e}") from None
    if snap["goal"] is None:
        raise Conflict("register a goal first (POST /api/goal)")
    clean = {**p.model_dump(), "init": p.init or _default_ckpt(app)}
    init = str(app.store.checkpoint_path(clean["init"]))
    clean["out"] = _out_name(app, "finetune", p.out, p.overwrite, f"{snap['object']}-ft")
    spec = app.store.resolve_object(snap["object"])
    payload = {"params": clean, "object": _obj(spec), "init": init, "out": None, "scene_seed": snap["seed"],
               "work_dir": None}
    ckpt_finish = _checkpoint_finish(app, clean["out"], p.overwrite, p.load_after)

    def finish(ctx, payload, res):
        res["studio_goal_error_mm"] = snap["goal"]["error_mm"]
        return ckpt_finish(ctx, payload, res)

    return Prepared({**clean, "object": snap["object"]}, payload, finish, clean["out"])


def _prep_eval(app, p: EvalParams) -> Prepared:
    _check_workers("eval", p.workers)
    obj = app.snapshot().get("object")
    objects = _names(p.objects, obj)
    checkpoint = p.checkpoint
    if p.controller != "oracle":
        checkpoint = checkpoint or _default_ckpt(app)
    clean = {"controller": p.controller, "trials": p.trials, "seed": p.seed, "objects": objects,
             "threads": p.threads, "checkpoint": checkpoint, "workers": p.workers}
    specs = [app.store.resolve_object(o) for o in objects]
    ckpt = str(app.store.checkpoint_path(checkpoint)) if p.controller != "oracle" else None
    return Prepared(clean, {"params": clean, "objects": [_obj(s) for s in specs], "checkpoint": ckpt})


JOB_KINDS: dict[str, JobKind] = {k.kind: k for k in (
    JobKind("sweep", SweepParams, _prep_sweep, tasks.sweep,
            "automated free-space sweep around the registered goal into a dataset (needs a goal)"),
    JobKind("train", TrainParams, _prep_train, tasks.train, "train a policy on datasets"),
    JobKind("finetune", FinetuneParams, _prep_finetune, tasks.finetune,
            "register, collect, evaluate, train, evaluate on this object (needs a goal)"),
    JobKind("eval", EvalParams, _prep_eval, tasks.evaluate, "evaluate a controller / checkpoint"),
)}
KINDS = tuple(JOB_KINDS)


# ----------------------------------------------------------------- validation
MAX_LISTED = 10


def _clip(x, n: int = 40) -> str:
    s = str(x)
    return s if len(s) <= n else s[:n] + "…"


def _describe(kind: str, e: ValidationError, model: type[_Params]) -> str:
    """One bounded message for a params ValidationError (never echoes all unknown keys)."""
    errs = e.errors(include_input=False, include_url=False)
    unknown = [err["loc"][0] for err in errs if err["type"] == "extra_forbidden" and err["loc"]]
    parts = []
    if unknown:
        shown = ", ".join(repr(_clip(k)) for k in unknown[:MAX_LISTED])
        more = f" and {len(unknown) - MAX_LISTED} more" if len(unknown) > MAX_LISTED else ""
        parts.append(f"unknown {kind} params {shown}{more}; allowed: {', '.join(model.model_fields)}")
    other = [err for err in errs if err["type"] != "extra_forbidden"]
    for err in other[:5]:
        loc = ".".join(_clip(x, 20) for x in err["loc"])
        msg = err["msg"].removeprefix("Value error, ")
        parts.append(f"{kind}.{loc}: {msg}" if loc else f"{kind}: {msg}")
    if len(other) > 5:
        parts.append(f"({len(other) - 5} more problems)")
    return "; ".join(parts)


def parse_params(kind: str, params) -> _Params:
    """The typed params of a job kind, or BadRequest (400) naming the problem."""
    spec = JOB_KINDS.get(kind) if isinstance(kind, str) else None
    if spec is None:
        raise BadRequest(f"kind must be one of {list(KINDS)}, got {_clip(kind)!r}")
    if params is None:
        params = {}
    if not isinstance(params, dict):
        raise BadRequest("params must be an object")
    try:
        return spec.params.model_validate(params)
    except ValidationError as e:
        raise BadRequest(_describe(kind, e, spec.params)) from None


RESUMABLE = ("sweep", "train")
PAYLOAD_FILE = "payload.json"
RESUMABLE_STATES = ("interrupted", "cancelled")


def _plain(x):
    """A payload as JSON-native values (the scene snapshot holds numpy arrays)."""
    if isinstance(x, np.ndarray):
        return x.tolist()
    if isinstance(x, np.generic):
        return x.item()
    if isinstance(x, dict):
        return {k: _plain(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_plain(v) for v in x]
    return x


def _runner(app, spec: JobKind, payload: dict, finish, *, fresh: bool):
    """run(ctx) for `JobManager.submit`: the task in a child process, then finish. A fresh
    job's outputs go to its own folder and its episodes carry its id as a tag; a resumable
    kind records the payload it runs with, so that it can be resumed."""

    def run(ctx):
        from studio.jobs.child import run_in_process

        pl = dict(payload)
        work = app.store.job_dir(ctx.job.id)
        if fresh:
            if "out" in pl:
                pl["out"] = str(work / "out.safetensors")
            if "work_dir" in pl:
                pl["work_dir"] = str(work)
            pl["job_tag"] = f"studio-job-{ctx.job.id}"
        if spec.kind in RESUMABLE:
            atomic_write_json(work / PAYLOAD_FILE, _plain(pl))
        res = run_in_process(ctx, spec.task, pl)
        return finish(ctx, pl, res) if finish is not None else res

    return run


def prepare(app, kind: str, params) -> tuple[dict, Callable]:
    """Validate and resolve; returns (clean params, run(ctx) for `JobManager.submit`)."""
    spec = JOB_KINDS.get(kind) if isinstance(kind, str) else None
    p = parse_params(kind, params)
    prep = spec.prepare(app, p)
    return prep.params, _runner(app, spec, prep.payload, prep.finish, fresh=True)  # params: JSON-native


def submit_job(app, kind: str, params, rerun_of: str | None = None):
    """Validate, resolve and queue a job (the REST API, the panels and the CLI use this).
    Returns the `Job`; 400 / 404 / 409 as `StudioError` before anything is queued."""
    clean, run = prepare(app, kind, params)
    return app.jobs.submit(kind, clean, run, request=dict(params or {}), rerun_of=rerun_of)


def resume_job(app, job_id: str):
    """Queue a job that continues an interrupted or cancelled one where it stopped (same
    payload: scene snapshot, dataset, staged checkpoint). 409 for a kind that cannot resume
    (re-run it), a job in another state, or one already resumed; a job that never ran is
    simply queued again."""
    job = app.jobs.get(job_id)
    if job.state not in RESUMABLE_STATES:
        hint = "; re-run it (POST /api/jobs/{}/rerun)".format(job.id) if job.state in ("failed", "succeeded") else ""
        raise Conflict(f"job {job.id} is {job.state}; only an interrupted or cancelled job can be resumed{hint}")
    if job.kind not in RESUMABLE:
        raise Conflict(f"a {job.kind} job cannot be resumed (only {', '.join(RESUMABLE)}); "
                       f"re-run it (POST /api/jobs/{job.id}/rerun)")
    for other in app.jobs.list():
        if other.resume_of == job.id and other.state not in ("failed", "cancelled", "interrupted"):
            raise Conflict(f"job {job.id} was already resumed as job {other.id} ({other.state}); "
                           f"resume that one if it stops")
    spec = JOB_KINDS[job.kind]
    rec = (job.dir or app.store.root / "jobs" / job.id) / PAYLOAD_FILE
    if not rec.is_file():       # queued when the studio stopped: nothing was done, run it afresh
        kind, request = app.jobs.request_of(job.id)
        clean, run = prepare(app, kind, request)
        return app.jobs.submit(kind, clean, run, request=request, resume_of=job.id)
    try:
        payload = json.loads(rec.read_text())
    except (OSError, ValueError) as e:
        raise Conflict(f"job {job.id}: its record {rec.name} is unreadable ({e}); re-run it") from None
    payload["resume"] = True
    params, finish = dict(job.params), None
    if job.kind == "sweep":
        app.store.dataset_dir(params["dataset"], create=True)
    else:   # train: the same staged checkpoint, its name checked again (it may be taken since)
        out, overwrite = params["out"], bool(params.get("overwrite"))
        if out in {j.params.get("out") for j in app.jobs.active()}:
            raise Conflict(f"train.out: a queued or running job already writes checkpoint {out!r}")
        why = app.store.checkpoint_taken(out)
        if why and not overwrite:
            raise Conflict(f"train.out: {why} (since job {job.id} stopped); re-run it with another out")
        finish = _checkpoint_finish(app, out, overwrite, bool(params.get("load_after")))
    run = _runner(app, spec, payload, finish, fresh=False)
    return app.jobs.submit(job.kind, params, run, request=dict(job.request), resume_of=job.id)


def rerun_job(app, job_id: str):
    """Queue a new job with the kind and params a finished (e.g. interrupted) job was asked
    with; the scene and names are resolved again now."""
    kind, request = app.jobs.request_of(job_id)
    return submit_job(app, kind, request, rerun_of=job_id)
