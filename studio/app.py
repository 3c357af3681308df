"""StudioApp: the one simulation thread that owns the live Workcell, and its command queue.

Every front end — the browser panels (viser callbacks), the HTTP API and the CLI —
calls `StudioApp.submit(op, client, **args)`, which puts a `Command` on one queue and
returns a `concurrent.futures.Future`. The commands themselves live by concern in
``studio.ops_scene``, ``ops_teleop``, ``ops_record``, ``ops_run`` and ``ops_dataset``
(each an ``OPS`` table of `studio.command.CommandSpec`); this module is the loop, the
queue, the one gate every command passes, building the scene and publishing it. Only the sim thread (``studio-sim``) executes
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

import hmac
import logging
import queue
import secrets
import threading
import time
from concurrent.futures import Future
from dataclasses import dataclass
from typing import Any

import numpy as np

from studio import ops_dataset, ops_record, ops_run, ops_scene, ops_teleop
from studio.command import Command, CommandSpec, read_only
from studio.errors import BadRequest, Conflict, NotFound, StudioError
from studio.ops_scene import goal_dict
from studio.ops_teleop import DEFAULT_JOG_STEP_MM, DEFAULT_LIMITS, MAX_TELEOP_SPEED
from studio.store import Store

__all__ = ["DEFAULT_LIMITS", "MAX_TELEOP_SPEED", "Command", "StudioApp", "StudioConfig", "goal_dict"]

log = logging.getLogger(__name__)

CONTROL_IDLE_S = 20.0        # a driver that sent nothing this long loses control
#: The command tables, one module per concern; dataset commands only touch files.
OP_MODULES = (ops_scene, ops_teleop, ops_record, ops_run)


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


class StudioApp:
    """The studio's state owner. Create, `start()`, then `submit` / `call` commands."""

    def __init__(self, cfg: StudioConfig, store: Store | None = None):
        from studio.jobs import JobManager

        self.cfg = cfg
        self.store = store or Store(cfg.data_dir)
        self.jobs = JobManager(self.store.root / "jobs")     # job.json per job: jobs outlive the server
        self.listeners: list[Any] = []
        self._q: queue.Queue[Command] = queue.Queue()
        self._ops: dict[str, CommandSpec] = {}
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
        self.jog_step_mm = DEFAULT_JOG_STEP_MM   # a jog's step when it names none (mm, or degrees for yaw)
        self._jog_keys: dict[str, str] = {}      # keyboard-box key -> browser client (issue_jog_key)
        self._jog_keys_lock = threading.Lock()
        self.limits = dict(DEFAULT_LIMITS)
        self.recorder = None             # data.collect.Collector | None
        self.rec: dict = {"active": False}
        self.relabel_undo: dict[str, list] = {}   # dataset -> [(episode id, previous override | None)]
        self.rollout = None
        self.last_rollout = None         # the ended LiveRollout (its views), for "save to rerun"
        self.run: dict = {"status": "idle", "ticks": []}
        self.aborting = False            # a stop was asked for the running insertion
        self.policy: dict = {"name": None, "state": "none", "error": None}
        self.predictor = None            # the loaded policy's predictor | None
        # The wrist cameras of the workcell; a loaded policy brings its own (see ops_run.policy_ready)
        self.camera: dict = {"image_size": cfg.image_size}
        self.driver: tuple[str, float] | None = None   # (client, last command monotonic s): the lease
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
        ops_run.start_policy_load(self, self.cfg.checkpoint)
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

    # ------------------------------------------------- keyboard-box keys
    def issue_jog_key(self, client: str) -> str:
        """A random key for browser client `client`'s keyboard box: a jog that carries it runs
        as that client (under its control lease). Only the page that client sees holds it, so
        an API caller cannot jog in a browser client's name."""
        key = secrets.token_urlsafe(18)
        with self._jog_keys_lock:
            self._jog_keys[key] = client
        return key

    def drop_jog_keys(self, client: str) -> None:
        """Forget `client`'s keyboard-box keys (it disconnected)."""
        with self._jog_keys_lock:
            for k in [k for k, c in self._jog_keys.items() if c == client]:
                del self._jog_keys[k]

    def client_for_jog_key(self, key: str) -> str | None:
        with self._jog_keys_lock:
            items = list(self._jog_keys.items())
        return next((c for k, c in items if hmac.compare_digest(k.encode(), key.encode())), None)

    def remove_listener(self, listener) -> None:
        """Detach `listener`: on the sim thread while it runs, so no hook of it runs after
        this returns (if the sim thread does not answer within 5 s, it is dropped from here,
        and a hook already under way may still finish)."""
        if self._thread.is_alive():
            try:
                self.call("detach", listener=listener, timeout=5.0)
                return
            except StudioError:      # the sim thread is busy or ending: no hook will run long
                pass
        if listener in self.listeners:
            self.listeners.remove(listener)

    def _op_detach(self, listener) -> dict:   # the `detach` command (remove_listener)
        if listener in self.listeners:
            self.listeners.remove(listener)
        return {}

    def _op_attach(self, listener) -> dict:   # the `attach` command (add_listener)
        self.listeners.append(listener)
        self._notify(listener, "on_workcell", self.wc)
        return {}

    # ============================================================ the sim thread
    def _run(self) -> None:
        self.sim_thread_id = threading.get_ident()
        try:
            spec = self._resolve_object_arg(self.cfg.object)
            self.build(spec, self.cfg.seed)
        except BaseException as e:      # reported to start()
            self._start_error = e
            self._ready.set()
            return
        self._ready.set()
        dt = self.wc.cfg.ctrl_dt
        next_tick = time.perf_counter()
        while not self._stop.is_set():
            self.drain(max(0.0, next_tick - time.perf_counter()))
            if self.rollout is not None:
                ops_run.rollout_step(self)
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
            self.publish()

    def drain(self, timeout: float) -> None:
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
            res = op.fn(self, **args)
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
    def _gate(self, cmd: Command, op: CommandSpec) -> None:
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
        d = self.driver
        if d is None or d[0] == client or now - d[1] > CONTROL_IDLE_S:
            self.driver = (client, now)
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

    def build(self, spec, seed: int) -> None:
        """A fresh Workcell for (object, seed): randomised scene, arm 8 cm above the hole."""
        from sim.scene import WorkcellConfig
        from sim.workcell import Workcell

        if self.recorder is not None:
            ops_record.stop_recording(self)
        wc = Workcell(spec, WorkcellConfig(**self.camera), seed=seed)
        if self.wc is not None:
            # health's sim clock (t_sim_total) never runs back when a new Workcell starts at 0
            self.stats["t_sim_done"] = self.stats.get("t_sim_done", 0.0) + float(self.wc.data.time)
            self.wc.close()
        self.wc, self.spec, self.scene_seed = wc, spec, int(seed)
        self.scene_info = wc.randomize(np.random.default_rng(seed))
        self.home()
        self._load_goal()
        self.notify_all("on_workcell", self.wc)
        self._refresh_snapshot()

    def home(self) -> None:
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

    def notify_all(self, name: str, *args) -> None:
        """Call listener method `name` on every listener (sim thread)."""
        for ls in self.listeners:
            self._notify(ls, name, *args)

    def move_listeners(self) -> None:
        """The arm moved by other means than the page's gizmo: listeners snap to the TCP."""
        self.notify_all("on_teleport", self.wc)

    def stop_motion(self) -> None:
        self.mode = "idle"
        self.target = None

    def abort_run(self) -> None:
        """Ask the running insertion to end ('aborted') at its next control tick."""
        self.aborting = True

    def stopping(self) -> bool:
        """The studio is shutting down."""
        return self._stop.is_set()

    def gizmo_dragged(self) -> None:
        """A target came from a gizmo drag: snap the gizmo back only once it has rested."""
        self._gizmo_cmd_at, self._gizmo_settled = time.monotonic(), False

    def gizmo_snap_soon(self) -> None:
        """A target came from elsewhere: snap the gizmo to the TCP now and while the arm moves."""
        self._gizmo_sync_at = 0.0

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
                    ops_record.on_sample(self)
            else:
                wc.step(tgt, max_lin_speed=self.speed)
        except SimulationDiverged as e:
            log.warning("live sim diverged (%s): homing the arm", e)
            self.stats["divergence_recoveries"] += 1
            wc.divergences.clear()
            self.home()
        except OSError as e:           # the disk filled up under a recording: end it, keep the sim alive
            if self.recorder is None:
                raise
            ops_record.on_write_error(self, e)
        self.stats["ticks"] += 1

    def publish(self, force: bool = False) -> None:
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
        self.notify_all("on_frame", self.wc, images)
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
                self.move_listeners()
        elif not self._gizmo_settled and (now - self._gizmo_cmd_at > 3.0 or (
                now - self._gizmo_cmd_at > 1.0 and np.allclose(self.wc.p_cmd, self.target, atol=1e-6))):
            self._gizmo_settled = True
            self.move_listeners()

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
        d = self.driver
        snap = {
            "object": self.spec.name, "symmetry": wc.symmetry, "seed": self.scene_seed,
            # what the loader changed in the object file (e.g. a symmetry raised to the profile's)
            "object_notes": list(self.spec.notes),
            "t_sim": round(float(wc.data.time), 4), "tcp_pose": [round(float(x), 6) for x in p],
            "p_cmd": [round(float(x), 6) for x in wc.p_cmd],
            "socket_pose": [round(float(x), 6) for x in wc.socket_pose],
            "goal_true": [round(float(x), 6) for x in wc.goal_true()],
            "contact": wc.in_contact(), "inserted": wc.success(),
            "n_distractors": wc.n_distractors, "mode": self.mode,
            "camera": wc.cfg.camera(),
            "target": None if self.target is None else [round(float(x), 6) for x in self.target],
            "target_source": self.target_source,
            # where a jog step or a gizmo drag starts from (studio.ops_teleop.jog_base)
            "jog_base": [round(float(x), 6) for x in ops_teleop.app_jog_base(self)],
            "jog_step_mm": self.jog_step_mm, "speed": self.speed, "limits": {k: list(v) for k, v in self.limits.items()},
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
        self._ops["state"] = read_only(StudioApp.snapshot)
        self._ops["attach"] = read_only(StudioApp._op_attach)
        self._ops["detach"] = read_only(StudioApp._op_detach)
        for mod in OP_MODULES:
            for name, spec in mod.OPS.items():
                if name in self._ops:
                    raise RuntimeError(f"command {name!r} is registered twice")
                self._ops[name] = spec
        for name, fn in ops_dataset.OPS.items():
            self._ops[name] = read_only(fn)
