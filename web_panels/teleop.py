"""Teleop panel: the drag gizmo (x, y, z, yaw through IK), typed targets, jog buttons, a
keyboard / gamepad jog box, speed, limits, stop.

The gizmo in the 3-D view sits at the measured TCP (plug tip): the studio snaps it there
whenever the arm moves by other means (typed target, "Move above the goal", a run, a
reset). A drag commands the TCP *as it was when grabbed* plus the drag's displacement
(re-anchored on grab), so a gizmo that was left somewhere else never makes the arm jump.
The sim follows at the set speed (bounded by the Workcell's 0.15 m/s) and clamps the target
to the workspace limits. One client drives at a time; STOP is accepted from every client.

viser's page gives Python no key events, so the keyboard (and the browser's Gamepad API) is
caught by a small page of the studio's own API port (``/teleop/keys``) shown here as an
iframe, one per browser client (a client element inside the shared folder) with a key the
studio issued for that client, so that its jogs drive under that client's control lease.
Buttons, keys and pad all send the one `teleop_jog` command; the step (0.5 / 1 / 5 mm or °)
is the studio's, shared by all.
"""
from __future__ import annotations

import html
import math
import threading

import numpy as np

from studio.ops_teleop import JOG_STEPS_MM
from web_panels.base import Panel, pose_md

#: The keyboard box's height in the panel (px): its three lines of help.
KEYS_BOX_PX = 78
#: "View the gripper up close": the camera this far from the TCP (m). The page's wheel zoom
#: dollies toward the camera's orbit target, so with the target on the TCP the gizmo stays at
#: the centre of the view however far one zooms (with the default target, the workspace
#: centre, zooming in pushed the gizmo off the view or under the panels: bench/bench_teleop.py).
CLOSE_UP_M = 0.3


class GizmoAnchor:
    """Turns gizmo poses of one drag into TCP targets: target = TCP at grab + (pose − pose
    at grab), yaw likewise (wrapped). Poses (x, y, z, psi), world, m / rad."""

    def __init__(self):
        self.grab: tuple[np.ndarray, np.ndarray] | None = None

    def target(self, phase: str, pose, tcp_now) -> list[float]:
        pose = np.asarray(pose, float)
        if phase == "start" or self.grab is None:
            self.grab = (pose.copy(), np.asarray(tcp_now, float).copy())
        g0, t0 = self.grab
        out = t0 + (pose - g0)
        out[3] = t0[3] + math.remainder(pose[3] - g0[3], 2 * math.pi)
        if phase == "end":
            self.grab = None
        return [float(x) for x in out]


class TeleopPanel(Panel):
    key, title = "teleop", "Teleop"

    def build(self) -> None:
        g = self.gui
        g.add_markdown("Drag the gizmo on the gripper: arrows / planes move x, y, z; the ring turns yaw "
                       "(tilts are ignored). Or jog in small steps below, by button, key or gamepad. "
                       "Targets are clamped to the workspace.")
        self.speed = g.add_slider("Speed (mm/s)", min=5, max=150, step=5, initial_value=50)
        self.stop = g.add_button("STOP (any client, any time)", color="red")
        with g.add_folder("Jog (steps from where the arm rests)", expand_by_default=True):
            self.step = g.add_dropdown("Step (mm / °)", [f"{s:g}" for s in JOG_STEPS_MM], initial_value="1")
            self.jog_buttons = {}
            for row in (("x−", "x+", "y−", "y+"), ("z−", "z+", "yaw−", "yaw+")):
                grp = g.add_button_group("", row)
                grp.on_click(lambda ev: self.jog(ev, ev.target.value))
                self.jog_buttons[row] = grp
        # Filled per browser client on connect (add_keys_box); none without an API port.
        # viser runs connect callbacks on a thread pool, and a shared folder may be entered
        # as a context by one thread at a time: every per-client entry takes this lock.
        self.keys_folder = None
        self._client_gui_lock = threading.Lock()
        if getattr(self.ctx.view, "api_port", None):
            self.keys_folder = g.add_folder("Keyboard / gamepad jog", expand_by_default=True)
            self.ctx.server.on_client_disconnect(lambda c: self.ctx.app.drop_jog_keys(f"web-{c.client_id}"))
        with g.add_folder("Typed target (shows the TCP until you edit it)", expand_by_default=False):
            self.tx = g.add_number("x (mm)", 550.0, step=0.5)
            self.ty = g.add_number("y (mm)", 0.0, step=0.5)
            self.tz = g.add_number("z (mm)", 120.0, step=0.5)
            self.tyaw = g.add_number("yaw (deg)", 0.0, step=0.5)
            self.go = g.add_button("Go")
        # This browser's view of the scene: camera and lights (per client, no studio state).
        self.view_folder = g.add_folder("3-D view (this browser)", expand_by_default=True)
        with self.view_folder:
            self.close_up = g.add_button("View the gripper up close")
        self.take = g.add_button("Take control")
        self.info = g.add_markdown("")
        self._anchor = GizmoAnchor()
        self._typed_dirty = False

        @self.stop.on_click
        def _(ev):
            self.ctx.run(ev, "teleop_stop")

        @self.go.on_click
        def _(ev):
            self._typed_dirty = False
            self.send_target(ev, [self.tx.value / 1000, self.ty.value / 1000, self.tz.value / 1000,
                                  math.radians(self.tyaw.value)], source="typed")

        for f in (self.tx, self.ty, self.tz, self.tyaw):
            f.on_update(self._typed_edit)

        @self.take.on_click
        def _(ev):
            self.ctx.run(ev, "take_control", ok_title="you drive now")

        @self.close_up.on_click
        def _(ev):
            self.view_close_up(ev.client)

        @self.step.on_update
        def _(ev):
            if ev.client_id is None:      # our own sync from the server state
                return
            self.ctx.run(ev, "teleop_settings", jog_step_mm=float(self.step.value))

        @self.speed.on_update
        def _(ev):
            if ev.client_id is None:      # our own sync from the server state, not a user
                return
            self.ctx.run(ev, "teleop_settings", speed=float(self.speed.value) / 1000)

    def view_close_up(self, client, distance_m: float = CLOSE_UP_M) -> None:
        """Turn this client's camera onto the measured TCP from `distance_m` (m), along its
        current direction of view: the orbit target on the TCP, so orbiting turns about the
        gripper and the wheel zooms toward it. The view of one client only (no simulation
        state, so not a studio command)."""
        if client is None:
            return
        tcp = np.asarray(self.ctx.app.snapshot()["tcp_pose"][:3], dtype=np.float64)
        cam = client.camera
        back = np.asarray(cam.position, dtype=np.float64) - np.asarray(cam.look_at, dtype=np.float64)
        n = float(np.linalg.norm(back))
        back = back / n if n > 1e-6 else np.array([0.64, -0.6, 0.48])
        with client.atomic():
            cam.position = tcp + distance_m * back      # viser moves look_at along with it
            cam.look_at = tcp

    def _typed_edit(self, ev) -> None:
        if getattr(ev, "client_id", None) is not None:      # a person typed: stop following the TCP
            self._typed_dirty = True

    def jog(self, event, label: str) -> None:
        """A jog button ("x+", "yaw−"): one step of the studio's jog step (the dropdown) from
        the measured TCP, or from the last target when the arm rests at it (`teleop_jog`)."""
        self.ctx.run(event, "teleop_jog", axis=label[:-1], direction=1 if label.endswith("+") else -1,
                     step_mm=float(self.step.value), speed=float(self.speed.value) / 1000)

    def add_keys_box(self, client) -> None:
        """This browser client's keyboard / gamepad box, in the shared folder, with a key the
        studio issued for this client (its jogs run as this client; forgotten when it goes)."""
        if self.keys_folder is None:
            return
        name = f"web-{client.client_id}"
        key = self.ctx.app.issue_jog_key(name)
        with self._client_gui_lock, self.keys_folder:      # two clients at once: "already active"
            client.gui.add_html(keys_iframe(self.ctx.view.api_port, key))

    def add_view_options(self, client) -> None:
        """This browser client's own view options, in the shared "3-D view" folder: a
        *Shadows* checkbox for the default lights' shadow maps (on by default unless the
        studio was started with ``--no-shadows``). Software WebGL (a browser without a GPU)
        acts about 1.5x faster without them (bench/bench_page_actions.py), and every
        other client keeps its own choice."""
        on = bool(getattr(self.ctx.view, "shadows", True))
        # Always sent: a page that reconnects keeps its lights but gets a fresh box (ticked)
        client.scene.configure_default_lights(enabled=True, cast_shadow=on)
        with self._client_gui_lock, self.view_folder:
            box = client.gui.add_checkbox("Shadows", initial_value=on,
                                          hint="Off: page actions about 1.5x faster in a browser without a GPU")

        @box.on_update
        def _(ev):
            client.scene.configure_default_lights(enabled=True, cast_shadow=bool(box.value))

    def send_target(self, event, pose, source: str = "panel") -> None:
        """A teleop target from this client. A gizmo event (it carries a drag `phase`) is
        re-anchored on the snapshot's ``jog_base`` when the drag started (see GizmoAnchor):
        the measured TCP, or the last target when the arm rests at it."""
        phase = getattr(event, "phase", None)
        if phase is not None:
            pose = self._anchor.target(phase, pose, self.ctx.app.snapshot()["jog_base"])
            source = "gizmo"
        self.ctx.run(event, "teleop_target", pose=pose, speed=float(self.speed.value) / 1000, source=source)

    def refresh(self, snap: dict) -> None:
        v = int(round(snap["speed"] * 1000 / 5.0) * 5)       # the API may have changed it
        if v != int(self.speed.value) and 5 <= v <= 150:
            self.speed.value = v
        step = f"{snap['jog_step_mm']:g}"                   # the keyboard box may have changed it
        if step != self.step.value:
            self.step.value = step
        p = snap["tcp_pose"]
        # The typed fields take the TCP once the arm has come to rest after a move (never while
        # it moves, never over what the user typed): a push racing a person's typing would
        # overwrite it.
        prev, self._prev_tcp = getattr(self, "_prev_tcp", None), p
        still = prev is not None and max(abs(a - b) for a, b in zip(p, prev)) < 1e-4
        shown = getattr(self, "_shown_tcp", None)
        moved = shown is None or max(abs(a - b) for a, b in zip(p, shown)) > 5e-4
        if still and moved and not self._typed_dirty:
            self._shown_tcp = p
            for f, val in ((self.tx, p[0] * 1000), (self.ty, p[1] * 1000), (self.tz, p[2] * 1000),
                           (self.tyaw, math.degrees(p[3]))):
                f.value = round(val, 1)
        lim = snap["limits"]
        t = snap["target"]
        md = (f"TCP {pose_md(p)}  \n"
              f"target {pose_md(t) if t else '— (holding)'}  \n"
              f"speed {snap['speed'] * 1000:.0f} mm/s · driver: **{snap['driver'] or 'none'}**  \n"
              f"limits x {lim['x'][0]*1000:.0f}…{lim['x'][1]*1000:.0f}, y {lim['y'][0]*1000:.0f}…{lim['y'][1]*1000:.0f}, "
              f"z {lim['z'][0]*1000:.0f}…{lim['z'][1]*1000:.0f} mm, yaw ±{math.degrees(lim['yaw'][1]):.0f}°")
        self.set_if_changed(self.info, "content", md)


def keys_iframe(api_port: int, key: str, height_px: int = KEYS_BOX_PX) -> str:
    """HTML for a browser client's keyboard / gamepad box (`key`: the key the studio issued
    for that client): an iframe of ``/teleop/keys`` on the API port of the host the browser
    reached the page by. The server cannot know that name (an address, a DNS name, a
    tunnel's), so the frame starts as a ``srcdoc`` document, which shares the page's origin,
    reads the page's host and moves itself on to the API port. An IPv6 address cannot be
    named in the box's CSP frame-ancestors, so there it says so instead."""
    hop = ("<body style=\"font:12px system-ui,sans-serif\"><script>const h = parent.location.hostname;"
           "if (h.includes(':')) document.body.textContent = 'The keyboard box needs the page opened by a name "
           "or an IPv4 address (e.g. http://localhost:' + parent.location.port + '/): a page at an IPv6 "
           "address cannot frame it.';"
           f"else location.replace(parent.location.protocol + '//' + h + ':{int(api_port)}/teleop/keys?key={key}')"
           "</script></body>")
    return (f'<iframe title="Keyboard and gamepad jog" allow="gamepad" '
            f'style="width:100%;height:{height_px}px;border:0;display:block" '
            f'srcdoc="{html.escape(hop, quote=True)}"></iframe>')
