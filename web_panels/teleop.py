"""Teleop panel: the drag gizmo (x, y, z, yaw through IK), typed targets, speed, limits, stop.

The gizmo in the 3-D view sits at the TCP (plug tip). Dragging it sends a target per
update; the sim follows at the set speed (bounded by the Workcell's 0.15 m/s) and clamps
the target to the workspace limits. One client drives at a time.
"""
from __future__ import annotations

import math

from web_panels.base import Panel, pose_md


class TeleopPanel(Panel):
    key, title = "teleop", "Teleop"

    def build(self) -> None:
        g = self.gui
        g.add_markdown("Drag the gizmo on the gripper: arrows / planes move x, y, z; the ring turns yaw "
                       "(tilts are ignored). Targets are clamped to the workspace.")
        self.speed = g.add_slider("Speed (mm/s)", min=5, max=150, step=5, initial_value=50)
        self.stop = g.add_button("STOP", color="red")
        with g.add_folder("Typed target", expand_by_default=False):
            self.tx = g.add_number("x (mm)", 550.0, step=1.0)
            self.ty = g.add_number("y (mm)", 0.0, step=1.0)
            self.tz = g.add_number("z (mm)", 120.0, step=1.0)
            self.tyaw = g.add_number("yaw (deg)", 0.0, step=1.0)
            self.go = g.add_button("Go")
        self.take = g.add_button("Take control")
        self.info = g.add_markdown("")
        self._last_speed = None

        @self.stop.on_click
        def _(ev):
            self.ctx.run(ev, "teleop_stop")

        @self.go.on_click
        def _(ev):
            self.send_target(ev, [self.tx.value / 1000, self.ty.value / 1000, self.tz.value / 1000,
                                  math.radians(self.tyaw.value)])

        @self.take.on_click
        def _(ev):
            self.ctx.run(ev, "take_control", ok_title="you drive now")

        @self.speed.on_update
        def _(ev):
            if ev.client_id is None:      # our own sync from the server state, not a user
                return
            self.ctx.run(ev, "teleop_settings", speed=float(self.speed.value) / 1000)

    def send_target(self, event, pose) -> None:
        self.ctx.run(event, "teleop_target", pose=pose, speed=float(self.speed.value) / 1000)

    def refresh(self, snap: dict) -> None:
        v = int(round(snap["speed"] * 1000 / 5.0) * 5)       # the API may have changed it
        if v != int(self.speed.value) and 5 <= v <= 150:
            self.speed.value = v
        lim = snap["limits"]
        t = snap["target"]
        md = (f"TCP {pose_md(snap['tcp_pose'])}  \n"
              f"target {pose_md(t) if t else '— (holding)'}  \n"
              f"speed {snap['speed'] * 1000:.0f} mm/s · driver: **{snap['driver'] or 'none'}**  \n"
              f"limits x {lim['x'][0]*1000:.0f}…{lim['x'][1]*1000:.0f}, y {lim['y'][0]*1000:.0f}…{lim['y'][1]*1000:.0f}, "
              f"z {lim['z'][0]*1000:.0f}…{lim['z'][1]*1000:.0f} mm, yaw ±{math.degrees(lim['yaw'][1]):.0f}°")
        self.set_if_changed(self.info, "content", md)
