"""Scene commands: switch object or scene, reset the arm, move the distractors, register
the goal, and the scene snapshot jobs rebuild their own Workcell from.

Each is ``fn(app, **args)`` on the sim thread (`studio.app.StudioApp`). Poses are
``(x, y, z, psi)`` of the TCP (plug tip), world frame, m / rad.
"""
from __future__ import annotations

import numpy as np

from studio.command import CommandSpec, read_only
from studio.errors import BadRequest, Conflict


def goal_dict(g) -> dict | None:
    """A GoalRecord for the front ends: its fields plus `seated` (the plug was seated when
    it was registered; the file calls it `inserted`)."""
    if g is None:
        return None
    return {**g.to_dict(), "seated": bool(g.inserted)}


def scene_dict(app) -> dict:
    wc = app.wc
    return {"object": app.spec.name, "split": app.spec.split, "symmetry": wc.symmetry,
            "object_notes": list(app.spec.notes),
            "seed": app.scene_seed, "socket_pose": [float(x) for x in wc.socket_pose],
            "n_distractors": wc.n_distractors, "clearance_mm": wc.spec.socket.clearance_mm,
            "depth_mm": wc.spec.socket.depth_mm, "goal": goal_dict(app.goal)}


def scene(app, object: str | None = None, seed: int | None = None, distractors: int | None = None) -> dict:
    """Switch object and/or re-randomise the scene with `seed` (None: next seed)."""
    spec = app.spec if object is None else app.store.resolve_object(object)
    if seed is None:
        seed = app.scene_seed + 1 if object is None else app.scene_seed
    if isinstance(seed, bool) or not isinstance(seed, int) or not 0 <= seed < 2**31:
        raise BadRequest(f"seed must be an integer in [0, 2^31), got {seed!r}")
    app.build(spec, seed)
    if distractors is not None:
        set_distractors(app, distractors)
    return scene_dict(app)


def reset(app) -> dict:
    """Arm back 8 cm above the hole, at rest; the scene stays."""
    app.home()
    app.move_listeners()
    return {"tcp_pose": app.wc.tcp_pose().tolist()}


def set_distractors(app, n) -> dict:
    from sim.scene import N_DISTRACTOR_SLOTS

    if isinstance(n, bool) or not isinstance(n, int) or not 0 <= n <= N_DISTRACTOR_SLOTS:
        raise BadRequest(f"distractors must be an integer in [0, {N_DISTRACTOR_SLOTS}], got {n!r}")
    rng = np.random.default_rng([app.scene_seed, int(app.stats["ticks"])])
    app.wc.shuffle_distractors(rng, n)
    return {"n_distractors": app.wc.n_distractors}


def register_goal(app, mode: str = "current", seed: int | None = None, force: bool = False) -> dict:
    """Register p_goal: 'current' = the measured TCP pose now; 'auto' = scripted
    guided insertion, then the seated pose. Returns the GoalRecord and its error.

    'current' needs the plug seated in the socket (a goal above the hole would label
    every later frame wrongly); force=True registers it anyway, marked `seated: false`
    in the answer and (as `inserted: false`) in the goal file, with a warning."""
    from data.goal import register_auto, register_current

    if not isinstance(force, bool):
        raise BadRequest("force must be true or false")
    if mode == "current":
        g = register_current(app.wc)
        if not g.inserted and not force:
            dz = (float(app.wc.tcp_pose()[2]) - float(app.wc.goal_true()[2])) * 1000.0
            raise Conflict(f"The plug is not seated in the socket (the TCP is {dz:.1f} mm above the seated "
                           "height), so this pose is not a goal. Mate plug and socket first (Teleop), use "
                           "Register goal (auto), or register anyway (force: true) to keep an unseated goal.")
    elif mode == "auto":
        rng = np.random.default_rng(app.scene_seed if seed is None else seed)
        app.stop_motion()
        try:
            g = register_auto(app.wc, rng)
        except RuntimeError as e:
            raise Conflict(str(e)) from None
        app.wc.divergences.clear()
        app.move_listeners()
    else:
        raise BadRequest(f"mode must be 'current' or 'auto', got {mode!r}")
    app.goal = g
    g.save(app.store.goal_path(app.spec.name))
    out = goal_dict(g)
    if not g.inserted:
        out["warning"] = "registered anyway: the plug was not seated, labels use this unseated pose"
    return out


def snapshot_scene(app) -> dict:
    """Everything a job needs to rebuild this scene on its own Workcell."""
    wc, m, d = app.wc, app.wc.model, app.wc.data
    return {"object": app.spec.name, "object_toml": app.spec.source, "object_path": app.spec.path,
            "split": app.spec.split, "seed": app.scene_seed, "workcell_cfg": wc.cfg.to_dict(),
            "socket_pose": wc.socket_pose.tolist(), "mocap_pos": d.mocap_pos.copy(),
            "mocap_quat": d.mocap_quat.copy(), "n_distractors": wc.n_distractors,
            "geom_rgba": m.geom_rgba.copy(), "mat_rgba": m.mat_rgba.copy(),
            "mat_texrepeat": m.mat_texrepeat.copy(), "light_diffuse": m.light_diffuse.copy(),
            "light_pos": m.light_pos.copy(), "light_dir": m.light_dir.copy(),
            "goal": None if app.goal is None else app.goal.to_dict(),
            "tcp_pose": wc.tcp_pose().tolist()}


OPS = {
    "scene": CommandSpec(scene, rec_ok=False, what="change the scene"),
    "reset": CommandSpec(reset, rec_ok=False, what="reset the arm"),
    "distractors": CommandSpec(set_distractors, rec_ok=False, what="move the distractors"),
    "goal": CommandSpec(register_goal, rec_ok=False, what="register a goal"),
    "snapshot_scene": read_only(snapshot_scene),
}
