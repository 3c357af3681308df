"""Teleop commands: a target for the TCP, the emergency stop, speed and workspace limits,
and the control lease (who may drive the robot).

Each is ``fn(app, **args)`` on the sim thread (`studio.app.StudioApp`). Poses are
``(x, y, z, psi)`` of the TCP (plug tip), world frame, m / rad; speeds m/s.
"""
from __future__ import annotations

import math
import time

import numpy as np

from studio.command import CommandSpec
from studio.errors import BadRequest
from studio.validate import finite

#: Teleop workspace (world, m / rad): the TCP target is clamped into this box.
DEFAULT_LIMITS = {"x": (0.30, 0.78), "y": (-0.32, 0.32), "z": (0.0, 0.40),
                  "yaw": (-math.radians(150), math.radians(150))}
MAX_TELEOP_SPEED = 0.15      # m/s, the Workcell's own cap
#: Jog steps (mm for x, y, z; the same numbers in degrees for yaw), and the default.
JOG_STEPS_MM = (0.5, 1.0, 5.0)
DEFAULT_JOG_STEP_MM = 1.0
JOG_AXES = ("x", "y", "z", "yaw")


# How far past the servo's own tolerances (below) an arm still counts as resting at its target.
REST_SLACK_M = 0.0005
REST_YAW_RAD = math.radians(1.0)


def jog_base(tcp, target, track_deadband_m: float, max_push_m: float) -> np.ndarray:
    """The pose (x, y, z, psi), world, m / rad, that a relative teleop input (a jog step, a
    gizmo drag) starts from: the last teleop target when the arm rests at it as far as the
    servo is concerned (xy within its dead band `track_deadband_m`, z within the push it
    allows below contact `max_push_m`, yaw within 1°, each plus a small slack), else the
    measured TCP (an arm still on its way, or held off by contact: a step from where it
    is, never a jump).

    Why not always the measured TCP: the tip rests up to the dead band (1.5 mm) off its
    target, so every step re-based there shifted the arm by that offset, and a closed
    pattern of 1 mm jogs ended 4.6 mm from its start (`bench/bench_teleop.py`)."""
    tcp = np.asarray(tcp, float)
    if target is None:
        return tcp.copy()
    t = np.asarray(target, float)
    d = t - tcp
    if (math.hypot(d[0], d[1]) <= track_deadband_m + REST_SLACK_M and abs(d[2]) <= max_push_m + REST_SLACK_M
            and abs(math.remainder(d[3], 2 * math.pi)) <= REST_YAW_RAD):
        return t.copy()
    return tcp.copy()


def app_jog_base(app) -> np.ndarray:
    """`jog_base` of the studio's live state: the teleop target counts only in teleop mode."""
    wc = app.wc
    return jog_base(wc.tcp_pose(), app.target if app.mode == "teleop" else None,
                    wc.cfg.track_deadband_m, wc.cfg.max_push_m)


def clamp(limits: dict, pose: np.ndarray) -> tuple[np.ndarray, bool]:
    """pose (4,) clamped into limits {x|y|z|yaw: (lo, hi)}; and whether it was moved."""
    out = pose.copy()
    for i, k in enumerate(("x", "y", "z", "yaw")):
        out[i] = min(max(out[i], limits[k][0]), limits[k][1])
    return out, bool(np.any(np.abs(out - pose) > 1e-12))


def teleop_target(app, pose, speed: float | None = None, source: str = "api") -> dict:
    """Move the TCP towards pose (x, y, z, psi) m / rad at `speed` m/s (IK, bounded).
    source: who sent it ("gizmo" for a drag of the page's gizmo; any other source makes
    the page snap its gizmo to the measured TCP while the arm moves)."""
    if not isinstance(source, str) or not source or len(source) > 32:
        raise BadRequest("source must be a short name (gizmo, typed, jog, panel, api)")
    p = np.array([finite(v, f"pose[{i}]") for i, v in enumerate(pose)], dtype=float)
    if p.shape != (4,):
        raise BadRequest("pose must be 4 numbers (x, y, z, psi) in m / rad")
    if speed is not None:
        app.speed = finite(speed, "speed", 0.001, MAX_TELEOP_SPEED)
    p, clamped = clamp(app.limits, p)
    # Keep yaw continuous with the command (no 2*pi jumps through the IK).
    cur = app.wc.p_cmd[3]
    p[3] = cur + math.remainder(p[3] - cur, 2 * math.pi)
    p, _ = clamp(app.limits, p)
    app.target = p
    app.mode = "teleop"
    app.target_source = source
    if source == "gizmo":
        app.gizmo_dragged()
    else:
        app.gizmo_snap_soon()             # snap the gizmo now, and while the arm moves
    return {"target": p.tolist(), "clamped": clamped, "speed": app.speed}


def check_jog_step(value) -> float:
    """A jog step (mm, or degrees for yaw) checked against JOG_STEPS_MM."""
    v = finite(value, "step_mm")
    for s in JOG_STEPS_MM:
        if abs(v - s) < 1e-9:
            return s
    raise BadRequest(f"step_mm must be one of {', '.join(f'{s:g}' for s in JOG_STEPS_MM)} (mm, or degrees for yaw)")


def teleop_jog(app, axis: str, direction: int, step_mm: float | None = None, speed: float | None = None,
               source: str = "jog") -> dict:
    """One jog step along a world axis (x, y, z: `step_mm` mm; yaw: `step_mm` degrees),
    `direction` +1 or -1, from `jog_base` (the measured TCP, or the last target when the arm
    rests at it); step_mm None: the studio's jog step, else it becomes the studio's step
    (so the panel's dropdown shows what the keyboard box chose).
    The jog buttons, the keyboard / gamepad page and ``POST /api/teleop/jog`` all come here."""
    if axis not in JOG_AXES:
        raise BadRequest(f"axis must be one of {', '.join(JOG_AXES)}, not {str(axis)[:16]!r}")
    if direction not in (1, -1) or isinstance(direction, bool):
        raise BadRequest("direction must be +1 or -1")
    step = app.jog_step_mm if step_mm is None else check_jog_step(step_mm)
    p = app_jog_base(app)
    app.jog_step_mm = step
    if axis == "yaw":
        p[3] += direction * math.radians(step)
    else:
        p[JOG_AXES.index(axis)] += direction * step / 1000.0
    out = teleop_target(app, p.tolist(), speed=speed, source=source)
    return out | {"axis": axis, "direction": direction, "step_mm": step}


def teleop_stop(app) -> dict:
    """Emergency stop (any client, any time): hold the measured pose, drop the target,
    abort a running insertion (it ends as 'aborted' on its next control tick)."""
    if app.rollout is not None:
        app.abort_run()                   # the insertion ends itself and resets the mode
        return {"tcp_pose": app.wc.tcp_pose().tolist(), "run": "stopping"}
    app.stop_motion()
    app.wc.p_cmd = app.wc.tcp_pose()
    app.move_listeners()
    return {"tcp_pose": app.wc.tcp_pose().tolist()}


def teleop_settings(app, speed: float | None = None, limits: dict | None = None,
                    jog_step_mm: float | None = None) -> dict:
    """speed m/s; limits {x|y|z|yaw: (lo, hi)} m / rad inside DEFAULT_LIMITS; jog_step_mm: the
    step of a jog that names none (one of JOG_STEPS_MM)."""
    # everything is checked before anything changes: a refused request changes nothing
    step = None if jog_step_mm is None else check_jog_step(jog_step_mm)
    new_speed = None if speed is None else finite(speed, "speed", 0.001, MAX_TELEOP_SPEED)
    new = None
    if limits is not None:
        if not isinstance(limits, dict):
            raise BadRequest("limits must be an object {x|y|z|yaw: [lo, hi]}")
        new = dict(app.limits)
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
    if step is not None:
        app.jog_step_mm = step
    if new_speed is not None:
        app.speed = new_speed
    if new is not None:
        app.limits = new
    return {"speed": app.speed, "limits": {k: list(v) for k, v in app.limits.items()},
            "jog_step_mm": app.jog_step_mm}


def take_control(app, client: str) -> dict:
    app.driver = (client, time.monotonic())
    return {"driver": client}


def release_control(app, client: str) -> dict:
    if app.driver is not None and app.driver[0] == client:
        app.driver = None
    return {"driver": None if app.driver is None else app.driver[0]}


OPS = {
    "teleop_target": CommandSpec(teleop_target, what="move the arm"),
    "teleop_jog": CommandSpec(teleop_jog, what="jog the arm"),
    "teleop_stop": CommandSpec(teleop_stop, stop=True),
    "teleop_settings": CommandSpec(teleop_settings, what="change the teleop settings"),
    # The lease commands get the sender's client id as `client` (StudioApp._execute).
    "take_control": CommandSpec(take_control, mutating=False, live_ok=True),
    "release_control": CommandSpec(release_control, mutating=False, live_ok=True),
}
