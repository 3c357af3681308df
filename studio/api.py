"""The studio's REST-style HTTP API (FastAPI; the schema is served at ``/openapi.json``).

A third front end of the same commands as the browser panels and the CLI: every handler
validates its input (pydantic: wrong types, NaN/inf, out-of-range numbers, unknown fields
→ 422; malformed names, path-like objects and bad job params → 400; unknown things → 404;
"not now" → 409) and then puts one command on the sim thread's queue (`StudioApp.call`) or
asks the job system (`studio.jobs`). Nothing here touches the simulation.

Units: metres and radians (poses are ``(x, y, z, psi)`` of the TCP in the world frame, z
up); Δp in the current TCP yaw frame; ``*_mm_deg`` fields repeat them in mm / degrees.

Every request first passes `Gate` (docs/SECURITY.md): the Host and Origin checks of
`studio.security` (403: another site's page, DNS rebinding), a JSON content type or an
``X-Studio-Client`` header on state-changing requests (415), the body size limit (413),
and, when the server is bound to a non-loopback address, the token, as
``Authorization: Bearer TOKEN`` or ``?token=TOKEN`` (401).
"""
from __future__ import annotations

import asyncio
import hmac
import json
import math
import time
from pathlib import Path
from typing import Annotated, Any, Literal
from urllib.parse import parse_qs

from fastapi import APIRouter, FastAPI, Path as PathParam, Query, Request
from fastapi.concurrency import run_in_threadpool
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse, Response, StreamingResponse
from pydantic import BaseModel, ConfigDict, Field
from starlette.datastructures import Headers
from starlette.exceptions import HTTPException

from policy.rollout import CONTROLLERS
from studio.app import DEFAULT_LIMITS, MAX_TELEOP_SPEED, StudioApp
from studio.ops_teleop import JOG_AXES, JOG_STEPS_MM
from studio.errors import BadRequest, StudioError
from studio.jobs import KINDS, STATES, rerun_job, resume_job, submit_job
from studio.security import OriginPolicy, session_ids, split_host

MAX_BODY_BYTES = 1 << 20      # 1 MiB: the largest body is an object file (<= 200 kB of TOML)
SIM_STALL_S = 5.0             # /api/health: no sim loop iteration for this long = stalled
MAX_ERRORS_LISTED = 20

Finite = Annotated[float, Field(allow_inf_nan=False)]
Name = Annotated[str, Field(pattern=r"^[a-z0-9][a-z0-9_-]{0,63}$", description="[a-z0-9][a-z0-9_-]{0,63}")]
EpisodeId = Annotated[str, PathParam(pattern=r"^[0-9a-fA-F-]{1,64}$")]
DatasetName = Annotated[str, PathParam(pattern=r"^[a-z0-9][a-z0-9_-]{0,63}$")]
Seed = Annotated[int, Field(ge=0, le=2**31 - 1)]
JobId = Annotated[str, PathParam(max_length=64)]
Index = Annotated[int, PathParam(ge=0, le=10**9)]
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
    force: bool = Field(False, description="'current' with the plug not seated: register anyway (marked seated: false)")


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
    jog_step_mm: Annotated[float | None, Field(allow_inf_nan=False, description=f"one of {list(JOG_STEPS_MM)}: "
                                               "the step of a jog that names none (mm; degrees for yaw)")] = None
    limits: dict[Literal["x", "y", "z", "yaw"], Annotated[list[Finite], Field(min_length=2, max_length=2)]] | None = None


class JogReq(_Req):
    """One jog step along a world axis from where the arm rests (the same command as the
    Teleop panel's jog buttons and its keyboard / gamepad box)."""

    axis: Literal[JOG_AXES]
    direction: Literal[1, -1]
    step_mm: Annotated[float | None, Field(allow_inf_nan=False, description=f"one of {list(JOG_STEPS_MM)} (mm; "
                                           "degrees for yaw); null: the studio's jog step")] = None
    speed: Annotated[float | None, Field(gt=0.0, le=MAX_TELEOP_SPEED, allow_inf_nan=False, description="m/s")] = None
    source: Literal["jog", "keys", "gamepad"] = "jog"
    key: Annotated[str | None, Field(pattern=r"^[A-Za-z0-9_-]{16,64}$", description=(
        "the key the page gave a browser client's keyboard / gamepad box: the jog then runs as "
        "that client, under its control lease; null: as the API"))] = None


class RecordReq(_Req):
    dataset: Name | None = None
    tags: Annotated[list[Tag], Field(max_length=16)] = []


class JobReq(_Req):
    kind: Literal[KINDS]
    params: dict[str, Any] = Field(default_factory=dict, description="per kind; see docs/STUDIO.md")


class InsertReq(_Req):
    controller: Literal[CONTROLLERS] = "c2f"  # the one registry (policy.rollout)
    seed: Seed | None = None
    random_start: bool = True
    speed: Annotated[float, Field(ge=0.0, le=50.0, allow_inf_nan=False, description="x real time; 0 = max")] = 2.0
    n_samples: Annotated[int | None, Field(ge=1, le=64)] = None
    max_iters: Annotated[int, Field(ge=1, le=200)] = 40


class PolicyReq(_Req):
    checkpoint: Name


class RunRrdReq(_Req):
    name: Name | None = Field(None, description="file name without .rrd; default <object>-seed<seed>-<time>")


class TagReq(_Req):
    add: Annotated[list[Tag], Field(max_length=16)] = []
    remove: Annotated[list[Tag], Field(max_length=16)] = []


class TagFlaggedReq(_Req):
    tag: Tag = "bad"


class DeleteReq(_Req):
    episodes: Annotated[list[Annotated[str, Field(pattern=r"^[0-9a-fA-F-]{1,64}$")]], Field(min_length=1, max_length=1000)]


class RelabelReq(_Req):
    episodes: Annotated[list[Annotated[str, Field(pattern=r"^[0-9a-fA-F-]{1,64}$")]] | None,
                        Field(max_length=1000, description="null: every episode of the current object")] = None
    clear: bool = False
    override: bool = Field(False, description="relabel episodes recorded at another socket placement (warned)")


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


class Detail(BaseModel):
    detail: Any = Field(description="why the request was refused")


_WHY = {400: "bad input (a name, a job parameter, a value the command refuses)", 401: "token required",
        403: "foreign Host or Origin (another site's page, DNS rebinding)", 404: "unknown object / dataset / "
        "episode / job / checkpoint", 409: "not now (no goal yet, another client drives, busy, exists)",
        413: "request body over the size limit", 415: "state-changing request without a JSON content type "
        "or an X-Studio-Client header", 422: "wrong types, NaN / inf, out-of-range numbers, unknown fields",
        429: "too many jobs waiting", 503: "the simulation is busy or stalled"}


def errors(*codes: int) -> dict:
    """OpenAPI `responses` for the refusals a route really gives."""
    return {c: {"model": Detail, "description": _WHY[c]} for c in codes}


class _TooLarge(HTTPException):
    def __init__(self):
        super().__init__(413, f"request body over {MAX_BODY_BYTES} bytes")


class Gate:
    """ASGI middleware in front of every route: Host / Origin / content type
    (`studio.security.OriginPolicy`), the token, and the body size limit (the
    Content-Length is checked before anything is read, a streamed body as it arrives)."""

    def __init__(self, app, policy: OriginPolicy | None, token: str | None, max_body: int = MAX_BODY_BYTES,
                 session_ok=None):
        self.app, self.policy, self.token, self.max_body = app, policy, token, max_body
        self.session_ok = session_ok

    async def _refuse(self, scope, receive, send, status: int, detail: str) -> None:
        await JSONResponse({"detail": detail}, status_code=status)(scope, receive, send)

    async def __call__(self, scope, receive, send):
        if scope["type"] != "http":
            return await self.app(scope, receive, send)
        headers = Headers(scope=scope)
        if self.policy is not None:
            refused = self.policy.refuse_http(scope["method"], headers)
            if refused is not None:
                return await self._refuse(scope, receive, send, *refused)
        if self.token is not None:
            h = headers.get("authorization", "")
            if h.lower().startswith("bearer "):
                given = h[7:]
            else:
                q = parse_qs(scope.get("query_string", b"").decode("latin-1"))
                given = (q.get("token") or [""])[0]
            if not hmac.compare_digest(given.encode(), self.token.encode()) and not self._session(headers):
                return await self._refuse(scope, receive, send, 401,
                                          "token required: Authorization: Bearer TOKEN (printed at start)")
        cl = headers.get("content-length")
        if cl is not None and (not cl.strip().isdigit() or int(cl) > self.max_body):
            return await self._refuse(scope, receive, send, 413, f"request body over {self.max_body} bytes")
        seen = 0

        async def limited():
            nonlocal seen
            msg = await receive()
            if msg["type"] == "http.request":
                seen += len(msg.get("body", b""))
                if seen > self.max_body:
                    raise _TooLarge()
            return msg

        await self.app(scope, limited, send)


    def _session(self, headers: Headers) -> bool:
        """A session cookie of the page's token gate (`studio.auth_proxy`): the page's own
        keyboard box (an iframe on this port) is let in by the session its page came with.
        Cookies name a host, not a port, and SameSite=Strict keeps them off other sites'
        requests."""
        return self.session_ok is not None and any(map(self.session_ok, session_ids(headers.get("cookie"))))


def _clip(x, n: int = 64):
    if isinstance(x, str) and len(x) > n:
        return x[:n] + "…"
    return x


def create_api(app: StudioApp, token: str | None = None, policy: OriginPolicy | None = None,
               session_ok=None) -> FastAPI:
    """The FastAPI app. token: required on every request (non-loopback binds); policy:
    the Host / Origin rules (None: none, for in-process tests only); session_ok(session id)
    -> bool: the token gate's sessions, accepted in place of the token (token mode)."""
    api = FastAPI(title="EasyInsert Studio API", version="1.0",
                  description="REST-style automation of the studio: the same commands as the browser "
                              "panels. Poses: (x, y, z, psi) of the TCP, world frame, m / rad. State-changing "
                              "requests need Content-Type: application/json or an X-Studio-Client header.",
                  responses=errors(*((401,) if token else ()), 403, 413, 415, 503))
    api.add_middleware(Gate, policy=policy, token=token, session_ok=session_ok)

    @api.exception_handler(RequestValidationError)
    async def validation_error(request: Request, e: RequestValidationError):
        # The default handler echoes the input (which fails to encode for NaN / inf, and
        # repeats every unknown key of a 100,000-key body): loc, msg and type only, bounded.
        errs = e.errors()
        detail = [{"loc": [_clip(x) for x in list(err.get("loc", ()))[:8]], "msg": _clip(err.get("msg", ""), 200),
                   "type": err.get("type", "")} for err in errs[:MAX_ERRORS_LISTED]]
        if len(errs) > MAX_ERRORS_LISTED:
            detail.append({"loc": [], "msg": f"and {len(errs) - MAX_ERRORS_LISTED} more problems", "type": "more"})
        return JSONResponse({"detail": _jsonable(detail)}, status_code=422)

    @api.exception_handler(StudioError)
    async def studio_error(request: Request, e: StudioError):
        return JSONResponse({"detail": e.message}, status_code=e.status)

    def call(op: str, **kw):
        return _jsonable(app.call(op, "api", **kw))

    for router in (_basics(app, call), _scene(app, call), _goal_teleop(app, call), _recording(app, call),
                   _jobs(app), _run(app, call), _datasets(app, call), _jog_page(policy)):
        api.include_router(router)
    return api


# ------------------------------------------------------------------ basics
def _basics(app: StudioApp, call) -> APIRouter:
    r = APIRouter(tags=["basics"])

    @r.get("/api/health", responses={503: {"model": Detail, "description": "the simulation thread is stalled"}})
    def health():
        """Liveness: ok is false (and the status 503) when the simulation loop has not run for
        SIM_STALL_S (a watchdog on its heartbeat: a command blocking the sim thread, a hang).
        t_sim restarts with each scene; t_sim_total and sim_ticks never run back."""
        s = app.snapshot()
        st = s.get("stats", {})
        up = max(1e-9, time.time() - st.get("started", 0))
        hb = getattr(app, "heartbeat", None)
        age = None if hb is None else time.monotonic() - hb
        alive = age is not None and age <= SIM_STALL_S
        body = _jsonable({
            "ok": alive, "sim_alive": alive, "sim_heartbeat_age_s": None if age is None else round(age, 3),
            "object": s.get("object"), "t_sim": s.get("t_sim"),
            "t_sim_total": round(st.get("t_sim_done", 0.0) + float(s.get("t_sim") or 0.0), 4),
            "sim_ticks": st.get("ticks"), "mode": s.get("mode"), "policy": s.get("policy"), "uptime_s": round(up, 1),
            "scene_pubs_per_s": round(st.get("scene_pubs", 0) / up, 2),
            "camera_pubs_per_s": round(st.get("camera_pubs", 0) / up, 2),
            "jobs": {k: sum(j.state == k for j in app.jobs.list()) for k in STATES}})
        return JSONResponse(body, status_code=200 if alive else 503)

    @r.get("/api/state")
    def state() -> dict:
        """Everything the panels show: TCP pose, target, goal, recording, run, driver."""
        return _jsonable(app.snapshot())

    @r.get("/api/control")
    def control() -> dict:
        """Who drives (one client at a time; others watch). The API is client 'api'."""
        return {"driver": app.snapshot().get("driver")}

    @r.post("/api/control/take")
    def take() -> dict:
        return call("take_control")

    @r.post("/api/control/release")
    def release() -> dict:
        return call("release_control")

    return r


# ------------------------------------------------------------------- scene
def _scene(app: StudioApp, call) -> APIRouter:
    r = APIRouter(tags=["scene"])

    @r.get("/api/objects")
    def objects() -> list[dict]:
        """The object library plus user objects (DATA_DIR/objects, command line)."""
        return app.store.objects()

    @r.post("/api/objects", status_code=201, responses=errors(400, 409, 422))
    def add_object(req: ObjectReq) -> dict:
        """Add an object file (TOML text, SPEC §3); errors name the bad field (422). `notes`
        says what the loader changed in a valid file (a symmetry order lower than the
        profile's own is raised to it)."""
        spec = app.store.save_object(req.toml)
        return {"name": spec.name, **spec.summary(), "notes": list(spec.notes)}

    @r.get("/api/scene")
    def get_scene() -> dict:
        s = app.snapshot()
        return _jsonable({k: s.get(k) for k in ("object", "seed", "symmetry", "object_notes", "socket_pose",
                                                "n_distractors", "goal")})

    @r.post("/api/scene", responses=errors(400, 404, 409, 422))
    def post_scene(req: SceneReq) -> dict:
        """Switch object and/or seed: a freshly randomised scene (the goal is kept only if
        the socket did not move)."""
        return call("scene", **req.model_dump(exclude_none=True))

    @r.post("/api/scene/reset", responses=errors(409))
    def reset() -> dict:
        """Arm back above the hole, at rest."""
        return call("reset")

    @r.post("/api/scene/distractors", responses=errors(400, 409, 422))
    def distractors(req: DistractorsReq) -> dict:
        return call("distractors", n=req.n)

    return r


# ------------------------------------------------------------ goal, teleop
def _goal_teleop(app: StudioApp, call) -> APIRouter:
    r = APIRouter()

    @r.get("/api/goal", tags=["goal"])
    def get_goal() -> dict:
        """The registered goal of the current scene (null if none) and its ground-truth error."""
        return _jsonable({"goal": app.snapshot().get("goal")})

    @r.post("/api/goal", tags=["goal"], responses=errors(400, 409, 422))
    def post_goal(req: GoalReq) -> dict:
        """Register p_goal: 'current' = the TCP pose now, 'auto' = scripted guided insertion.
        Returns the GoalRecord with error_mm / error_deg against the simulator's truth."""
        return call("goal", mode=req.mode, seed=req.seed, force=req.force)

    @r.post("/api/teleop/target", tags=["teleop"], responses=errors(400, 409, 422))
    def teleop_target(req: TargetReq) -> dict:
        """Drive the TCP towards (x, y, z, yaw) at bounded speed through IK."""
        return call("teleop_target", pose=[req.x, req.y, req.z, req.yaw], speed=req.speed)

    @r.post("/api/teleop/jog", tags=["teleop"], responses=errors(400, 409, 422))
    def teleop_jog(req: JogReq) -> dict:
        """One jog step: `step_mm` mm along x, y or z (degrees about z for yaw) from the TCP
        (or from the last target when the arm rests at it), clamped to the limits."""
        client = "api"
        if req.key is not None:
            client = app.client_for_jog_key(req.key)
            if client is None:
                raise BadRequest("unknown keyboard-box key (its page was closed or reloaded: reload the page)")
        return _jsonable(app.call("teleop_jog", client, axis=req.axis, direction=req.direction,
                                  step_mm=req.step_mm, speed=req.speed, source=req.source))

    @r.post("/api/teleop/stop", tags=["teleop"])
    def teleop_stop() -> dict:
        """Stop: hold the current pose (also stops a running insertion)."""
        return call("teleop_stop")

    @r.post("/api/teleop/settings", tags=["teleop"], responses=errors(400, 409, 422))
    def teleop_settings(req: TeleopSettingsReq) -> dict:
        """Teleop speed (m/s), workspace limits {x|y|z|yaw: [lo, hi]} (m / rad) and the jog step (mm)."""
        return call("teleop_settings", speed=req.speed, limits=req.limits, jog_step_mm=req.jog_step_mm)

    return r


JOG_PAGE = Path(__file__).with_name("static") / "jog_keys.html"


def frame_ancestors(policy: OriginPolicy | None, host_header: str | None = None) -> str:
    """The CSP ``frame-ancestors`` source list of the studio's own page origins: its accepted
    host names on its ports; under a wildcard token-mode bind (any Host accepted) the host
    this request was sent to (`host_header`, already checked), so a sibling host of the same
    site cannot frame the box."""
    if policy is None:
        return "'self'"
    if policy.hosts is None:
        h = split_host(host_header)[0]
        hosts = [h] if h and ":" not in h else []
    else:
        # (CSP sources cannot name an IPv6 address: a page opened as http://[::1]:PORT shows no box)
        hosts = sorted(h for h in policy.hosts if ":" not in h)
    srcs = [f"{scheme}://{h}:{p}" for p in sorted(policy.ports) for h in hosts for scheme in ("http", "https")]
    return " ".join(srcs) or "'none'"


def _jog_page(policy: OriginPolicy | None) -> APIRouter:
    r = APIRouter(tags=["teleop"])
    html = JOG_PAGE.read_bytes()
    csp = "default-src 'none'; script-src 'unsafe-inline'; style-src 'unsafe-inline'; connect-src 'self'; "

    @r.get("/teleop/keys", response_class=Response, responses={200: {"content": {"text/html": {}}}})
    def jog_keys(request: Request,
                 key: Annotated[str | None, Query(pattern=r"^[A-Za-z0-9_-]{16,64}$")] = None) -> Response:
        """The keyboard / gamepad jog box the Teleop panel shows as an iframe (`key`: the key
        the page gave that browser client). Only the studio's own page may frame it (CSP
        frame-ancestors)."""
        anc = frame_ancestors(policy, request.headers.get("host"))
        return Response(html, media_type="text/html; charset=utf-8",
                        headers={"Content-Security-Policy": csp + f"frame-ancestors {anc}",
                                 "Cache-Control": "no-store", "X-Content-Type-Options": "nosniff"})

    return r


# --------------------------------------------------------------- recording
def _recording(app: StudioApp, call) -> APIRouter:
    r = APIRouter(tags=["recording"])

    @r.get("/api/recording")
    def recording() -> dict:
        return _jsonable(app.snapshot().get("recording", {}))

    @r.post("/api/recording/start", responses=errors(400, 409, 422))
    def rec_start(req: RecordReq) -> dict:
        """Record a wiggle episode from the teleop stream at 15 Hz of simulated time."""
        return call("rec_start", dataset=req.dataset, tags=req.tags)

    @r.post("/api/recording/stop", responses=errors(409))
    def rec_stop() -> dict:
        return call("rec_stop")

    return r


# -------------------------------------------------------------------- jobs
def _jobs(app: StudioApp) -> APIRouter:
    r = APIRouter(tags=["jobs"])

    def _answer(job) -> dict:
        return {"id": job.id, "state": job.state, "kind": job.kind, "params": job.params}

    @r.post("/api/jobs", status_code=201, responses=errors(400, 404, 409, 422, 429))
    def post_job(req: JobReq) -> dict:
        """Start a job. params per kind (all optional; `studio.jobs.specs` has the models): sweep
        {samples, seed, dataset, hz, shuffle_every}; train {datasets, steps, batch, lr, init,
        width, out, overwrite, seed, threads, load_after}; finetune {init, out, overwrite,
        sim_minutes, wiggle_fraction, rollout_fraction, rollout_rounds, steps, batch, lr,
        yaw_weight, eval_trials, eval_seed, skip_before, threads, load_after}; eval
        {controller, trials, seed, objects, checkpoint, threads}. A checkpoint out that exists
        is refused (409) unless overwrite; the default out is the first free name."""
        return _answer(submit_job(app, req.kind, req.params))

    @r.get("/api/jobs")
    def list_jobs() -> list[dict]:
        return [_jsonable({k: v for k, v in j.to_dict().items() if k != "result"}) for j in app.jobs.list()]

    @r.get("/api/jobs/{job_id}", responses=errors(404))
    def get_job(job_id: JobId) -> dict:
        """state: queued | running | succeeded | failed | cancelled | interrupted (the studio
        stopped while it was queued or running); progress; result."""
        return _jsonable(app.jobs.get(job_id).to_dict())

    @r.post("/api/jobs/{job_id}/cancel", responses=errors(404))
    def cancel_job(job_id: JobId) -> dict:
        return _jsonable(app.jobs.cancel(job_id).to_dict())

    @r.post("/api/jobs/{job_id}/rerun", status_code=201, responses=errors(400, 404, 409, 429))
    def rerun(job_id: JobId) -> dict:
        """A new job with the kind and params this (ended) job was asked with, resolved
        against the studio now (e.g. after it was interrupted by a stop)."""
        return _answer(rerun_job(app, job_id))

    @r.post("/api/jobs/{job_id}/resume", status_code=201, responses=errors(404, 409, 429))
    def resume(job_id: JobId) -> dict:
        """A new job that continues this interrupted or cancelled one where it stopped, with
        the payload it ran with: a sweep collects only the samples its episodes lack, into
        the same dataset; a training continues from its last saved step. 409 for other kinds
        (re-run them) or states."""
        return _answer(resume_job(app, job_id))

    @r.get("/api/jobs/{job_id}/events",
           responses={200: {"content": {"text/event-stream": {}}, "description": "server-sent events"},
                      **errors(404)})
    async def job_events(job_id: JobId, after: Annotated[int, Query(ge=0, le=2**62)] = 0):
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

    return r


# ------------------------------------------------------------- run, policy
def _run(app: StudioApp, call) -> APIRouter:
    r = APIRouter(tags=["run"])

    @r.get("/api/telemetry")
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

    @r.post("/api/run/insert", responses=errors(400, 409, 422))
    def insert(req: InsertReq) -> dict:
        """Start one insertion attempt in the live scene (watch it in the browser)."""
        return call("insert", **req.model_dump())

    @r.post("/api/run/stop")
    def run_stop() -> dict:
        return call("run_stop")

    @r.post("/api/run/rrd", responses=errors(400, 409, 422))
    def run_rrd(req: RunRrdReq) -> dict:
        """Save the last (ended) insertion as a rerun recording DATA_DIR/rollouts/NAME.rrd, with
        the entities of `studio eval --rrd` (views, TCP / goal transforms, Δp, phase, samples)."""
        return call("save_to_rerun", name=req.name)

    @r.get("/api/run/rrd/{name}", response_class=Response,
           responses={200: {"content": {"application/octet-stream": {}}}, **errors(404, 422)})
    def run_rrd_file(name: DatasetName):
        """A saved rollout recording (open it with `rerun FILE.rrd`)."""
        from studio.rollout_live import rrd_path

        p = rrd_path(app, name)
        return Response(p.read_bytes(), media_type="application/octet-stream",
                        headers={"Content-Disposition": f'attachment; filename="{p.name}"'})

    @r.get("/api/run")
    def run_state() -> dict:
        """The current / last insertion: status (idle|running|success|failure|aborted|error) and summary."""
        return _jsonable(app.snapshot().get("run", {}))

    @r.get("/api/checkpoints")
    def checkpoints() -> list[dict]:
        return _jsonable(app.store.checkpoints())

    @r.post("/api/policy", responses=errors(400, 404, 422))
    def load_policy(req: PolicyReq) -> dict:
        """Load a checkpoint by name for the Run panel (loads in the background)."""
        return call("load_policy", checkpoint=req.checkpoint)

    return r


# ---------------------------------------------------------------- datasets
def _datasets(app: StudioApp, call) -> APIRouter:
    r = APIRouter(tags=["datasets"])

    @r.get("/api/datasets")
    def datasets() -> list[dict]:
        """Datasets under DATA_DIR/datasets with episode and sample counts."""
        return call("ds_list")

    @r.get("/api/datasets/{name}/episodes", responses=errors(404, 422))
    def episodes(name: DatasetName, include_deleted: bool = False) -> list[dict]:
        return call("ds_episodes", dataset=name, include_deleted=include_deleted)

    @r.get("/api/datasets/{name}/browse", responses=errors(400, 404, 422))
    def browse(name: DatasetName, tag: Annotated[str | None, Query(max_length=64)] = None,
               flag: Annotated[str | None, Query(max_length=64)] = None,
               outcome: Annotated[str | None, Query(max_length=64)] = None,
               kind: Annotated[str | None, Query(max_length=64)] = None,
               offset: Annotated[int, Query(ge=0, le=10**9)] = 0, limit: Annotated[int, Query(ge=1, le=200)] = 24,
               thumbs: bool = False) -> dict:
        """One page of live episodes for a many-episode view: tags, success label, quality flags
        (those of `studio dataset check`, computed in the background: `quality.pending`) and a
        thumbnail frame; filter by tag, flag (a check name, any, none), outcome, kind."""
        return call("browse_dataset", dataset=name, tag=tag, flag=flag, outcome=outcome, kind=kind,
                    offset=offset, limit=limit, thumbs=thumbs)

    @r.get("/api/datasets/{name}/episodes/{episode}/frames/{index}", responses=errors(400, 404, 422))
    def frame(name: DatasetName, episode: EpisodeId, index: Index) -> dict:
        """Labels of one frame: TCP pose, contact, Δp (m / rad and mm / deg)."""
        return call("ds_frame", dataset=name, episode=episode, index=index)

    @r.get("/api/datasets/{name}/episodes/{episode}/frames/{index}/{cam}.jpg", response_class=Response,
           responses={200: {"content": {"image/jpeg": {}}}, **errors(400, 404, 422)})
    def frame_jpeg(name: DatasetName, episode: EpisodeId, index: Index, cam: Annotated[int, PathParam(ge=0, le=1)]):
        """The stored JPEG of camera cam (0 wrist_a, 1 wrist_b)."""
        return Response(app.call("ds_jpeg", "api", dataset=name, episode=episode, index=index, cam=cam),
                        media_type="image/jpeg")

    @r.post("/api/datasets/{name}/episodes/{episode}/tags", responses=errors(400, 404, 409, 422))
    def tag(name: DatasetName, episode: EpisodeId, req: TagReq) -> dict:
        """Add / remove tags (e.g. good, bad)."""
        return call("ds_tag", dataset=name, episode=episode, add=req.add, remove=req.remove)

    @r.post("/api/datasets/{name}/tag-flagged", responses=errors(400, 404, 409, 422))
    def tag_flagged(name: DatasetName, req: TagFlaggedReq) -> dict:
        """Tag every episode the quality check flags (default "bad"), as one tag change that
        POST .../tags/undo reverts; 409 while the background check is still running."""
        return call("ds_tag_flagged", dataset=name, tag=req.tag)

    @r.post("/api/datasets/{name}/tags/undo", responses=errors(404, 409, 422))
    def tags_undo(name: DatasetName) -> dict:
        """Revert the last tag change of the dataset (a tag edit or a tag-flagged)."""
        return call("ds_tags_undo", dataset=name)

    @r.get("/api/datasets/{name}/episodes/{episode}/delta_p", responses=errors(404, 422))
    def delta_p(name: DatasetName, episode: EpisodeId) -> dict:
        """Δp of every sample against time (mm / deg, TCP yaw frame, the effective goal)."""
        return call("ds_delta_p", dataset=name, episode=episode)

    @r.post("/api/datasets/{name}/delete", responses=errors(400, 404, 409, 422))
    def delete(name: DatasetName, req: DeleteReq) -> dict:
        """Soft delete (to DIR/.trash); POST .../undo brings the last batch back."""
        return call("ds_delete", dataset=name, episodes=req.episodes)

    @r.post("/api/datasets/{name}/undo", responses=errors(404, 409, 422))
    def undo(name: DatasetName) -> dict:
        return call("ds_undo", dataset=name)

    @r.post("/api/datasets/{name}/relabel", responses=errors(400, 404, 409, 422))
    def relabel(name: DatasetName, req: RelabelReq) -> dict:
        """Relabel episodes against the current registered goal (Δp is derived at read time)."""
        return call("ds_relabel", dataset=name, episodes=req.episodes, clear=req.clear, override=req.override)

    return r
