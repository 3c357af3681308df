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
        self.anyway = g.add_checkbox("Register anyway (unseated)", initial_value=False)
        self.auto = g.add_button("Register goal (auto)")
        self.ghost = g.add_checkbox("Show goal ghost", initial_value=True)
        self.info = g.add_markdown("no goal registered")

        @self.reg.on_click
        def _(ev):
            force = bool(self.anyway.value)
            self.ctx.run(ev, "goal", mode="current", force=force,
                         on_ok=lambda r: self.ctx.notify(ev, "goal registered, NOT seated", r["warning"], error=True)
                         if not r["seated"] else self.ctx.notify(ev, "goal registered", "plug seated"))

        @self.auto.on_click
        def _(ev):
            self.ctx.run(ev, "goal", mode="auto", ok_title="goal registered (auto)",
                         busy="Registering the goal (scripted guided insertion)")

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
                  + ("plug seated when registered: yes" if gl["inserted"] else
                     "⚠ **registered anyway: the plug was NOT seated** — labels use this pose"))
        md += ("  \nnow: the plug **is seated**, the current pose can be registered" if snap["inserted"] else
               "  \nnow: the plug is not seated (mate it with Teleop first, or use auto)")
        self.set_if_changed(self.info, "content", md)
