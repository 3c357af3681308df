"""Teleop for the close-contact wiggle: the Teleop panel's jog buttons and keyboard against the drag gizmo,
in the real page (headless Chromium, software WebGL) against a real `studio serve`
subprocess, in the same run (issue 16, item 5).

    .venv/bin/python bench/bench_teleop.py [--object rectangle] [--seed auto] [--zoom-distance 0.2]
        [--tol-mm 0.2] [--max-corrections 2] [--out results/bench/teleop.json]

Set-up through the API: a scene whose socket yaw is within 3° of a multiple of 90° (`--seed
auto`: the first such seed from 0; the gizmo's arrows turn with the plug's yaw, the jog
buttons move along the world axes, so an aligned socket lets both move along the same
axes; the leftover angle is reported), a goal registered (`mode: auto`). Then in the page:
Record → *Move above the goal* (the goal + 25 mm in z), Teleop → *Take control*, and the same
wiggle, PATTERN (a 1 mm square in x / y around the hole, then 1 mm down and up), once per mode:

- `jog`: one click on x+ / y+ / x− / y− / z− / z+ with the panel's default 1 mm step;
- `keys`: one key press each (W / A / S / D / F / R) in the panel's keyboard box, 1 mm step;
- `gizmo`: a drag of the arrow the move runs along, pressed 45 mm out along it and dragged
  by the pixels that 1 mm makes at that point through the page's own camera (decoded from the
  camera messages the page sends to its server, `tools.page_gizmo.CameraWatch`), in the
  page's default view, then again close up (`gizmo_zoomed`: the Teleop panel's *View the
  gripper up close*, which puts the camera's orbit target on the TCP, then the mouse wheel
  until the camera is `--zoom-distance` m from it). A press whose pixel is not on the
  visible 3-D view (off it, or under a floating panel: `document.elementFromPoint`) is not
  made (`skipped`). When the commanded step is more
  than `--tol-mm` off, a person would drag again: up to `--max-corrections` correcting
  drags of the remaining error; a press the page did not take (it hit-tests the gizmo's
  last drawn pose) is pressed again, and counted.

A mouse moves by whole pixels, so the gizmo's presses and releases land on whole pixels
(Chromium would take fractions, a hand cannot give them); a drag that rounds to no pixel is
not made (`skipped`: the move cannot be made in that view).

Per move, from `GET /api/state` polled about every 50 ms: the commanded displacement
(`target` − the measured `tcp_pose` before the move's first input) and the measured one
(`tcp_pose` once the arm came to rest − before), each along the intended axis minus the
intended 1 mm (`cmd_err_mm`, `meas_err_mm`), the unintended motion (the displacement's part
across the intended axis, mm, and its yaw, °), the page inputs (clicks / presses, `missed`:
presses that commanded nothing), per gizmo drag what it commanded from the TCP at grab;
times: the first input to the first command the studio executed (`stats.commands`; the
page's latency), to the TCP settled (within 0.1 mm of where it came to rest, for good), and
from the last command to settled (the arm's own part); `residual_mm`: TCP at rest − target
(the servo's dead band leaves it short).
Prints one JSON line; writes `--out`.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from tools.page_gizmo import CameraWatch, drag, project, wait_frames  # noqa: E402
from web_panels.teleop import CLOSE_UP_M  # noqa: E402
from tools.studio_server import StudioServer, dismiss_webgl_notice, launch_chromium, until  # noqa: E402

#: The wiggle: (axis, mm) in the world frame, a closed loop (it ends where it started).
PATTERN = (("x", 1.0), ("y", 1.0), ("x", -1.0), ("y", -1.0), ("z", -1.0), ("z", 1.0))
AXES = {"x": np.array([1.0, 0, 0]), "y": np.array([0, 1.0, 0]), "z": np.array([0, 0, 1.0])}
REACH_MM = 0.1          # "the arm has arrived": within this of where it came to rest (xyz)
# Where the arrows are pressed, this far out from the gizmo's centre (scale 75 mm): presses at
# 15-30 mm drag the arrow; at 45-72 mm (session 11's 45 mm) they translate nothing, in the
# default view and close up alike (probed in session 12; near 49 mm drei's rotation rings,
# at 0.65 x scale and hit-tested 4 x the line width, take the press; 60-72 mm: not found).
HANDLE_M = 0.025
ABOVE_GOAL_M = 0.025    # the Record panel's "Move above the goal"


class Probe:
    """Reads the studio's published state through the API."""

    def __init__(self, api):
        self.api = api

    def state(self) -> dict:
        return self.api.get("/api/state").json()

    def at_rest(self, timeout: float = 20.0) -> dict:
        """The state once the TCP has stopped (moved < 5 µm in 0.2 s)."""
        prev = self.state()
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            time.sleep(0.2)
            s = self.state()
            if np.max(np.abs(np.subtract(s["tcp_pose"][:3], prev["tcp_pose"][:3]))) < 5e-6:
                return s
            prev = s
        return prev

    def follow(self, t0: float, n_cmd0: int, timeout: float = 30.0, miss_s: float = 10.0) -> dict:
        """Polls after an input made at t0 until its commands have stopped arriving (0.5 s)
        and the TCP has come to rest: {state (at rest), command_s (t0 → first new command),
        settled_s (t0 → the TCP within REACH_MM of where it came to rest, for good),
        residual_mm (TCP at rest − target, xyz)}; command_s None: nothing arrived in miss_s."""
        t_cmd, samples = None, []
        end = time.monotonic() + timeout
        last_n, last_change = n_cmd0, time.monotonic()
        while time.monotonic() < end:
            s = self.state()
            now = time.monotonic()
            n = s["stats"]["commands"]
            if n != last_n:
                last_n, last_change = n, now
            if n > n_cmd0 and t_cmd is None:
                t_cmd = now - t0
            if t_cmd is None and now - t0 > miss_s:
                return {"state": s, "command_s": None}
            samples.append((now - t0, np.asarray(s["tcp_pose"][:3])))
            recent = [p for t, p in samples if t > now - t0 - 0.3]
            if t_cmd is not None and now - last_change > 0.5 and len(recent) > 2 and \
                    np.max(np.ptp(np.asarray(recent), axis=0)) < 5e-6:
                break
            time.sleep(0.05)
        final = samples[-1][1]
        settled = samples[-1][0]
        for t, p in reversed(samples):
            if np.linalg.norm(p - final) * 1000 > REACH_MM:
                break
            settled = t
        settled = max(settled, last_change - t0)       # not before its last command
        res = None if s["target"] is None else float(np.linalg.norm(final - np.asarray(s["target"][:3])) * 1000)
        return {"state": s, "command_s": t_cmd, "last_command_s": last_change - t0, "settled_s": settled,
                "residual_mm": res}


def displacement(s0: dict, s1: dict, axis: str, mm: float) -> dict:
    """The commanded (s1 target − s0 TCP) and measured (s1 TCP − s0 TCP) step against the
    intended `mm` along world `axis`."""
    a = AXES[axis]
    out = {}
    for name, p1 in (("cmd", s1["target"]), ("meas", s1["tcp_pose"])):
        d = (np.asarray(p1) - np.asarray(s0["tcp_pose"])) * np.array([1000, 1000, 1000, 180 / math.pi])
        along = float(d[:3] @ a)
        out[f"{name}_mm"] = round(along, 3)
        out[f"{name}_err_mm"] = round(along - mm, 3)
        out[f"{name}_off_axis_mm"] = round(float(np.linalg.norm(d[:3] - along * a)), 3)
        out[f"{name}_yaw_deg"] = round(float(d[3]), 3)
    return out


# ------------------------------------------------------------------ the jog buttons
def jog_move(page, probe: Probe, axis: str, mm: float) -> dict:
    """One click on the jog button (at its centre: the input is timed from the press, not from
    Playwright's wait for the button to be still)."""
    bb = page.get_by_role("button", name=f"{axis}{'+' if mm > 0 else '−'}", exact=True).bounding_box()
    return one_input_move(probe, axis, mm, lambda: page.mouse.click(bb["x"] + bb["width"] / 2,
                                                                    bb["y"] + bb["height"] / 2))


def one_input_move(probe: Probe, axis: str, mm: float, press) -> dict:
    """A move made by one input, `press()` (a click, a key), timed from the input, once the
    arm rests before it."""
    s0 = probe.at_rest()
    t0 = time.monotonic()
    press()
    f = probe.follow(t0, s0["stats"]["commands"])
    return {"axis": axis, "mm": mm, "inputs": 1, "missed": 0 if f["command_s"] is not None else 1,
            "input_to_command_s": _r(f["command_s"]), "input_to_settled_s": _r(f.get("settled_s")),
            "release_to_settled_s": _r(f.get("settled_s")),
            "last_command_to_settled_s": _r(f["settled_s"] - f["last_command_s"] if f["command_s"] is not None else None),
            "residual_mm": _r(f.get("residual_mm")),
            **displacement(s0, f["state"], axis, mm)}


# ------------------------------------------------------------- the keyboard box
KEYS = {("x", 1): "w", ("x", -1): "s", ("y", 1): "a", ("y", -1): "d", ("z", 1): "r", ("z", -1): "f"}


def keys_move(page, probe: Probe, axis: str, mm: float) -> dict:
    """One key press in the Teleop panel's keyboard box (focused once, by a click, before
    the first move), with the studio's default 1 mm step."""
    return one_input_move(probe, axis, mm, lambda: page.keyboard.press(KEYS[(axis, 1 if mm > 0 else -1)]))


# ---------------------------------------------------------------------- the gizmo
def arrow_for(axis: str, psi: float) -> tuple[np.ndarray, float, float]:
    """The gizmo arrow closest to world `axis` (its arrows turn with the yaw psi), the sign
    that makes it point along +axis, and the angle between them (deg)."""
    if axis == "z":
        return AXES["z"], 1.0, 0.0
    locs = (np.array([math.cos(psi), math.sin(psi), 0.0]), np.array([-math.sin(psi), math.cos(psi), 0.0]))
    dots = [float(v @ AXES[axis]) for v in locs]
    k = int(np.argmax(np.abs(dots)))
    return locs[k], math.copysign(1.0, dots[k]), math.degrees(math.acos(min(1.0, abs(dots[k]))))


def gizmo_drag(page, cams: CameraWatch, box: dict, s0: dict, axis: str, mm: float) -> dict:
    """One press-and-drag of the arrow along `axis` by `mm` (world), from the gizmo at the
    measured TCP; the pixels through the page's current camera."""
    p = np.asarray(s0["tcp_pose"])
    arrow, sign, _ = arrow_for(axis, p[3])
    handle = p[:3] + HANDLE_M * arrow
    h = np.asarray(project(cams.camera, box, handle))
    px_per_mm = np.asarray(project(cams.camera, box, handle + 0.001 * arrow)) - h
    # a mouse moves by whole pixels (device pixel ratio 1): the press and the release land on
    # whole pixels (Chromium would take fractions; a hand cannot give them)
    start, d = np.round(h), np.round(px_per_mm * sign * mm)
    inside = box["x"] <= h[0] <= box["x"] + box["width"] and box["y"] <= h[1] <= box["y"] + box["height"]
    # the canvas runs under the floating panels: a press there lands on the panel, not the gizmo
    visible = bool(page.evaluate("([x, y]) => document.elementFromPoint(x, y)?.tagName === 'CANVAS'",
                                 [float(start[0]), float(start[1])]))
    out = {"px_per_mm": round(float(np.linalg.norm(px_per_mm)), 3), "drag_px": [int(d[0]), int(d[1])],
           "handle_on_canvas": bool(inside), "handle_visible": visible}
    if not visible:
        return out | {"skipped": "the handle is not on the visible 3-D view (off it or under a panel)"}
    if not d.any():
        return out | {"skipped": "under one pixel"}
    drag(page, start, start + d)
    return out


def gizmo_move(page, probe: Probe, cams: CameraWatch, box: dict, axis: str, mm: float,
               tol_mm: float, max_corrections: int, max_misses: int = 4) -> dict:
    s0 = probe.at_rest()
    t_first = t_cmd = t_settled = t_rel = res = t_arm = None
    inputs = missed = 0
    drags: list[dict] = []
    want, s_now = mm, s0                # what is still to go along the axis (mm)
    while len(drags) <= max_corrections and missed < max_misses:
        probe.at_rest()
        time.sleep(1.2)                 # the studio snaps the gizmo onto the TCP 1 s after a drag
        wait_frames(page)               # the page hit-tests against the gizmo's last drawn pose
        before = probe.state()
        t0 = time.monotonic()
        t_first = t0 if t_first is None else t_first
        info = gizmo_drag(page, cams, box, before, axis, want)
        if info.get("skipped"):         # what is left is under a pixel: no drag can make it
            drags.append({**info, "wanted_mm": round(want, 3)})
            break
        t_release = time.monotonic()
        inputs += 1
        f = probe.follow(t0, before["stats"]["commands"])
        if f["command_s"] is None:
            missed += 1
            continue
        s_now = f["state"]
        t_cmd = t_cmd if t_cmd is not None else (t0 - t_first) + f["command_s"]
        t_settled, t_rel, res = (t0 - t_first) + f["settled_s"], f["settled_s"] - (t_release - t0), f["residual_mm"]
        t_arm = f["settled_s"] - f["last_command_s"]
        one = displacement(before, s_now, axis, want)
        drags.append({**info, "wanted_mm": round(want, 3), "cmd_mm": one["cmd_mm"], "cmd_err_mm": one["cmd_err_mm"],
                      "cmd_off_axis_mm": one["cmd_off_axis_mm"],
                      "n_commands": s_now["stats"]["commands"] - before["stats"]["commands"]})
        err = displacement(s0, s_now, axis, mm)["cmd_err_mm"]
        if abs(err) <= tol_mm:
            break
        want = -err
    return {"axis": axis, "mm": mm, "inputs": inputs, "missed": missed,
            "input_to_command_s": _r(t_cmd), "input_to_settled_s": _r(t_settled),
            "release_to_settled_s": _r(t_rel), "last_command_to_settled_s": _r(t_arm),
            "residual_mm": _r(res), "drags": drags,
            **displacement(s0, s_now, axis, mm)}


def log(*a) -> None:
    print(f"[{time.strftime('%H:%M:%S')}]", *a, file=sys.stderr, flush=True)


def _r(v):
    return None if v is None else round(float(v), 3)


def _logged(move: dict) -> dict:
    log(json.dumps(move))
    return move


def summary(moves: list[dict]) -> dict:
    def stat(key, fn):
        v = [abs(m[key]) for m in moves if m.get(key) is not None]
        return round(fn(v), 3) if v else None

    return {"moves": len(moves), "inputs": sum(m["inputs"] for m in moves),
            "missed_presses": sum(m["missed"] for m in moves),
            "cmd_err_mm_mean_abs": stat("cmd_err_mm", statistics.fmean),
            "cmd_err_mm_max_abs": stat("cmd_err_mm", max),
            "meas_err_mm_mean_abs": stat("meas_err_mm", statistics.fmean),
            "meas_err_mm_max_abs": stat("meas_err_mm", max),
            "cmd_off_axis_mm_max": stat("cmd_off_axis_mm", max),
            "meas_off_axis_mm_max": stat("meas_off_axis_mm", max),
            "meas_yaw_deg_max_abs": stat("meas_yaw_deg", max),
            "residual_mm_max": stat("residual_mm", max),
            "input_to_command_s_median": stat("input_to_command_s", statistics.median),
            "input_to_settled_s_median": stat("input_to_settled_s", statistics.median),
            "input_to_settled_s_max": stat("input_to_settled_s", max),
            "release_to_settled_s_median": stat("release_to_settled_s", statistics.median),
            "last_command_to_settled_s_median": stat("last_command_to_settled_s", statistics.median),
            "within_tol": None}


# ------------------------------------------------------------------------ set-up
def pick_seed(api, want: str) -> tuple[int, float]:
    """The scene seed: `want`, or ('auto') the first from 0 whose socket yaw is within 3° of a
    multiple of 90°; and that angle (deg)."""
    def off(yaw):
        d = math.degrees(yaw) % 90.0
        return min(d, 90.0 - d)

    seeds = [int(want)] if want != "auto" else range(0, 40)
    for k in seeds:
        sc = api.post("/api/scene", json={"seed": k}).json()
        if want != "auto" or off(sc["socket_pose"][3]) < 3.0:
            return k, round(off(sc["socket_pose"][3]), 2)
    raise SystemExit("no seed in 0..39 with a socket yaw within 3° of a multiple of 90°")


def zoom_in(page, cams: CameraWatch, box: dict, distance: float, max_events: int = 60) -> float:
    """Mouse-wheel over the canvas until the camera is `distance` m from its orbit target."""
    def dist():
        c = cams.camera
        return float(np.linalg.norm(np.subtract(c.position, c.look_at)))

    page.mouse.move(box["x"] + box["width"] * 0.5, box["y"] + box["height"] * 0.9)
    for _ in range(max_events):
        if dist() <= distance:
            break
        page.mouse.wheel(0, -100)
        time.sleep(0.3)
    time.sleep(2.0)                    # the camera eases in; the page reports where it stopped
    return dist()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--object", default="rectangle")
    ap.add_argument("--seed", default="auto")
    ap.add_argument("--zoom-distance", type=float, default=0.2)
    ap.add_argument("--tol-mm", type=float, default=0.2)
    ap.add_argument("--max-corrections", type=int, default=2)
    ap.add_argument("--modes", default="jog,keys,gizmo,gizmo_zoomed", help="a subset, in this order")
    ap.add_argument("--out", default=str(ROOT / "results/bench/teleop.json"))
    a = ap.parse_args()

    from playwright.sync_api import sync_playwright

    t_start = time.monotonic()
    tmp = Path(tempfile.mkdtemp(prefix="bench-teleop-"))
    out: dict = {"bench": "teleop", "object": a.object, "pattern": [list(p) for p in PATTERN],
                 "tol_mm": a.tol_mm, "max_corrections": a.max_corrections, "reach_mm": REACH_MM,
                 "loadavg_start": [round(x, 2) for x in os.getloadavg()]}
    srv = StudioServer(tmp, extra=["--object", a.object]).wait(180)
    try:
        with srv.client() as api:
            probe = Probe(api)
            until(lambda: probe.state()["policy"]["state"] != "loading", 300)
            api.post("/api/control/take")
            out["seed"], out["socket_yaw_off_90_deg"] = pick_seed(api, a.seed)
            log("seed", out["seed"], "socket yaw off 90°:", out["socket_yaw_off_90_deg"])
            g = api.post("/api/goal", json={"mode": "auto"}).json()
            out["goal"] = {"p_goal": [round(x, 5) for x in g["p_goal"]], "seated": g["seated"],
                           "error_mm": g["error_mm"]}
            api.post("/api/control/release")
            with sync_playwright() as pw:
                b = launch_chromium(pw)
                page = b.new_page(viewport={"width": 1440, "height": 900})
                page.set_default_timeout(120_000)
                cams = CameraWatch(page)
                page.goto(srv.page)
                page.get_by_role("tab", name="Teleop", exact=True).wait_for(timeout=180_000)
                time.sleep(2)
                dismiss_webgl_notice(page)
                until(lambda: cams.camera is not None, 60)
                page.get_by_role("tab", name="Teleop", exact=True).click()
                page.get_by_role("button", name="Take control", exact=True).click()
                until(lambda: probe.state()["driver"] not in (None, "api"), 60)
                page.get_by_role("tab", name="Record", exact=True).click()
                page.get_by_role("button", name="Move above the goal", exact=True).click()
                want = np.asarray(g["p_goal"][:3]) + [0, 0, ABOVE_GOAL_M]
                try:
                    until(lambda: np.linalg.norm(np.subtract(probe.state()["tcp_pose"][:3], want)) < 1e-3, 60)
                except AssertionError:
                    st = probe.state()
                    raise SystemExit(f"'Move above the goal' did not bring the TCP to {want}: "
                                     f"{ {k: st[k] for k in ('tcp_pose', 'target', 'mode', 'driver')} }")
                page.get_by_role("tab", name="Teleop", exact=True).click()
                time.sleep(0.5)
                start = probe.at_rest()
                out["start_tcp"] = start["tcp_pose"]
                box = page.locator("canvas").first.bounding_box()
                out["canvas"] = box

                modes: dict = {}
                t0 = time.monotonic()
                wanted = a.modes.split(",")
                if "jog" in wanted:
                    log("set up; jog")
                    modes["jog"] = {"moves": [_logged(jog_move(page, probe, ax, mm)) for ax, mm in PATTERN]}
                    modes["jog"]["wall_s"] = round(time.monotonic() - t0, 1)
                if "keys" in wanted:
                    log("keys")
                    t0 = time.monotonic()
                    page.frame_locator('iframe[title="Keyboard and gamepad jog"]').locator("#box").click()
                    time.sleep(0.5)
                    modes["keys"] = {"moves": [_logged(keys_move(page, probe, ax, mm)) for ax, mm in PATTERN]}
                    modes["keys"]["wall_s"] = round(time.monotonic() - t0, 1)
                views = (("gizmo", None), ("gizmo_zoomed", a.zoom_distance))
                for name, zoom in (v for v in views if v[0] in wanted):
                    if zoom is not None:
                        # as a person would: turn the view onto the gripper, then zoom (the
                        # wheel dollies toward the orbit target, which the button puts on the TCP)
                        page.get_by_role("button", name="View the gripper up close", exact=True).click()
                        until(lambda: abs(float(np.linalg.norm(np.subtract(cams.camera.position,
                                                                         cams.camera.look_at))) - CLOSE_UP_M) < 0.02, 60)
                        modes[name] = {"camera_distance_m": round(zoom_in(page, cams, box, zoom), 3),
                                       "close_up_button": True}
                    else:
                        c = cams.camera
                        modes[name] = {"camera_distance_m": round(float(np.linalg.norm(np.subtract(c.position, c.look_at))), 3)}
                    c = cams.camera
                    modes[name]["tcp_distance_m"] = round(float(np.linalg.norm(
                        np.subtract(c.position, probe.state()["tcp_pose"][:3]))), 3)
                    t0 = time.monotonic()
                    log(name, modes[name])
                    modes[name]["moves"] = [_logged(gizmo_move(page, probe, cams, box, ax, mm, a.tol_mm,
                                                               a.max_corrections)) for ax, mm in PATTERN]
                    modes[name]["wall_s"] = round(time.monotonic() - t0, 1)
                    modes[name]["arrow_off_axis_deg"] = round(max(arrow_for(ax, start["tcp_pose"][3])[2]
                                                                  for ax, _ in PATTERN), 2)
                b.close()
            end = probe.at_rest()
            out["loop_closure_mm"] = round(float(np.linalg.norm(np.subtract(end["tcp_pose"][:3],
                                                                            start["tcp_pose"][:3])) * 1000), 3)
    finally:
        srv.stop()
    for m in modes.values():
        m["summary"] = summary(m["moves"])
        m["summary"]["within_tol"] = sum(abs(x["cmd_err_mm"]) <= a.tol_mm for x in m["moves"])
    out["modes"] = modes
    out["loadavg_end"] = [round(x, 2) for x in os.getloadavg()]
    out["wall_s"] = round(time.monotonic() - t_start, 1)
    Path(a.out).parent.mkdir(parents=True, exist_ok=True)
    Path(a.out).write_text(json.dumps(out, indent=1) + "\n")
    print(json.dumps(out))


if __name__ == "__main__":
    main()
