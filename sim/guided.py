"""Scripted guided insertion using the simulator's ground truth (SPEC §4 headless goal
registration, issue 2 §5).

Start 2 cm above the true goal with up to ±1 mm and ±2° of error, then push down while
steering the commanded pose towards the true goal (an integral term removes the servo's
steady-state error under contact forces) and wiggling a little, until the plug is fully
seated or a time limit passes.
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

from sim.workcell import Workcell, integrate_xyyaw


@dataclass
class GuidedParams:
    start_height_m: float = 0.02
    start_xy_err_m: float = 0.001
    start_yaw_err_rad: float = math.radians(2.0)
    wiggle_xy_m: float = 0.0003       # amplitude of the lateral wiggle
    wiggle_yaw_rad: float = math.radians(0.2)
    wiggle_hz: float = 3.0
    push_m: float = 0.004             # commanded tip this far below the true goal
    descend_speed: float = 0.015      # m/s
    integral_gain: float = 6.0        # 1/s, on the horizontal and yaw error
    hover_m: float = 0.002            # wait this far above the mouth until aligned
    align_yaw_rad: float = math.radians(0.4)
    align_timeout_s: float = 2.0
    settle_s: float = 0.3             # stay seated this long before declaring success
    timeout_s: float = 6.0
    # Once seated: lift off the hole floor and let the integral term centre the plug in its
    # clearance with the wiggle stopped. Pressed down, the compliant arm leans the plug onto
    # a wall (measured: 0.47-0.53 mm off the axis on all 15 held-out objects at 0.5 mm
    # clearance); lifted and centred, 0.01-0.12 mm. The registered pose is the centred
    # x, y, yaw at the seated height (`GuidedResult.p_registered`).
    centre_lift_m: float = 0.001
    centre_s: float = 0.6
    reseat_s: float = 0.3
    reseat_push_m: float = 0.0005


@dataclass
class GuidedResult:
    inserted: bool
    depth_mm: float
    steps: int
    sim_time_s: float
    axis_error_mm: float
    p_final: list[float]
    start_error: list[float]
    divergences: int
    p_registered: list[float] | None = None   # (4,) centred x, y, yaw at the seated z

    def to_dict(self) -> dict:
        return asdict(self)


def _error(g: np.ndarray, p: np.ndarray) -> np.ndarray:
    """(3,) x, y, yaw error of the measured pose p against the goal g (m, m, rad)."""
    return np.array([g[0] - p[0], g[1] - p[1], g[3] - p[3]])


def guided_insertion(wc: Workcell, rng: np.random.Generator,
                     params: GuidedParams | None = None, on_tick=None) -> GuidedResult:
    """Run the scripted insertion in the current scene. on_tick(StepInfo) may observe it."""
    P = params or GuidedParams()
    g_true = wc.goal_true()
    err = np.array([rng.uniform(-1, 1) * P.start_xy_err_m, rng.uniform(-1, 1) * P.start_xy_err_m,
                    0.0, rng.uniform(-1, 1) * P.start_yaw_err_rad])
    start = g_true + err + np.array([0.0, 0.0, P.start_height_m, 0.0])
    wc.teleport(start)
    g = wc.goal_near(g_true, start[3])
    integ = np.zeros(3)                  # x, y, yaw corrections
    dt = wc.cfg.ctrl_dt
    t0 = wc.data.time
    steps = 0
    seated_since = None
    phase = rng.uniform(0, 2 * math.pi, size=3)
    z_cmd = start[2]
    divs0 = len(wc.divergences)
    # Hover just above the mouth until aligned, then push: tight fits (0.2 mm on a 16 mm
    # cross means < 1.4 deg of yaw error) only go in if the plug arrives aligned.
    hover_z = g[2] + wc.depth_m + P.hover_m
    tol_xy = max(0.3 * wc.spec.socket.clearance_mm * 1e-3, 5e-5)
    aligned_since = None
    descending = False
    while wc.data.time - t0 < P.timeout_s:
        t = wc.data.time - t0
        e = _error(g, wc.tcp_pose())
        integ = integrate_xyyaw(integ, e, P.integral_gain * dt)
        w = 2 * math.pi * P.wiggle_hz * t
        # Wiggle only once pushing: while hovering it would only spoil the alignment.
        wig = np.zeros(3) if not descending else np.array([P.wiggle_xy_m * math.sin(w + phase[0]), P.wiggle_xy_m * math.sin(1.3 * w + phase[1]),
                        P.wiggle_yaw_rad * math.sin(0.7 * w + phase[2])])
        if not descending:
            ok = math.hypot(e[0], e[1]) < tol_xy and abs(e[2]) < P.align_yaw_rad
            aligned_since = (t if aligned_since is None else aligned_since) if ok else None
            descending = (aligned_since is not None and t - aligned_since > 0.05) or t > P.align_timeout_s
        floor = g[2] - P.push_m if descending else hover_z
        z_cmd = max(floor, z_cmd - P.descend_speed * dt)
        target = np.array([g[0] + integ[0] + wig[0], g[1] + integ[1] + wig[1], z_cmd,
                           g[3] + integ[2] + wig[2]])
        info = wc.step(target, track=False)
        steps += 1
        if on_tick is not None:
            on_tick(info)
        if wc.success():
            seated_since = t if seated_since is None else seated_since
            if t - seated_since >= P.settle_s:
                break
        else:
            seated_since = None
    p_registered = None
    if wc.success() and P.centre_s > 0:
        z_seated = float(wc.tcp_pose()[2])
        z_c = g[2] + min(P.centre_lift_m, 0.15 * wc.depth_m)
        t_c = wc.data.time
        while wc.data.time - t_c < P.centre_s:
            integ = integrate_xyyaw(integ, _error(g, wc.tcp_pose()), P.integral_gain * dt)
            info = wc.step(np.array([g[0] + integ[0], g[1] + integ[1], z_c, g[3] + integ[2]]), track=False)
            steps += 1
            if on_tick is not None:
                on_tick(info)
        p_c = wc.tcp_pose()
        p_registered = [float(p_c[0]), float(p_c[1]), z_seated, float(p_c[3])]
        # Back down onto the floor with the centring correction frozen, so the plug is seated.
        t_c = wc.data.time
        while wc.data.time - t_c < P.reseat_s:
            info = wc.step(np.array([g[0] + integ[0], g[1] + integ[1], g[2] - P.reseat_push_m, g[3] + integ[2]]), track=False)
            steps += 1
            if on_tick is not None:
                on_tick(info)
    return GuidedResult(inserted=wc.success(), depth_mm=round(wc.insertion_depth_mm(), 3),
                        steps=steps, sim_time_s=round(float(wc.data.time - t0), 3),
                        axis_error_mm=round(wc.axis_error_mm(), 3),
                        p_final=[round(float(x), 6) for x in wc.tcp_pose()],
                        start_error=[round(float(x), 6) for x in err],
                        divergences=len(wc.divergences) - divs0,
                        p_registered=p_registered)


def check_object(spec, seed: int = 0, cfg=None) -> dict:
    """`studio sim check`: a freshly randomised scene (seed), then the scripted guided
    insertion. Returns the command's JSON fields (mm, s; socket_pose m / rad, world)."""
    from sim.scene import WorkcellConfig

    wc = Workcell(spec, cfg or WorkcellConfig(), seed=seed)
    try:
        rng = np.random.default_rng(seed)
        scene = wc.randomize(rng)
        res = guided_insertion(wc, rng)
        return {"object": spec.name, "inserted": bool(res.inserted), "depth_mm": res.depth_mm,
                "steps": res.steps, "sim_time_s": res.sim_time_s, "axis_error_mm": res.axis_error_mm,
                "clearance_mm": wc.spec.socket.clearance_mm, "seed": seed,
                "divergences": res.divergences, "socket_pose": scene["socket_pose"]}
    finally:
        wc.close()
