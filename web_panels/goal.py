"""Goal panel: register the current pose (after mating plug and socket) or automatically;
the goal is shown as a translucent plug ghost with its error against ground truth."""
from __future__ import annotations

from web_panels.base import Panel, pose_md


class GoalPanel(Panel):
    key, title = "goal", "Goal"
    show_ghost = True

    def build(self) -> None:
        g = self.gui
        g.add_markdown("Mate the plug in the socket (Teleop), then register the pose as p_goal — "
                       "or let the scripted guided insertion do it.")
        self.reg = g.add_button("Register goal (current pose)")
        self.auto = g.add_button("Register goal (auto)")
        self.ghost = g.add_checkbox("Show goal ghost", initial_value=True)
        self.info = g.add_markdown("no goal registered")

        @self.reg.on_click
        def _(ev):
            self.ctx.run(ev, "goal", mode="current", ok_title="goal registered")

        @self.auto.on_click
        def _(ev):
            self.ctx.run(ev, "goal", mode="auto", ok_title="goal registered (auto)")

        @self.ghost.on_update
        def _(ev):
            self.show_ghost = bool(self.ghost.value)
            v = self.ctx.view
            if v.goal_ghost is not None:
                v.goal_ghost.visible = self.show_ghost and v.goal_frame.visible

    def refresh(self, snap: dict) -> None:
        gl = snap["goal"]
        if gl is None:
            md = "no goal registered for this scene"
        else:
            md = (f"**goal** ({gl['mode']}) {pose_md(gl['p_goal'])}  \n"
                  f"error vs ground truth: **{gl['error_mm']:.3f} mm**, {gl['error_deg']:.2f}°  \n"
                  f"plug seated when registered: {'yes' if gl['inserted'] else '**no**'}")
        self.set_if_changed(self.info, "content", md)
