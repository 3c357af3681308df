"""The studio's REST-style HTTP API (FastAPI; the schema is served at ``/openapi.json``).

A third front end of the same commands as the browser panels and the CLI: every handler
validates its input (pydantic: wrong types, NaN/inf, out-of-range numbers, unknown fields
→ 422; malformed names and path-like objects → 400; unknown things → 404; "not now"
→ 409) and then puts one command on the sim thread's queue (`StudioApp.call`) or asks
the job manager. Nothing here touches the simulation.

Units: metres and radians (poses are ``(x, y, z, psi)`` of the TCP in the world frame, z
up); Δp in the current TCP yaw frame; ``*_mm_deg`` fields repeat them in mm / degrees.

Auth: when the server is bound to a non-loopback address a token is required on every
request, as ``Authorization: Bearer TOKEN`` or ``?token=TOKEN``.
"""
from __future__ import annotations

import asyncio
import hmac
import json
import math
from typing import Annotated, Any, Literal

from fastapi import FastAPI, Path as PathParam, Query, Request
from fastapi.concurrency import run_in_threadpool
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse, Response, StreamingResponse
from pydantic import BaseModel, ConfigDict, Field

from studio.app import DEFAULT_LIMITS, MAX_TELEOP_SPEED, StudioApp
from studio.errors import StudioError

Finite = Annotated[float, Field(allow_inf_nan=False)]
Name = Annotated[str, Field(pattern=r"^[a-z0-9][a-z0-9_-]{0,63}$", description="[a-z0-9][a-z0-9_-]{0,63}")]
EpisodeId = Annotated[str, PathParam(pattern=r"^[0-9a-fA-F-]{1,64}$")]
DatasetName = Annotated[str, PathParam(pattern=r"^[a-z0-9][a-z0-9_-]{0,63}$")]
Seed = Annotated[int, Field(ge=0, le=2**31 - 1)]
Tag = Annotated[str, Field(min_length=1, max_length=64, pattern=r"\S")]


class _Req(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True)


class SceneReq(_Req):
    object: Annotated[str | None, Field(max_length=200, description="object name (GET /api/objects)")] = None
    seed: Seed | None = Field(None, description="scene seed; omitted with no object: the next seed")
    distractors: Annotated[int | None, Field(ge=0, le=8)] = None


class DistractorsReq(_Req):
    n: Annotated[int, Field(ge=0, le=8)]


class ObjectReq(_Req):
    toml: Annotated[str, Field(min_length=1, max_length=200_000, description="object file text (SPEC §3)")]


class GoalReq(_Req):
    mode: Literal["current", "auto"] = "current"
    seed: Seed | None = None


_L = DEFAULT_LIMITS


class TargetReq(_Req):
    """A TCP target in the world frame; it is also clamped to the configured limits."""

    x: Annotated[float, Field(ge=_L["x"][0], le=_L["x"][1], allow_inf_nan=False, description="m")]
    y: Annotated[float, Field(ge=_L["y"][0], le=_L["y"][1], allow_inf_nan=False, description="m")]
    z: Annotated[float, Field(ge=_L["z"][0], le=_L["z"][1], allow_inf_nan=False, description="m")]
    yaw: Annotated[float, Field(ge=-math.pi, le=math.pi, allow_inf_nan=False, description="rad")] = 0.0
    speed: Annotated[float | None, Field(gt=0.0, le=MAX_TELEOP_SPEED, allow_inf_nan=False, description="m/s")] = None


class TeleopSettingsReq(_Req):
    speed: Annotated[float | None, Field(gt=0.0, le=MAX_TELEOP_SPEED, allow_inf_nan=False)] = None
    limits: dict[Literal["x", "y", "z", "yaw"], Annotated[list[Finite], Field(min_length=2, max_length=2)]] | None = None


class RecordReq(_Req):
    dataset: Name | None = None
    tags: Annotated[list[Tag], Field(max_length=16)] = []


class JobReq(_Req):
    kind: Literal["sweep", "train", "finetune", "eval"]
    params: dict[str, Any] = Field(default_factory=dict, description="per kind; see docs/STUDIO.md")


class InsertReq(_Req):
    controller: Literal["c2f", "direct", "oracle"] = "c2f"
    seed: Seed | None = None
    random_start: bool = True
    speed: Annotated[float, Field(ge=0.0, le=50.0, allow_inf_nan=False, description="x real time; 0 = max")] = 2.0
    n_samples: Annotated[int | None, Field(ge=1, le=64)] = None
    max_iters: Annotated[int, Field(ge=1, le=200)] = 40


class PolicyReq(_Req):
    checkpoint: Name


class TagReq(_Req):
    add: Annotated[list[Tag], Field(max_length=16)] = []
    remove: Annotated[list[Tag], Field(max_length=16)] = []


class DeleteReq(_Req):
    episodes: Annotated[list[Annotated[str, Field(pattern=r"^[0-9a-fA-F-]{1,64}$")]], Field(min_length=1, max_length=1000)]


class RelabelReq(_Req):
    episodes: Annotated[list[Annotated[str, Field(pattern=r"^[0-9a-fA-F-]{1,64}$")]] | None,
                        Field(max_length=1000, description="null: every episode of the current object")] = None
    clear: bool = False


def _jsonable(x):
    """numpy / tuples → plain JSON types; non-finite floats → null (JSON has no NaN)."""
    import numpy as np

    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items() if not str(k).startswith("_")}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return _jsonable(x.tolist())
    if isinstance(x, (np.floating, float)):
        v = float(x)
        return v if math.isfinite(v) else None
    if isinstance(x, (np.integer,)):
        return int(x)
    if isinstance(x, (np.bool_,)):
        return bool(x)
    return x


def create_api(app: StudioApp, token: str | None = None) -> FastAPI:
    api = FastAPI(title="EasyInsert Studio API", version="1.0",
                  description="REST-style automation of the studio: the same commands as the browser "
                              "panels. Poses: (x, y, z, psi) of the TCP, world frame, m / rad.")

    @api.middleware("http")
    async def auth(request: Request, call_next):
        if token is not None:
            h = request.headers.get("authorization", "")
            given = h[7:] if h.lower().startswith("bearer ") else request.query_params.get("token", "")
            if not hmac.compare_digest(given.encode(), token.encode()):
                return JSONResponse({"detail": "token required: Authorization: Bearer TOKEN (printed at start)"},
                                    status_code=401)
        return await call_next(request)

    @api.exception_handler(RequestValidationError)
    async def validation_error(request: Request, e: RequestValidationError):
        # The default handler echoes the input, which fails to encode for NaN / inf.
        detail = [{"loc": list(err.get("loc", ())), "msg": err.get("msg", ""), "type": err.get("type", "")}
                  for err in e.errors()]
        return JSONResponse({"detail": _jsonable(detail)}, status_code=422)

    @api.exception_handler(StudioError)
    async def studio_error(request: Request, e: StudioError):
        return JSONResponse({"detail": e.message}, status_code=e.status)

    def call(op: str, **kw):
        return _jsonable(app.call(op, "api", **kw))

    # ------------------------------------------------------------ basics
    @api.get("/api/health", tags=["basics"])
    def health() -> dict:
        """Liveness and a short status: object, simulated time, rates, job counts."""
        s = app.snapshot()
        st = s.get("stats", {})
        up = max(1e-9, __import__("time").time() - st.get("started", 0))
        return _jsonable({"ok": True, "object": s.get("object"), "t_sim": s.get("t_sim"), "mode": s.get("mode"),
                          "policy": s.get("policy"), "uptime_s": round(up, 1),
                          "scene_pubs_per_s": round(st.get("scene_pubs", 0) / up, 2),
                          "camera_pubs_per_s": round(st.get("camera_pubs", 0) / up, 2),
                          "jobs": {k: sum(j.state == k for j in app.jobs.list())
                                   for k in ("queued", "running", "succeeded", "failed", "cancelled")}})

    @api.get("/api/state", tags=["basics"])
    def state() -> dict:
        """Everything the panels show: TCP pose, target, goal, recording, run, driver."""
        return _jsonable(app.snapshot())

    @api.get("/api/objects", tags=["scene"])
    def objects() -> list[dict]:
        """The object library plus user objects (DATA_DIR/objects, command line)."""
        return app.store.objects()

    @api.post("/api/objects", tags=["scene"], status_code=201)
    def add_object(req: ObjectReq) -> dict:
        """Add an object file (TOML text, SPEC §3); errors name the bad field (422)."""
        spec = app.store.save_object(req.toml)
        return {"name": spec.name, **spec.summary()}

    @api.get("/api/scene", tags=["scene"])
    def get_scene() -> dict:
        s = app.snapshot()
        return _jsonable({k: s.get(k) for k in ("object", "seed", "symmetry", "socket_pose", "n_distractors", "goal")})

    @api.post("/api/scene", tags=["scene"])
    def post_scene(req: SceneReq) -> dict:
        """Switch object and/or seed: a freshly randomised scene (the goal is kept only if
        the socket did not move)."""
        return call("scene", **req.model_dump(exclude_none=True))

    @api.post("/api/scene/reset", tags=["scene"])
    def reset() -> dict:
        """Arm back above the hole, at rest."""
        return call("reset")

    @api.post("/api/scene/distractors", tags=["scene"])
    def distractors(req: DistractorsReq) -> dict:
        return call("distractors", n=req.n)

    # -------------------------------------------------------------- goal
    @api.get("/api/goal", tags=["goal"])
    def get_goal() -> dict:
        """The registered goal of the current scene (null if none) and its ground-truth error."""
        return _jsonable({"goal": app.snapshot().get("goal")})

    @api.post("/api/goal", tags=["goal"])
    def post_goal(req: GoalReq) -> dict:
        """Register p_goal: 'current' = the TCP pose now, 'auto' = scripted guided insertion.
        Returns the GoalRecord with error_mm / error_deg against the simulator's truth."""
        return call("goal", mode=req.mode, seed=req.seed)

    # ------------------------------------------------------------ teleop
    @api.post("/api/teleop/target", tags=["teleop"])
    def teleop_target(req: TargetReq) -> dict:
        """Drive the TCP towards (x, y, z, yaw) at bounded speed through IK."""
        return call("teleop_target", pose=[req.x, req.y, req.z, req.yaw], speed=req.speed)

    @api.post("/api/teleop/stop", tags=["teleop"])
    def teleop_stop() -> dict:
        """Stop: hold the current pose (also stops a running insertion)."""
        return call("teleop_stop")

    @api.post("/api/teleop/settings", tags=["teleop"])
    def teleop_settings(req: TeleopSettingsReq) -> dict:
        """Teleop speed (m/s) and workspace limits {x|y|z|yaw: [lo, hi]} (m / rad)."""
        return call("teleop_settings", speed=req.speed, limits=req.limits)

    # --------------------------------------------------------- recording
    @api.get("/api/recording", tags=["recording"])
    def recording() -> dict:
        return _jsonable(app.snapshot().get("recording", {}))

    @api.post("/api/recording/start", tags=["recording"])
    def rec_start(req: RecordReq) -> dict:
        """Record a wiggle episode from the teleop stream at 15 Hz of simulated time."""
        return call("rec_start", dataset=req.dataset, tags=req.tags)

    @api.post("/api/recording/stop", tags=["recording"])
    def rec_stop() -> dict:
        return call("rec_stop")

    # -------------------------------------------------------------- jobs
    @api.post("/api/jobs", tags=["jobs"], status_code=201)
    def post_job(req: JobReq) -> dict:
        """Start a job. params per kind (all optional): sweep {samples, seed, dataset, hz,
        shuffle_every}; train {datasets, steps, batch, lr, init, width, out, seed, threads,
        load_after}; finetune {init, out, sim_minutes, wiggle_fraction, rollout_fraction, rollout_rounds, steps, batch, lr, yaw_weight,
        eval_trials, eval_seed, skip_before, threads, load_after}; eval {controller,
        trials, seed, objects, checkpoint, threads}."""
        from studio.job_runners import prepare

        clean, run = prepare(app, req.kind, req.params)
        job = app.jobs.submit(req.kind, _jsonable(clean), run)
        return {"id": job.id, "state": job.state, "kind": job.kind, "params": job.params}

    @api.get("/api/jobs", tags=["jobs"])
    def list_jobs() -> list[dict]:
        return [_jsonable({k: v for k, v in j.to_dict().items() if k != "result"}) for j in app.jobs.list()]

    @api.get("/api/jobs/{job_id}", tags=["jobs"])
    def get_job(job_id: Annotated[str, PathParam(max_length=64)]) -> dict:
        """state: queued | running | succeeded | failed | cancelled; progress; result."""
        return _jsonable(app.jobs.get(job_id).to_dict())

    @api.post("/api/jobs/{job_id}/cancel", tags=["jobs"])
    def cancel_job(job_id: Annotated[str, PathParam(max_length=64)]) -> dict:
        return _jsonable(app.jobs.cancel(job_id).to_dict())

    @api.get("/api/jobs/{job_id}/events", tags=["jobs"],
             responses={200: {"content": {"text/event-stream": {}}, "description": "server-sent events"}})
    async def job_events(job_id: Annotated[str, PathParam(max_length=64)],
                         after: Annotated[int, Query(ge=0, le=2**62)] = 0):
        """Server-sent events of one job (state / progress / log), ending after its final
        state. `after` (or Last-Event-ID) resumes after that event id."""
        app.jobs.get(job_id)          # 404 before the stream starts

        async def gen():
            last = after
            idle = 0.0
            while True:
                evs, done = await run_in_threadpool(app.jobs.events_since, job_id, last, 1.0)
                for e in evs:
                    last = e["seq"]
                    yield f"id: {e['seq']}\nevent: {e['type']}\ndata: {json.dumps(_jsonable(e))}\n\n"
                if done and not evs:
                    return
                if not evs:
                    idle += 1.0
                    if idle >= 15:
                        idle = 0.0
                        yield ": keep-alive\n\n"
                await asyncio.sleep(0)

        return StreamingResponse(gen(), media_type="text/event-stream",
                                 headers={"Cache-Control": "no-cache", "X-Accel-Buffering": "no"})

    # ------------------------------------------------------- run / policy
    @api.get("/api/telemetry", tags=["run"])
    def telemetry() -> dict:
        """Latest controller tick (predicted and true Δp, phase, sample spread) and the live
        true Δp of the TCP against the ground-truth goal and the registered goal."""
        from sim.pose import to_mm_deg

        s = app.snapshot()
        tel = s.get("telemetry", {})
        last = tel.get("last_tick")
        out = {"run": s.get("run"), "phase": None, "delta_p_pred": None, "delta_p_true": None, "spread": None,
               "iteration": None, "live": tel.get("live")}
        if last:
            out.update(phase=last["phase"], delta_p_pred=last["delta_p_pred"], delta_p_true=last["delta_p_true"],
                       spread=last["spread"], iteration=last["iteration"], samples=last["samples"],
                       delta_p_pred_mm_deg=to_mm_deg(last["delta_p_pred"]).round(3).tolist(),
                       delta_p_true_mm_deg=to_mm_deg(last["delta_p_true"]).round(3).tolist())
        return _jsonable(out)

    @api.post("/api/run/insert", tags=["run"])
    def insert(req: InsertReq) -> dict:
        """Start one insertion attempt in the live scene (watch it in the browser)."""
        return call("insert", **req.model_dump())

    @api.post("/api/run/stop", tags=["run"])
    def run_stop() -> dict:
        return call("run_stop")

    @api.get("/api/run", tags=["run"])
    def run_state() -> dict:
        """The current / last insertion: status (idle|running|success|failure|aborted|error) and summary."""
        return _jsonable(app.snapshot().get("run", {}))

    @api.get("/api/checkpoints", tags=["run"])
    def checkpoints() -> list[dict]:
        return _jsonable(app.store.checkpoints())

    @api.post("/api/policy", tags=["run"])
    def load_policy(req: PolicyReq) -> dict:
        """Load a checkpoint by name for the Run panel (loads in the background)."""
        return call("load_policy", checkpoint=req.checkpoint)

    # ----------------------------------------------------------- control
    @api.get("/api/control", tags=["basics"])
    def control() -> dict:
        """Who drives (one client at a time; others watch). The API is client 'api'."""
        return {"driver": app.snapshot().get("driver")}

    @api.post("/api/control/take", tags=["basics"])
    def take() -> dict:
        return call("take_control")

    @api.post("/api/control/release", tags=["basics"])
    def release() -> dict:
        return call("release_control")

    # ---------------------------------------------------------- datasets
    @api.get("/api/datasets", tags=["datasets"])
    def datasets() -> list[dict]:
        """Datasets under DATA_DIR/datasets with episode and sample counts."""
        return call("ds_list")

    @api.get("/api/datasets/{name}/episodes", tags=["datasets"])
    def episodes(name: DatasetName, include_deleted: bool = False) -> list[dict]:
        return call("ds_episodes", dataset=name, include_deleted=include_deleted)

    @api.get("/api/datasets/{name}/episodes/{episode}/frames/{index}", tags=["datasets"])
    def frame(name: DatasetName, episode: EpisodeId, index: Annotated[int, PathParam(ge=0, le=10**9)]) -> dict:
        """Labels of one frame: TCP pose, contact, Δp (m / rad and mm / deg)."""
        return call("ds_frame", dataset=name, episode=episode, index=index)

    @api.get("/api/datasets/{name}/episodes/{episode}/frames/{index}/{cam}.jpg", tags=["datasets"],
             response_class=Response, responses={200: {"content": {"image/jpeg": {}}}})
    def frame_jpeg(name: DatasetName, episode: EpisodeId, index: Annotated[int, PathParam(ge=0, le=10**9)],
                   cam: Annotated[int, PathParam(ge=0, le=1)]):
        """The stored JPEG of camera cam (0 wrist_a, 1 wrist_b)."""
        return Response(app.call("ds_jpeg", "api", dataset=name, episode=episode, index=index, cam=cam),
                        media_type="image/jpeg")

    @api.post("/api/datasets/{name}/episodes/{episode}/tags", tags=["datasets"])
    def tag(name: DatasetName, episode: EpisodeId, req: TagReq) -> dict:
        """Add / remove tags (e.g. good, bad)."""
        return call("ds_tag", dataset=name, episode=episode, add=req.add, remove=req.remove)

    @api.post("/api/datasets/{name}/delete", tags=["datasets"])
    def delete(name: DatasetName, req: DeleteReq) -> dict:
        """Soft delete (to DIR/.trash); POST .../undo brings the last batch back."""
        return call("ds_delete", dataset=name, episodes=req.episodes)

    @api.post("/api/datasets/{name}/undo", tags=["datasets"])
    def undo(name: DatasetName) -> dict:
        return call("ds_undo", dataset=name)

    @api.post("/api/datasets/{name}/relabel", tags=["datasets"])
    def relabel(name: DatasetName, req: RelabelReq) -> dict:
        """Relabel episodes against the current registered goal (Δp is derived at read time)."""
        return call("ds_relabel", dataset=name, episodes=req.episodes, clear=req.clear)

    return api
