"""Data collection (SPEC §4): automated free-space sweeps and close-contact wiggle.

Every captured frame is labelled by geometry alone: the episode stores the measured TCP
pose and the registered goal; Δp is derived when reading. Capture runs at a fixed rate of
*simulated* time (10-15 Hz) while the arm really moves, so the images show motion exactly
as a real wrist camera would see it.

`Collector` is the one capture loop: it takes one operator/automation target per control
tick (from the sweep planner, the scripted wiggle operator, or the browser's drag gizmo)
and writes samples to rolling MCAP episodes. `collect_sweep` and `collect_wiggle` are jobs:
seeded, with progress and cancel.
"""
from __future__ import annotations

import math
import threading
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Callable, Iterator

import numpy as np

from data.episode import EpisodeWriter, encode_jpeg
from data.goal import GoalRecord
from data.sample import EpisodeMeta, Sample
from sim.regions import SweepBox, WiggleRegion
from sim.workcell import Workcell

Progress = Callable[[int, int, dict], None]


class Cancelled(Exception):
    """A collection job was cancelled; what was captured so far is kept."""


@dataclass
class CollectConfig:
    hz: float = 15.0                   # capture rate, simulated time
    episode_samples: int = 450         # samples per MCAP file (30 s at 15 Hz)
    shuffle_every: int = 8             # sweep targets between distractor reshuffles
    shuffle_appearance: bool = False   # also re-draw lights / table colour at each reshuffle
    jpeg_quality: int = 90
    sweep_speed: float = 0.15          # m/s between sweep targets
    sweep_ctrl_dt: float = 0.02        # s; free space needs no 100 Hz command updates
    wiggle_speed: float = 0.05         # m/s for the scripted wiggle operator
    # Rubbing gestures aim at |offset| = 0.9 * region * u**wiggle_rub_power, u ~ U(0, 1):
    # 2 (default) keeps most of them within 2 mm of the hole; 1 spreads them evenly out to
    # 9 mm, i.e. more frames of a plug resting on the top face well off the hole.
    wiggle_rub_power: float = 2.0
    wiggle_lift_to_move: bool = False  # lift over the top face before an off-hole gesture
    clear_margin_m: float = 0.006      # sweep keep-out around the socket and distractors
    tags: list[str] = field(default_factory=list)

    def __post_init__(self):
        if not 1.0 <= float(self.hz) <= 60.0:
            raise ValueError(f"hz must be within 1..60 Hz of simulated time, got {self.hz}")
        if int(self.episode_samples) < 1:
            raise ValueError(f"episode_samples must be >= 1, got {self.episode_samples}")
        if not 0.25 <= float(self.wiggle_rub_power) <= 4.0:
            raise ValueError(f"wiggle_rub_power must be within 0.25..4, got {self.wiggle_rub_power}")


class Collector:
    """Drive the workcell one control tick at a time and capture at cfg.hz (sim time).

    Samples go to rolling episode files `DIR/{object}_{kind}_{seed}_{k:04d}.mcap`, each
    at most cfg.episode_samples long. `accept(sample)` may veto a frame (e.g. the sweep
    drops frames in contact, the wiggle frames outside its region).
    """

    def __init__(self, wc: Workcell, out_dir: str | Path, kind: str, goal: GoalRecord, *,
                 seed: int, cfg: CollectConfig | None = None,
                 accept: Callable[[Sample], bool] | None = None):
        self.wc, self.kind, self.goal, self.seed = wc, kind, goal, seed
        self.cfg = cfg or CollectConfig()
        self.out_dir = Path(out_dir)
        if self.out_dir.exists() and not self.out_dir.is_dir():
            raise NotADirectoryError(f"dataset path {self.out_dir} exists and is not a directory")
        self.out_dir.mkdir(parents=True, exist_ok=True)
        self.accept = accept
        self.period = 1.0 / float(self.cfg.hz)
        self.t_next = float(wc.data.time)
        self.samples = 0
        self.rejected = 0
        self.files: list[str] = []
        self._writer: EpisodeWriter | None = None
        self._ep_index = 0
        self.size = wc.cfg.image_size

    # ------------------------------------------------------------------ episodes
    def _open(self) -> EpisodeWriter:
        spec = self.wc.spec
        meta = EpisodeMeta(
            object_name=spec.name, object_toml=spec.source, symmetry=spec.symmetry,
            kind=self.kind, split=spec.split, p_goal=self.goal.p_goal,
            T_world_socket=[float(x) for x in self.wc.socket_pose], seed=int(self.seed),
            hz=float(self.cfg.hz), image_size=(self.size, self.size),
            config={"workcell": self.wc.cfg.to_dict(), "collect": asdict(self.cfg),
                    "goal": self.goal.to_dict(), "scene": dict(self.wc.scene_extras)},
            tags=list(self.cfg.tags))
        name = f"{spec.name}_{self.kind}_s{self.seed}_{self._ep_index:04d}.mcap"
        self._ep_index += 1
        path = self.out_dir / name
        while path.exists() or path.with_name(path.name + ".partial").exists():
            name = f"{spec.name}_{self.kind}_s{self.seed}_{self._ep_index:04d}.mcap"
            self._ep_index += 1
            path = self.out_dir / name
        w = EpisodeWriter(path, meta, jpeg_quality=self.cfg.jpeg_quality)
        self.files.append(str(path))
        return w

    def close(self) -> None:
        if self._writer is not None:
            self._writer.close()
            self._writer = None

    # -------------------------------------------------------------------- capture
    def capture_due(self) -> bool:
        return self.wc.data.time + 1e-9 >= self.t_next

    def capture(self, contact: bool) -> bool:
        """Render both views now and write a sample (unless vetoed). Returns True if kept."""
        t = float(self.wc.data.time)
        # Keep the schedule on the nominal grid even if a tick overshot it.
        self.t_next += self.period * max(1, math.floor((t - self.t_next) / self.period) + 1)
        a, b = self.wc.render()
        s = Sample(t_sim=t, T_world_tcp=self.wc.tcp_pose(), images=(a, b), contact=bool(contact))
        if self.accept is not None and not self.accept(s):
            self.rejected += 1
            return False
        s.jpegs = (encode_jpeg(a, self.cfg.jpeg_quality), encode_jpeg(b, self.cfg.jpeg_quality))
        if self._writer is None:
            self._writer = self._open()
        self._writer.add(s)
        self.samples += 1
        if self._writer.n_samples >= self.cfg.episode_samples:
            self.close()
        return True

    def step(self, target: np.ndarray, *, max_lin_speed: float | None = None,
             ctrl_dt: float | None = None) -> bool:
        """One control tick towards target; capture if a frame is due. True if captured.

        A tick that would overshoot the next capture time is shortened to end on it (to
        the physics step), so frames sit on the nominal grid within one 2 ms step."""
        captured = False
        if self.capture_due():      # a frame due now is taken before moving on
            captured = self.capture(self.wc.in_contact())
        dt = self.wc.cfg.ctrl_dt if ctrl_dt is None else ctrl_dt
        rem = self.t_next - float(self.wc.data.time)
        ts = float(self.wc.model.opt.timestep)
        if 0.0 < rem < dt - 1e-9:
            dt = max(ts, math.ceil(rem / ts - 1e-6) * ts)
        self.wc.step(target, max_lin_speed=max_lin_speed, ctrl_dt=dt)
        return captured

    def resync(self) -> None:
        """Restart the capture clock now (after a teleport / reset between episodes)."""
        self.t_next = float(self.wc.data.time)


# ------------------------------------------------------------------------- sweep
class FreeSpace:
    """Analytic keep-out test for sweep poses: the plug footprint (a circle) against the
    socket block and the distractors, whenever the tip is lower than their tops."""

    def __init__(self, wc: Workcell, margin: float):
        self.wc = wc
        self.margin = margin
        self.r_plug = max(np.hypot(*wc.hole_mm.exterior.xy).max() / 1000.0, 0.005)
        self.refresh()

    def refresh(self) -> None:
        wc = self.wc
        m, d = wc.model, wc.data
        self.obstacles = []
        for k, g in enumerate(wc.ids.distractor_geoms[: wc.n_distractors]):
            top = float(d.geom_xpos[g][2] + m.geom_rbound[g])
            self.obstacles.append((d.geom_xpos[g][:2].copy(), float(m.geom_rbound[g]), top))
        s = wc.socket_pose
        self.sock = s
        self.half = np.array(wc.spec.socket.outer_mm[:2]) / 2000.0

    def free(self, p: np.ndarray) -> bool:
        r = self.r_plug + self.margin
        s = self.sock
        if p[2] < s[2] + self.margin:
            c, sn = math.cos(s[3]), math.sin(s[3])
            dx, dy = p[0] - s[0], p[1] - s[1]
            lx, ly = c * dx + sn * dy, -sn * dx + c * dy
            if abs(lx) < self.half[0] + r and abs(ly) < self.half[1] + r:
                return False
        for xy, rad, top in self.obstacles:
            if p[2] < top + self.margin and np.hypot(p[0] - xy[0], p[1] - xy[1]) < rad + r:
                return False
        return p[2] > 0.004 + self.margin  # never scrape the table

    def path_free(self, a: np.ndarray, b: np.ndarray, step: float = 0.004) -> bool:
        n = max(2, int(np.linalg.norm(b[:3] - a[:3]) / step) + 1)
        return all(self.free(a + (b - a) * t) for t in np.linspace(0.0, 1.0, n))


def sweep_waypoints(fs: FreeSpace, p_from: np.ndarray, p_to: np.ndarray, z_safe: float) -> list[np.ndarray] | None:
    """A collision-free path: straight if free, else up / over / down through z_safe."""
    if fs.path_free(p_from, p_to):
        return [p_to]
    up = p_from.copy()
    up[2] = max(z_safe, p_from[2])
    over = p_to.copy()
    over[2] = up[2]
    if fs.path_free(p_from, up) and fs.path_free(up, over) and fs.path_free(over, p_to):
        return [up, over, p_to]
    return None


def collect_sweep(wc: Workcell, out_dir: str | Path, n_samples: int, goal: GoalRecord, *,
                  seed: int = 0, cfg: CollectConfig | None = None, box: SweepBox | None = None,
                  progress: Progress | None = None, cancel: threading.Event | None = None) -> dict:
    """Automated free-space sweep: random collision-free targets in the box around the goal,
    real arm motion between them, capture at cfg.hz, distractors reshuffled now and then.
    Frames in contact (none expected) are dropped and counted."""
    cfg = cfg or CollectConfig()
    box = box or SweepBox()
    rng = np.random.default_rng(seed)
    g = np.asarray(goal.p_goal, dtype=float)
    fs = FreeSpace(wc, cfg.clear_margin_m)
    z_safe = float(wc.socket_pose[2] + 0.05)
    col = Collector(wc, out_dir, "sweep", goal, seed=seed, cfg=cfg, accept=lambda s: not s.contact)

    def draw_free() -> np.ndarray:
        for _ in range(200):
            p = box.sample(g, rng)
            if fs.free(p):
                return p
        raise RuntimeError("no collision-free pose found in the sweep box")

    wc.teleport(draw_free())
    col.resync()
    targets = 0
    no_path = 0
    try:
        while col.samples < n_samples:
            if cancel is not None and cancel.is_set():
                raise Cancelled()
            if targets % cfg.shuffle_every == cfg.shuffle_every - 1:
                if cfg.shuffle_appearance:      # lights and table change; the socket stays put
                    wc.randomize_appearance(rng)
                for _ in range(10):
                    wc.shuffle_distractors(rng)
                    fs.refresh()
                    if fs.free(wc.tcp_pose()):
                        break
            target = draw_free()
            here = wc.tcp_pose()
            path = sweep_waypoints(fs, here, target, z_safe)
            if path is None:
                no_path += 1
                if no_path < 20:
                    continue
                # Boxed in (a reshuffle dropped a distractor next to the plug): straight up
                # is always clear, and from there every target is reachable.
                up = here.copy()
                up[2] = max(z_safe, here[2])
                path = [up]
            no_path = 0
            targets += 1
            for wp in path:
                t0 = wc.data.time
                while col.samples < n_samples and wc.data.time - t0 < 4.0:
                    col.step(wp, max_lin_speed=cfg.sweep_speed, ctrl_dt=cfg.sweep_ctrl_dt)
                    e = wp - wc.p_cmd
                    if np.linalg.norm(e[:3]) < 1e-4 and abs(e[3]) < 1e-3:
                        break
                if progress is not None:
                    progress(col.samples, n_samples, {"targets": targets})
    except Cancelled:
        pass
    finally:
        col.close()
    return {"kind": "sweep", "samples": col.samples, "targets": targets,
            "rejected_in_contact": col.rejected, "files": col.files,
            "cancelled": bool(cancel is not None and cancel.is_set()),
            "sim_time_s": round(col.samples / cfg.hz, 2), "divergences": len(wc.divergences)}


class BackgroundSweep:
    """`collect_sweep` in a spawned process of its own, so that the caller's other work (in
    fine-tuning: the wiggle, the policy's first rollouts and the before-evaluation) runs on
    another core meanwhile. The process imports MuJoCo, not torch (about 0.4 s to start),
    builds its own Workcell of `spec` with `wc_cfg` and `wc_seed`, randomises the scene with
    `default_rng(scene_seed)` as the caller did before registering its goal, and refuses to
    collect unless its socket then stands at `socket_pose` (world, m / rad, (4,)).

    `samples` is the count so far; `result(...)` waits, forwarding progress and a cancel
    (the process keeps what it captured, as `collect_sweep` does), and returns
    `collect_sweep`'s dict or raises RuntimeError naming why the process failed.
    """

    def __init__(self, spec, wc_cfg, wc_seed: int, scene_seed: int, socket_pose, out_dir: str | Path,
                 n_samples: int, goal: GoalRecord, *, seed: int, cfg: CollectConfig):
        import multiprocessing as mp

        if mp.current_process().daemon:
            raise RuntimeError("BackgroundSweep: a daemonic process (a studio job's) may not start one of its own; "
                               "collect in turn there (FinetuneConfig.parallel_collect = False)")
        ctx = mp.get_context("spawn")          # never fork a process that may hold threads
        self.n_samples = int(n_samples)
        self._done = ctx.Value("i", 0)
        self._cancel = ctx.Event()
        self._out = ctx.Queue()
        self._proc = ctx.Process(
            target=_background_sweep_main, daemon=True, name="studio-sweep",
            args=(spec, wc_cfg.to_dict(), int(wc_seed), int(scene_seed),
                  [float(x) for x in socket_pose], str(out_dir), self.n_samples, goal.to_dict(), int(seed),
                  asdict(cfg), self._done, self._cancel, self._out))
        self._proc.start()

    @property
    def samples(self) -> int:
        return int(self._done.value)

    def result(self, *, cancel: threading.Event | None = None, progress: Progress | None = None,
               poll_s: float = 0.2) -> dict:
        import queue

        while True:
            if cancel is not None and cancel.is_set():
                self._cancel.set()
            try:
                kind, value = self._out.get(timeout=poll_s)
                break
            except queue.Empty:
                if progress is not None:
                    progress(self.samples, self.n_samples, {})
                if not self._proc.is_alive():
                    try:                       # it may have answered just before it ended
                        kind, value = self._out.get(timeout=1.0)
                        break
                    except queue.Empty:
                        raise RuntimeError(f"the sweep collection process ended with exit code "
                                           f"{self._proc.exitcode} and no result") from None
        self._proc.join(timeout=10)
        if kind == "error":
            raise RuntimeError(f"the sweep collection process failed: {value}")
        return value

    def close(self) -> None:
        """Stop the process if it still runs (what it wrote so far stays)."""
        if self._proc.is_alive():
            self._cancel.set()
            self._proc.join(timeout=10)
            if self._proc.is_alive():
                self._proc.kill()
                self._proc.join(timeout=5)


def _background_sweep_main(spec, wc_cfg: dict, wc_seed: int, scene_seed: int, socket_pose: list,
                           out_dir: str, n_samples: int, goal: dict, seed: int, cfg: dict,
                           done, cancel, out) -> None:
    try:
        from sim.scene import WorkcellConfig

        wc = Workcell(spec, WorkcellConfig.from_dict(wc_cfg), seed=wc_seed)
        wc.randomize(np.random.default_rng(scene_seed))
        if not np.allclose(wc.socket_pose, socket_pose, atol=1e-9):
            raise RuntimeError(f"the scene of seed {scene_seed} puts the socket at {wc.socket_pose.tolist()}, "
                               f"not at the caller's {socket_pose}")

        def prog(d: int, tot: int, info: dict) -> None:
            done.value = int(d)

        r = collect_sweep(wc, out_dir, n_samples, GoalRecord(**goal), seed=seed, cfg=CollectConfig(**cfg),
                          progress=prog, cancel=cancel)
        done.value = int(r["samples"])
        out.put(("result", r))
    except BaseException as e:  # noqa: BLE001 - reported to the caller, who raises it
        out.put(("error", f"{type(e).__name__}: {e}"))


# ------------------------------------------------------------------------ wiggle
def scripted_wiggle(goal: np.ndarray, top_z: float, depth: float, rng: np.random.Generator,
                    region: WiggleRegion | None = None, rub_power: float = 2.0,
                    lift_to_move: bool = False, symmetry: int = 1) -> Iterator[np.ndarray]:
    """An endless stream of erratic operator targets near the goal, one per control tick.

    Gestures of 0.2-1.0 s each aim at a random offset (|offset| ~ 1 cm * u^rub_power:
    mostly small at the default 2),
    with jitter, and at a height from just touching the socket top down into the hole,
    so the plug rubs, slides on the chamfer, drops in and gets pulled out again.
    lift_to_move: a pressing gesture aimed off the hole first lifts the plug 3 mm over the
    top face and moves there (0.35 s). Without it a plug that has dropped into the hole
    stays in it, pressed against the wall, through every later rubbing gesture until one
    of the occasional lifting ones: 80 % of the frames lie within 3 mm of the axis, and few
    show the plug resting on the top face well off the hole.
    symmetry: the plug's order n; a round plug (0) goes in at any yaw, so every gesture,
    the ones into the hole too, takes a yaw offset uniform within +-region.round_yaw_rad.
    """
    region = region or WiggleRegion()
    g = np.asarray(goal, dtype=float)
    while True:
        # A third of the gestures aim (nearly) at the hole and go in; the rest rub around it.
        near = rng.uniform() < 0.35
        r = 0.0005 * rng.uniform(0, 1) ** 2 if near else region.xy_m * 0.9 * rng.uniform(0, 1) ** rub_power
        a = rng.uniform(-math.pi, math.pi)
        off = np.array([r * math.cos(a), r * math.sin(a)])
        if symmetry == 0:
            yaw = rng.uniform(-region.round_yaw_rad, region.round_yaw_rad)
        else:
            yaw = rng.normal(0.0, math.radians(0.5)) if near else rng.uniform(-region.yaw_rad, region.yaw_rad)
        # Mostly pressing down (on the top face, on the chamfer, or to the hole floor);
        # now and then lifting clear so the plug comes out and is pushed in again.
        z = top_z + rng.uniform(0.001, 0.004) if rng.uniform() < 0.15 else top_z - rng.uniform(0.1, 1.2) * depth
        n = int(rng.uniform(0.2, 1.0) / 0.01)
        if lift_to_move and not near and z < top_z:
            for _ in range(35):
                yield np.array([g[0] + off[0], g[1] + off[1], top_z + 0.003, g[3] + yaw])
        f = rng.uniform(3, 8)
        ph = rng.uniform(0, 2 * math.pi, size=3)
        amp = rng.uniform(0.0005, 0.0025)
        for k in range(n):
            t = k * 0.01
            jit = amp * np.array([math.sin(2 * math.pi * f * t + ph[0]), math.sin(2 * math.pi * 1.3 * f * t + ph[1])])
            xy = np.clip(off + jit, -region.xy_m * 0.9, region.xy_m * 0.9)
            yield np.array([g[0] + xy[0], g[1] + xy[1], z, g[3] + yaw + 0.02 * math.sin(2 * math.pi * f * t + ph[2])])


def in_wiggle_region(sample: Sample, goal: np.ndarray, top_z: float, region: WiggleRegion) -> bool:
    p = sample.T_world_tcp
    return (abs(p[0] - goal[0]) <= region.xy_m and abs(p[1] - goal[1]) <= region.xy_m
            and p[2] <= top_z + 0.01)


def collect_wiggle(wc: Workcell, out_dir: str | Path, n_samples: int, goal: GoalRecord, *,
                   seed: int = 0, cfg: CollectConfig | None = None,
                   targets: Iterator[np.ndarray] | None = None,
                   progress: Progress | None = None, cancel: threading.Event | None = None) -> dict:
    """Close-contact wiggle: follow a stream of operator targets (scripted by default)
    within +-1 cm of the goal and capture at cfg.hz; frames outside the region are dropped."""
    cfg = cfg or CollectConfig()
    rng = np.random.default_rng(seed)
    g = np.asarray(goal.p_goal, dtype=float)
    region = WiggleRegion()
    top_z = float(wc.socket_pose[2])
    depth = wc.depth_m
    col = Collector(wc, out_dir, "wiggle", goal, seed=seed, cfg=cfg,
                    accept=lambda s: in_wiggle_region(s, g, top_z, region))
    start = g.copy()
    start[:2] += rng.uniform(-0.004, 0.004, size=2)
    start[2] = top_z + 0.004
    wc.teleport(start)
    col.resync()
    stream = targets if targets is not None else scripted_wiggle(g, top_z, depth, rng, region,
                                                                 rub_power=cfg.wiggle_rub_power,
                                                                 lift_to_move=cfg.wiggle_lift_to_move,
                                                                 symmetry=wc.symmetry)
    contact = 0
    ticks = 0
    try:
        for target in stream:
            if col.samples >= n_samples:
                break
            if cancel is not None and cancel.is_set():
                raise Cancelled()
            if col.step(target, max_lin_speed=cfg.wiggle_speed):
                contact += bool(wc.in_contact())
            ticks += 1
            if progress is not None and ticks % 50 == 0:
                progress(col.samples, n_samples, {})
    except Cancelled:
        pass
    finally:
        col.close()
    return {"kind": "wiggle", "samples": col.samples, "rejected_outside": col.rejected,
            "contact_fraction": round(contact / max(col.samples, 1), 3), "files": col.files,
            "cancelled": bool(cancel is not None and cancel.is_set()),
            "sim_time_s": round(ticks * wc.cfg.ctrl_dt, 2), "divergences": len(wc.divergences)}
