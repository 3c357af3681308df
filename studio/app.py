"""StudioApp: the one simulation thread that owns the live Workcell, and its command queue.

Every front end — the browser panels (viser callbacks), the HTTP API and the CLI —
calls `StudioApp.submit(op, client, **args)`, which puts a `Command` on one queue and
returns a `concurrent.futures.Future`. Only the sim thread (``studio-sim``) executes
commands and touches the Workcell; results come back through the futures, errors as
`studio.errors.StudioError` (4xx). Long work goes to `studio.jobs.JobManager` instead;
those jobs build their own Workcell from a scene snapshot, so they never block this loop.

The loop runs the sim in real time: one control tick (``WorkcellConfig.ctrl_dt``, 10 ms
of simulated time) per 10 ms of wall time, towards the teleop target (or holding still),
through the `data.collect.Collector` while recording. It publishes frames to listeners
(the web view) at ``scene_hz`` and both wrist images at ``camera_hz``. During an
insertion (`policy.rollout.InsertionRollout`) the loop runs inside the rollout's per-tick
hook, paced at ``speed`` x real time, and still answers read-only and dataset commands.

Frames and units: poses are ``(x, y, z, psi)`` of the TCP (plug tip), world frame (z up,
table top z = 0), metres / radians. Δp is in the current TCP yaw frame (SPEC §1).
"""
from __future__ import annotations

import logging
import math
import queue
import threading
import time
from concurrent.futures import Future
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np

from studio import ops_dataset, rollout_live
from studio.errors import BadRequest, Conflict, NotFound, StudioError
from studio.store import Store
from studio.validate import check_name, finite

log = logging.getLogger(__name__)

#: Teleop workspace (world, m / rad): the TCP target is clamped into this box.
DEFAULT_LIMITS = {"x": (0.30, 0.78), "y": (-0.32, 0.32), "z": (0.0, 0.40),
                  "yaw": (-math.radians(150), math.radians(150))}
MAX_TELEOP_SPEED = 0.15      # m/s, the Workcell's own cap
CONTROL_IDLE_S = 20.0        # a driver that sent nothing this long loses control


@dataclass
class StudioConfig:
    object: str = "rectangle"          # library name, or a path given on the command line
    data_dir: str = "runs/studio"
    checkpoint: str | None = None      # name or path; None: the shipped generalist if present
    seed: int = 0
    image_size: int = 96
    scene_hz: float = 30.0             # scene (body poses) publish rate, wall clock
    camera_hz: float = 15.0            # wrist image publish rate, wall clock
    render: bool = True                # render wrist views for listeners (off when headless)


@dataclass
class Command:
    op: str
    args: dict
    client: str
    future: Future = field(default_factory=Future)


@dataclass
class _Op:
    fn: Callable
    mutating: bool       # drives the robot / scene: needs control
    live_ok: bool        # may run while an insertion runs
    rec_ok: bool = True  # may run while a recording runs
    stop: bool = False   # a stop: accepted from every client at any time, never refused
    what: str = ""       # the action in plain words, for refusals ("change the scene")


def goal_dict(g) -> dict | None:
    """A GoalRecord for the front ends: its fields plus `seated` (the plug was seated when
    it was registered; the file calls it `inserted`)."""
    if g is None:
        return None
    return {**g.to_dict(), "seated": bool(g.inserted)}


class _Abort(Exception):
    """Raised inside the rollout hook to stop an insertion."""


class StudioApp:
    """The studio's state owner. Create, `start()`, then `submit` / `call` commands."""

    def __init__(self, cfg: StudioConfig, store: Store | None = None):
        from studio.jobs import JobManager

        self.cfg = cfg
        self.store = store or Store(cfg.data_dir)
        self.jobs = JobManager(self.store.root / "jobs")     # job.json per job: jobs outlive the server
        self.listeners: list[Any] = []
        self._q: queue.Queue[Command] = queue.Queue()
        self._ops: dict[str, _Op] = {}
        self._register_ops()
        self._thread = threading.Thread(target=self._run, name="studio-sim", daemon=True)
        self._stop = threading.Event()
        self._ready = threading.Event()
        self._start_error: BaseException | None = None
        self._snap_lock = threading.Lock()
        self._snapshot: dict = {}
        self.sim_thread_id: int | None = None
        # --- sim-thread state (touched only by the sim thread) ---
        self.wc = None
        self.spec = None
        self.scene_seed = cfg.seed
        self.scene_info: dict = {}
        self.goal = None                 # data.goal.GoalRecord | None
        self.mode = "idle"               # idle | teleop | rollout
        self.target: np.ndarray | None = None
        self.target_source: str | None = None    # who set the teleop target: gizmo | typed | jog | panel | api
        self._gizmo_sync_at = 0.0                # next snap of the gizmo to the TCP (monotonic s)
        self._gizmo_cmd_at = 0.0                 # last gizmo-sourced target (monotonic s)
        self._gizmo_settled = True
        self.speed = 0.05                # teleop m/s
        self.limits = dict(DEFAULT_LIMITS)
        self.recorder = None             # data.collect.Collector | None
        self.rec: dict = {"active": False}
        self.relabel_undo: dict[str, list] = {}   # dataset -> [(episode id, previous override | None)]
        self.rollout = None
        self.last_rollout = None         # the ended LiveRollout (its views), for "save to rerun"
        self.run: dict = {"status": "idle", "ticks": []}
        self._abort = False
        self.policy: dict = {"name": None, "state": "none", "error": None}
        self._predictor = None
        # The wrist cameras of the workcell; a loaded policy brings its own (see _op_policy_ready)
        self.camera: dict = {"image_size": cfg.image_size}
        self._driver: tuple[str, float] | None = None
        self._next_scene_pub = 0.0
        self._next_cam_pub = 0.0
        self._images = None
        self.stats = {"ticks": 0, "scene_pubs": 0, "camera_pubs": 0, "late_ticks": 0, "commands": 0,
                      "started": time.time(), "divergence_recoveries": 0}

    # ================================================================= public API
    def start(self, timeout: float = 60.0) -> "StudioApp":
        self._thread.start()
        if not self._ready.wait(timeout):
            raise RuntimeError("the simulation thread did not start in time")
        if self._start_error is not None:
            raise self._start_error
        self._start_policy_load(self.cfg.checkpoint, initial=True)
        return self

    def stop(self) -> None:
        self._stop.set()
        self.jobs.shutdown()
        if self._thread.is_alive():
            self._thread.join(5.0)

    def submit(self, op: str, client: str = "api", **args) -> Future:
        """Queue a command; the Future resolves to its result or raises StudioError."""
        if op not in self._ops:
            raise NotFound(f"unknown command {op!r}")
        cmd = Command(op, args, client)
        if threading.get_ident() == self.sim_thread_id:   # a listener calling back in: run now
            self._execute(cmd)
        else:
            self._q.put(cmd)
        return cmd.future

    def call(self, op: str, client: str = "api", timeout: float = 60.0, **args):
        """submit() and wait. Raises StudioError on refusal, TimeoutError when busy too long."""
        fut = self.submit(op, client, **args)
        try:
            return fut.result(timeout)
        except TimeoutError:
            raise StudioError(f"command {op!r} timed out after {timeout:.0f} s (the simulation is busy)", 503) from None

    def snapshot(self) -> dict:
        """The latest published state (a copy; safe from any thread)."""
        with self._snap_lock:
            return dict(self._snapshot)

    def add_listener(self, listener) -> None:
        """A listener gets on_workcell(app, wc), on_appearance(app, wc), on_frame(app, wc,
        images_or_None), on_tick(app, tick_dict), on_run_end(app, run) — all called on the
        sim thread, so it may read the Workcell there (and only there). It is attached on
        the sim thread and gets on_workcell for the current Workcell first."""
        self.call("attach", listener=listener)

    def _op_attach(self, listener) -> dict:
        self.listeners.append(listener)
        self._notify(listener, "on_workcell", self.wc)
        return {}

    # ============================================================ the sim thread
    def _run(self) -> None:
        self.sim_thread_id = threading.get_ident()
        try:
            spec = self._resolve_object_arg(self.cfg.object)
            self._build(spec, self.cfg.seed)
        except BaseException as e:      # reported to start()
            self._start_error = e
            self._ready.set()
            return
        self._ready.set()
        dt = self.wc.cfg.ctrl_dt
        next_tick = time.perf_counter()
        while not self._stop.is_set():
            self._drain(max(0.0, next_tick - time.perf_counter()))
            if self.rollout is not None:
                self._rollout_step()
                next_tick = time.perf_counter()
                continue
            now = time.perf_counter()
            n = 0
            while next_tick <= now and n < 5:
                self._tick()
                next_tick += dt
                n += 1
            if next_tick < now - 0.1:          # fell behind (a long command): do not catch up
                self.stats["late_ticks"] += 1
                next_tick = now
            self._publish()

    def _drain(self, timeout: float) -> None:
        try:
            cmd = self._q.get(timeout=timeout) if timeout > 0 else self._q.get_nowait()
        except queue.Empty:
            return
        for _ in range(50):
            self._execute(cmd)
            try:
                cmd = self._q.get_nowait()
            except queue.Empty:
                return

    def _execute(self, cmd: Command) -> None:
        op = self._ops[cmd.op]
        self.stats["commands"] += 1
        if cmd.future.done():
            return
        try:
            self._gate(cmd, op)
            args = dict(cmd.args)
            if cmd.op in ("take_control", "release_control"):
                args["client"] = cmd.client
            res = op.fn(**args)
        except StudioError as e:
            res, err = None, e
        except TypeError as e:              # wrong/missing arguments from a front end
            res, err = None, BadRequest(f"{cmd.op}: {e}")
        except Exception as e:
            log.exception("command %s failed", cmd.op)
            res, err = None, StudioError(f"{cmd.op} failed: {type(e).__name__}: {e}", 500)
        else:
            err = None
        # Publish the new state before answering, so a caller reading /api/state next sees it.
        self._refresh_snapshot()
        if err is None:
            cmd.future.set_result(res)
        else:
            cmd.future.set_exception(err)

    # ------------------------------------------------------------ the one gate
    def _gate(self, cmd: Command, op: _Op) -> None:
        """Every command, from every front end and on every drain (the main loop's and the
        insertion hook's), is checked here against the studio's state before it runs:
        stops always pass; nothing that changes the scene, the goal or the arm runs under
        an insertion or a recording; moving things needs the control lease; dataset edits
        wait for a job writing into that dataset. Refusals are 409 in plain words."""
        if op.stop:
            return
        what = op.what or cmd.op
        if self.rollout is not None and not op.live_ok:
            raise Conflict(f"An insertion is running, so the studio cannot {what} now. "
                           "Wait for it to end or press Stop insertion (POST /api/run/stop), then try again.")
        if self.recorder is not None and not op.rec_ok:
            raise Conflict(f"A recording is running into '{self.rec.get('dataset')}', so the studio cannot "
                           f"{what} now (it would spoil the episode's labels). Stop the recording first.")
        if cmd.op in ("ds_delete", "ds_undo", "ds_relabel", "ds_relabel_undo"):
            ds = cmd.args.get("dataset")
            for j in self.jobs.list():
                if j.state in ("queued", "running") and ds is not None and (
                        j.params.get("dataset") == ds or ds in (j.params.get("datasets") or [])):
                    raise Conflict(f"The {j.kind} job {j.id} is {j.state} on dataset '{ds}'; "
                                   "wait for it to finish or cancel it before editing that dataset.")
        if op.mutating:
            self._claim(cmd.client)

    # ------------------------------------------------------------ control lease
    def _claim(self, client: str) -> None:
        now = time.monotonic()
        d = self._driver
        if d is None or d[0] == client or now - d[1] > CONTROL_IDLE_S:
            self._driver = (client, now)
            return
        raise Conflict(f"Another client ({d[0]}) is driving the robot (idle {now - d[1]:.0f} s). "
                       f"Press Take control (Teleop) or POST /api/control/take; control also lapses "
                       f"after {CONTROL_IDLE_S:.0f} s idle.")

    # --------------------------------------------------------------- building
    def _resolve_object_arg(self, name_or_path: str):
        from sim.objects import is_path_like

        if is_path_like(name_or_path):
            return self.store.add_object_path(name_or_path)
        return self.store.resolve_object(name_or_path)

    def _build(self, spec, seed: int) -> None:
        """A fresh Workcell for (object, seed): randomised scene, arm 8 cm above the hole."""
        from sim.scene import WorkcellConfig
        from sim.workcell import Workcell

        if self.recorder is not None:
            self._rec_stop()
        wc = Workcell(spec, WorkcellConfig(**self.camera), seed=seed)
        if self.wc is not None:
            # health's sim clock (t_sim_total) never runs back when a new Workcell starts at 0
            self.stats["t_sim_done"] = self.stats.get("t_sim_done", 0.0) + float(self.wc.data.time)
            self.wc.close()
        self.wc, self.spec, self.scene_seed = wc, spec, int(seed)
        self.scene_info = wc.randomize(np.random.default_rng(seed))
        self._home()
        self._load_goal()
        for ls in self.listeners:
            self._notify(ls, "on_workcell", self.wc)
        self._refresh_snapshot()

    def _home(self) -> None:
        wc = self.wc
        wc.teleport(wc.goal_true() + np.array([0.0, 0.0, 0.08, 0.0]))
        self.target = None
        self.mode = "idle"

    def _load_goal(self) -> None:
        from data.goal import GoalRecord

        self.goal = None
        p = self.store.goal_path(self.spec.name)
        if p.is_file():
            try:
                g = GoalRecord.load(p)
            except (OSError, ValueError, TypeError):
                return
            if np.allclose(g.T_world_socket, self.wc.socket_pose, atol=1e-6):
                self.goal = g

    def _notify(self, ls, name: str, *args) -> None:
        fn = getattr(ls, name, None)
        if fn is None:
            return
        try:
            fn(self, *args)
        except Exception:
            log.exception("listener %s.%s failed", type(ls).__name__, name)

    # ------------------------------------------------------------------ ticking
    def _tick(self) -> None:
        from sim.workcell import SimulationDiverged

        wc = self.wc
        tgt = self.target if (self.mode == "teleop" and self.target is not None) else wc.p_cmd.copy()
        try:
            if self.recorder is not None:
                n0 = self.recorder.samples
                self.recorder.step(tgt, max_lin_speed=self.speed)
                if self.recorder.samples != n0:
                    self._rec_sample()
            else:
                wc.step(tgt, max_lin_speed=self.speed)
        except SimulationDiverged as e:
            log.warning("live sim diverged (%s): homing the arm", e)
            self.stats["divergence_recoveries"] += 1
            wc.divergences.clear()
            self._home()
        except OSError as e:           # the disk filled up under a recording: end it, keep the sim alive
            if self.recorder is None:
                raise
            self._rec_failed(e)
        self.stats["ticks"] += 1

    def _rec_failed(self, e: OSError) -> None:
        """A recording that cannot write: stop it with the error in its state; the episode
        file stays ``.partial`` (`studio dataset recover` / the next start repair it)."""
        log.error("recording stopped: %s", e)
        c, self.recorder = self.recorder, None
        try:
            c.close()
        except OSError:
            pass
        self.rec = dict(self.rec, active=False, files=[Path(f).name for f in c.files], samples=c.samples,
                        error=f"recording stopped, the episode could not be written: {e}")

    def _publish(self, force: bool = False) -> None:
        self.heartbeat = time.monotonic()      # the loop is alive (read by /api/health's watchdog)
        now = time.perf_counter()
        if not force and now < self._next_scene_pub:
            return
        # Deadlines advance by whole periods (not "now + period"), so the rates hold at
        # 30 / 15 Hz on a 10 ms tick grid; after a stall they restart from now.
        self._next_scene_pub = max(self._next_scene_pub + 1.0 / self.cfg.scene_hz, now - 0.05)
        images = None
        if self.cfg.render and (force or now >= self._next_cam_pub):
            self._next_cam_pub = max(self._next_cam_pub + 1.0 / self.cfg.camera_hz, now - 0.05)
            images = self.wc.render()
            self._images = images
            self.stats["camera_pubs"] += 1
        self.stats["scene_pubs"] += 1
        for ls in self.listeners:
            self._notify(ls, "on_frame", self.wc, images)
        self._gizmo_follow()
        self._refresh_snapshot()

    def _gizmo_follow(self) -> None:
        """Keep the page's gizmo on the measured TCP (listeners' on_teleport) while the arm
        moves towards a target that did not come from the gizmo (5 Hz), and once after a
        gizmo drag has rested (its command arrived 1 s ago, or 3 s without a new one): a
        clamped or unreachable target would otherwise leave the gizmo off the gripper."""
        if self.mode != "teleop" or self.target is None:
            return
        now = time.monotonic()
        if self.target_source != "gizmo":
            if now >= self._gizmo_sync_at:
                self._gizmo_sync_at = now + 0.2
                self._move_listeners()
        elif not self._gizmo_settled and (now - self._gizmo_cmd_at > 3.0 or (
                now - self._gizmo_cmd_at > 1.0 and np.allclose(self.wc.p_cmd, self.target, atol=1e-6))):
            self._gizmo_settled = True
            self._move_listeners()

    def _refresh_snapshot(self) -> None:
        if self.wc is None:
            return
        from sim.pose import ominus

        wc = self.wc
        p = wc.tcp_pose()
        live = {"delta_p_true": ominus(wc.goal_true(), p, wc.symmetry).tolist()}
        if self.goal is not None:
            live["delta_p_goal"] = ominus(np.asarray(self.goal.p_goal), p, wc.symmetry).tolist()
        last = self.run["ticks"][-1] if self.run["ticks"] else None
        d = self._driver
        snap = {
            "object": self.spec.name, "symmetry": wc.symmetry, "seed": self.scene_seed,
            "t_sim": round(float(wc.data.time), 4), "tcp_pose": [round(float(x), 6) for x in p],
            "p_cmd": [round(float(x), 6) for x in wc.p_cmd],
            "socket_pose": [round(float(x), 6) for x in wc.socket_pose],
            "goal_true": [round(float(x), 6) for x in wc.goal_true()],
            "contact": wc.in_contact(), "inserted": wc.success(),
            "n_distractors": wc.n_distractors, "mode": self.mode,
            "camera": wc.cfg.camera(),
            "target": None if self.target is None else [round(float(x), 6) for x in self.target],
            "target_source": self.target_source,
            "speed": self.speed, "limits": {k: list(v) for k, v in self.limits.items()},
            "goal": goal_dict(self.goal),
            "recording": dict(self.rec), "policy": dict(self.policy),
            "run": {k: v for k, v in self.run.items() if k != "ticks"} | {"n_ticks": len(self.run["ticks"])},
            "telemetry": {"last_tick": last, "live": live},
            "driver": None if d is None or time.monotonic() - d[1] > CONTROL_IDLE_S else d[0],
            "stats": dict(self.stats, wall=time.time()),
        }
        with self._snap_lock:
            self._snapshot = snap

    # ================================================================== ops
    def _register_ops(self) -> None:
        def op(name, fn, mutating=True, live_ok=False, rec_ok=True, stop=False, what=""):
            self._ops[name] = _Op(fn, mutating, live_ok, rec_ok, stop, what)

        op("state", lambda: self.snapshot(), mutating=False, live_ok=True)
        op("attach", self._op_attach, mutating=False, live_ok=True)
        op("scene", self._op_scene, rec_ok=False, what="change the scene")
        op("reset", self._op_reset, rec_ok=False, what="reset the arm")
        op("distractors", self._op_distractors, rec_ok=False, what="move the distractors")
        op("goal", self._op_goal, rec_ok=False, what="register a goal")
        op("teleop_target", self._op_teleop_target, what="move the arm")
        op("teleop_stop", self._op_teleop_stop, stop=True)
        op("teleop_settings", self._op_teleop_settings, what="change the teleop settings")
        op("rec_start", self._op_rec_start, what="start a recording")
        op("rec_stop", self._op_rec_stop, live_ok=True)
        op("insert", self._op_insert, rec_ok=False, what="start an insertion")
        op("run_stop", self._op_run_stop, stop=True)
        op("save_to_rerun", lambda **kw: rollout_live.save_run_rrd(self, **kw), mutating=False, live_ok=True,
           what="save the insertion to rerun")
        op("snapshot_scene", self._op_snapshot_scene, mutating=False, live_ok=True)
        op("policy_ready", self._op_policy_ready, mutating=False, live_ok=True)
        op("load_policy", self._op_load_policy, mutating=False, live_ok=True)
        op("take_control", self._op_take_control, mutating=False, live_ok=True)
        op("release_control", self._op_release_control, mutating=False, live_ok=True)
        for name, fn in ops_dataset.OPS.items():
            op(name, lambda _fn=fn, **kw: _fn(self, **kw), mutating=False, live_ok=True)

    # -------------------------------------------------------------- scene
    def _op_scene(self, object: str | None = None, seed: int | None = None,
                  distractors: int | None = None) -> dict:
        """Switch object and/or re-randomise the scene with `seed` (None: next seed)."""
        spec = self.spec if object is None else self._resolve_object_arg_api(object)
        if seed is None:
            seed = self.scene_seed + 1 if object is None else self.scene_seed
        if isinstance(seed, bool) or not isinstance(seed, int) or not 0 <= seed < 2**31:
            raise BadRequest(f"seed must be an integer in [0, 2^31), got {seed!r}")
        self._build(spec, seed)
        if distractors is not None:
            self._op_distractors(distractors)
        return self._scene_dict()

    def _resolve_object_arg_api(self, name):
        return self.store.resolve_object(name)

    def _scene_dict(self) -> dict:
        wc = self.wc
        return {"object": self.spec.name, "split": self.spec.split, "symmetry": wc.symmetry,
                "seed": self.scene_seed, "socket_pose": [float(x) for x in wc.socket_pose],
                "n_distractors": wc.n_distractors, "clearance_mm": wc.spec.socket.clearance_mm,
                "depth_mm": wc.spec.socket.depth_mm, "goal": goal_dict(self.goal)}

    def _op_reset(self) -> dict:
        """Arm back 8 cm above the hole, at rest; the scene stays."""
        self._home()
        self._move_listeners()
        return {"tcp_pose": self.wc.tcp_pose().tolist()}

    def _op_distractors(self, n) -> dict:
        from sim.scene import N_DISTRACTOR_SLOTS

        if isinstance(n, bool) or not isinstance(n, int) or not 0 <= n <= N_DISTRACTOR_SLOTS:
            raise BadRequest(f"distractors must be an integer in [0, {N_DISTRACTOR_SLOTS}], got {n!r}")
        rng = np.random.default_rng([self.scene_seed, int(self.stats["ticks"])])
        self.wc.shuffle_distractors(rng, n)
        return {"n_distractors": self.wc.n_distractors}

    def _move_listeners(self) -> None:
        for ls in self.listeners:
            self._notify(ls, "on_teleport", self.wc)

    # --------------------------------------------------------------- goal
    def _op_goal(self, mode: str = "current", seed: int | None = None, force: bool = False) -> dict:
        """Register p_goal: 'current' = the measured TCP pose now; 'auto' = scripted
        guided insertion, then the seated pose. Returns the GoalRecord and its error.

        'current' needs the plug seated in the socket (a goal above the hole would label
        every later frame wrongly); force=True registers it anyway, marked `seated: false`
        in the answer and (as `inserted: false`) in the goal file, with a warning."""
        from data.goal import register_auto, register_current

        if not isinstance(force, bool):
            raise BadRequest("force must be true or false")
        if mode == "current":
            g = register_current(self.wc)
            if not g.inserted and not force:
                dz = (float(self.wc.tcp_pose()[2]) - float(self.wc.goal_true()[2])) * 1000.0
                raise Conflict(f"The plug is not seated in the socket (the TCP is {dz:.1f} mm above the seated "
                               "height), so this pose is not a goal. Mate plug and socket first (Teleop), use "
                               "Register goal (auto), or register anyway (force: true) to keep an unseated goal.")
        elif mode == "auto":
            rng = np.random.default_rng(self.scene_seed if seed is None else seed)
            self._stop_motion()
            try:
                g = register_auto(self.wc, rng)
            except RuntimeError as e:
                raise Conflict(str(e)) from None
            self.wc.divergences.clear()
            self._move_listeners()
        else:
            raise BadRequest(f"mode must be 'current' or 'auto', got {mode!r}")
        self.goal = g
        g.save(self.store.goal_path(self.spec.name))
        out = goal_dict(g)
        if not g.inserted:
            out["warning"] = "registered anyway: the plug was not seated, labels use this unseated pose"
        return out

    def _stop_motion(self) -> None:
        self.mode = "idle"
        self.target = None

    # ------------------------------------------------------------- teleop
    def _clamp(self, pose: np.ndarray) -> tuple[np.ndarray, bool]:
        lim = self.limits
        out = pose.copy()
        for i, k in enumerate(("x", "y", "z", "yaw")):
            out[i] = min(max(out[i], lim[k][0]), lim[k][1])
        return out, bool(np.any(np.abs(out - pose) > 1e-12))

    def _op_teleop_target(self, pose, speed: float | None = None, source: str = "api") -> dict:
        """Move the TCP towards pose (x, y, z, psi) m / rad at `speed` m/s (IK, bounded).
        source: who sent it ("gizmo" for a drag of the page's gizmo; any other source makes
        the page snap its gizmo to the measured TCP while the arm moves)."""
        if not isinstance(source, str) or not source or len(source) > 32:
            raise BadRequest("source must be a short name (gizmo, typed, jog, panel, api)")
        p = np.array([finite(v, f"pose[{i}]") for i, v in enumerate(pose)], dtype=float)
        if p.shape != (4,):
            raise BadRequest("pose must be 4 numbers (x, y, z, psi) in m / rad")
        if speed is not None:
            self.speed = finite(speed, "speed", 0.001, MAX_TELEOP_SPEED)
        p, clamped = self._clamp(p)
        # Keep yaw continuous with the command (no 2*pi jumps through the IK).
        cur = self.wc.p_cmd[3]
        p[3] = cur + math.remainder(p[3] - cur, 2 * math.pi)
        p, _ = self._clamp(p)
        self.target = p
        self.mode = "teleop"
        self.target_source = source
        if source == "gizmo":
            self._gizmo_cmd_at, self._gizmo_settled = time.monotonic(), False
        else:
            self._gizmo_sync_at = 0.0          # snap the gizmo now, and while the arm moves
        return {"target": p.tolist(), "clamped": clamped, "speed": self.speed}

    def _op_teleop_stop(self) -> dict:
        """Emergency stop (any client, any time): hold the measured pose, drop the target,
        abort a running insertion (it ends as 'aborted' on its next control tick)."""
        if self.rollout is not None:
            self._abort = True          # the insertion ends itself and resets the mode
            return {"tcp_pose": self.wc.tcp_pose().tolist(), "run": "stopping"}
        self._stop_motion()
        self.wc.p_cmd = self.wc.tcp_pose()
        self._move_listeners()
        return {"tcp_pose": self.wc.tcp_pose().tolist()}

    def _op_teleop_settings(self, speed: float | None = None, limits: dict | None = None) -> dict:
        if speed is not None:
            self.speed = finite(speed, "speed", 0.001, MAX_TELEOP_SPEED)
        if limits is not None:
            if not isinstance(limits, dict):
                raise BadRequest("limits must be an object {x|y|z|yaw: [lo, hi]}")
            new = dict(self.limits)
            for k, v in limits.items():
                if k not in DEFAULT_LIMITS:
                    raise BadRequest(f"unknown limit {k!r}; use x, y, z, yaw")
                if not isinstance(v, (list, tuple)) or len(v) != 2:
                    raise BadRequest(f"limits.{k} must be [lo, hi]")
                dlo, dhi = DEFAULT_LIMITS[k]
                lo = finite(v[0], f"limits.{k}[0]", dlo, dhi)
                hi = finite(v[1], f"limits.{k}[1]", dlo, dhi)
                if lo > hi:
                    raise BadRequest(f"limits.{k}: lo > hi")
                new[k] = (lo, hi)
            self.limits = new
        return {"speed": self.speed, "limits": {k: list(v) for k, v in self.limits.items()}}

    # ---------------------------------------------------------- recording
    def _op_rec_start(self, dataset: str | None = None, tags: list | None = None) -> dict:
        """Start a wiggle episode recorded from the teleop stream (needs a goal)."""
        from data.collect import CollectConfig, Collector

        if self.recorder is not None:
            raise Conflict("already recording")
        if self.goal is None:
            raise Conflict("register a goal first: recordings are labelled against it")
        name = check_name(dataset or self.spec.name, "dataset")
        tags = list(tags or [])
        for t in tags:
            if not isinstance(t, str) or not t.strip() or len(t) > 64:
                raise BadRequest(f"tags must be non-empty strings (<= 64 chars), got {t!r}")
        out = self.store.dataset_dir(name, create=True)
        # One recording is one episode (its success label belongs to the whole attempt),
        # not 30-s files as for the sweeps.
        cfg = CollectConfig(tags=["teleop", *tags], episode_samples=10**7)
        self.recorder = Collector(self.wc, out, "wiggle", self.goal, seed=self.scene_seed, cfg=cfg)
        self.recorder.resync()
        self.rec = {"active": True, "dataset": name, "samples": 0, "started_wall": time.time(),
                    "started_sim": float(self.wc.data.time), "rate_hz_sim": 0.0, "rate_hz_wall": 0.0,
                    "files": []}
        return dict(self.rec)

    def _rec_sample(self) -> None:
        r, c = self.rec, self.recorder
        r["samples"] = c.samples
        sim_el = float(self.wc.data.time) - r["started_sim"]
        wall_el = time.time() - r["started_wall"]
        r["rate_hz_sim"] = round(c.samples / sim_el, 2) if sim_el > 0 else 0.0
        r["rate_hz_wall"] = round(c.samples / wall_el, 2) if wall_el > 0 else 0.0

    def _rec_stop(self) -> dict:
        c = self.recorder
        c.close()
        self.recorder = None
        out = dict(self.rec, active=False, files=[Path(f).name for f in c.files], samples=c.samples)
        self.rec = out
        return out

    def _op_rec_stop(self) -> dict:
        if self.recorder is None:
            raise Conflict("not recording")
        return self._rec_stop()

    # ------------------------------------------------------------- policy
    def _start_policy_load(self, name_or_path: str | None, initial: bool = False) -> None:
        from studio.store import GENERALIST

        if name_or_path is None:
            if not GENERALIST.is_file():
                return
            name, path = "generalist", GENERALIST
        elif Path(name_or_path).suffix in (".safetensors", ".json") or "/" in name_or_path:
            path = Path(name_or_path).resolve()
            name = Path(name_or_path).stem.replace(".", "-").lower()[:64] or "checkpoint"
            self.store.extra_checkpoints[name] = path
        else:
            name, path = name_or_path, self.store.checkpoint_path(name_or_path)
        self.policy = {"name": name, "state": "loading", "error": None}

        def load():
            try:
                from policy.checkpoint import load_checkpoint
                from policy.rollout import PolicyPredictor

                pol, meta = load_checkpoint(path)
                pred = PolicyPredictor(pol, seed=0)
                info = {"image_size": pol.cfg.image_size, "head": pol.cfg.head,
                        "n_samples": pol.cfg.n_samples, "created_utc": meta.get("created_utc")}
                self.submit("policy_ready", name=name, predictor=pred, info=info)
            except Exception as e:       # reported in the state; the studio runs without a policy
                self.submit("policy_ready", name=name, predictor=None, info={"error": f"{type(e).__name__}: {e}"})

        threading.Thread(target=load, name="studio-policy-load", daemon=True).start()

    def _op_policy_ready(self, name, predictor, info) -> dict:
        self._predictor = predictor
        if predictor is None:
            self.policy = {"name": name, "state": "error", "error": info.get("error")}
            return dict(self.policy)
        self.policy = {"name": name, "state": "ready", "error": None, **info, "camera": predictor.camera}
        if predictor.camera != self.wc.cfg.camera():
            # A policy only makes sense on the views it was trained on: rebuild the same
            # scene with its cameras (between insertions; during one, at the next scene).
            self.camera = dict(predictor.camera)
            if self.rollout is None:
                self._build(self.spec, self.scene_seed)
        return dict(self.policy)

    def _op_load_policy(self, checkpoint: str) -> dict:
        self.store.checkpoint_path(checkpoint)       # 4xx now if unknown
        self._start_policy_load(checkpoint)
        return dict(self.policy)

    # ------------------------------------------------------------ control
    def _op_take_control(self, client: str) -> dict:
        self._driver = (client, time.monotonic())
        return {"driver": client}

    def _op_release_control(self, client: str) -> dict:
        if self._driver is not None and self._driver[0] == client:
            self._driver = None
        return {"driver": None if self._driver is None else self._driver[0]}

    # ------------------------------------------------------------ rollout
    def _op_insert(self, controller: str = "c2f", seed: int | None = None, random_start: bool = True,
                   speed: float = 2.0, n_samples: int | None = None, max_iters: int = 40) -> dict:
        """Start an insertion attempt from the current scene (SPEC §6 controller).

        random_start: teleport to a start drawn from the evaluation region (SPEC §7);
        else start from the current pose. speed: pacing in x real time (0 = as fast as
        possible). The scene (socket) is not re-randomised, so the goal stays valid."""
        from policy.rollout import CONTROLLERS, RolloutConfig

        if self.rollout is not None:
            raise Conflict("An insertion is already running; wait for it to end or press Stop insertion.")
        if controller not in CONTROLLERS:
            raise BadRequest(f"controller must be one of {CONTROLLERS}, got {controller!r}")
        if controller != "oracle" and self._predictor is None:
            st = self.policy["state"]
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
        if self.recorder is not None:
            self._rec_stop()
        pred = self._predictor if controller != "oracle" else None
        if pred is not None:
            pred.n_samples = n_samples
        from studio.rollout_live import LiveRollout

        start = None if random_start else self.wc.tcp_pose()
        self.rollout = LiveRollout(self.wc, pred, RolloutConfig(controller=controller, max_iters=max_iters),
                                   seed=seed, randomize=False, start=start, hook=self._rollout_hook)
        self._abort = False
        self.mode = "rollout"
        self.target = None
        self.run = {"status": "running", "controller": controller, "seed": seed, "speed": speed,
                    "started": time.time(), "ticks": [], "summary": None,
                    "_t0_wall": time.perf_counter(), "_t0_sim": float(self.wc.data.time)}
        for ls in self.listeners:
            self._notify(ls, "on_run_start", self.run)
        return {"status": "running", "controller": controller, "seed": seed}

    def _op_run_stop(self) -> dict:
        if self.rollout is None:
            return {"status": self.run["status"]}
        self._abort = True
        return {"status": "stopping"}

    def _rollout_hook(self) -> None:
        """Called by the rollout on every control tick: pace, publish, answer commands."""
        r = self.run
        if r["speed"] > 0:
            ahead = (float(self.wc.data.time) - r["_t0_sim"]) / r["speed"] - (time.perf_counter() - r["_t0_wall"])
            while ahead > 0.002 and not self._abort:
                self._drain(min(ahead, 0.02))
                ahead = (float(self.wc.data.time) - r["_t0_sim"]) / r["speed"] - (time.perf_counter() - r["_t0_wall"])
        else:
            self._drain(0.0)
        self._publish()
        if self._abort or self._stop.is_set():
            raise _Abort()

    def _rollout_step(self) -> None:
        from dataclasses import asdict

        ro = self.rollout
        status = None
        try:
            if self._abort:               # stopped between two controller iterations
                raise _Abort()
            tick = ro.iterate()
            td = asdict(tick)
            self.run["ticks"].append(td)
            for ls in self.listeners:
                self._notify(ls, "on_tick", td)
            if ro.done:
                status = "success" if ro.success else "failure"
        except _Abort:
            status = "aborted"
        except Exception as e:
            log.exception("insertion failed")
            status = "error"
            self.run["error"] = f"{type(e).__name__}: {e}"
        if status is not None:
            self.run["status"] = status
            self.run["summary"] = ro.summary()
            self.run["finished"] = time.time()
            self.last_rollout, self.rollout = ro, None
            self.mode = "idle"
            self.wc.p_cmd = self.wc.tcp_pose()
            self.wc.divergences.clear()
            self._move_listeners()
            for ls in self.listeners:
                self._notify(ls, "on_run_end", self.run)
        self._publish(force=True)

    # ------------------------------------------------------- job support
    def _op_snapshot_scene(self) -> dict:
        """Everything a job needs to rebuild this scene on its own Workcell."""
        wc, m, d = self.wc, self.wc.model, self.wc.data
        return {"object": self.spec.name, "object_toml": self.spec.source, "object_path": self.spec.path,
                "split": self.spec.split, "seed": self.scene_seed, "workcell_cfg": wc.cfg.to_dict(),
                "socket_pose": wc.socket_pose.tolist(), "mocap_pos": d.mocap_pos.copy(),
                "mocap_quat": d.mocap_quat.copy(), "n_distractors": wc.n_distractors,
                "geom_rgba": m.geom_rgba.copy(), "mat_rgba": m.mat_rgba.copy(),
                "mat_texrepeat": m.mat_texrepeat.copy(), "light_diffuse": m.light_diffuse.copy(),
                "light_pos": m.light_pos.copy(), "light_dir": m.light_dir.copy(),
                "goal": None if self.goal is None else self.goal.to_dict(),
                "tcp_pose": wc.tcp_pose().tolist()}

