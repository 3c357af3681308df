"""Record panel: start / stop a wiggle episode while dragging the gripper; a sample counter
and the measured capture rate (15 Hz of simulated time is the target); after Stop, label
the attempt success / failure (the index's outcome label, exported to LeRobot)."""
from __future__ import annotations

import numpy as np

from web_panels.base import Panel


class RecordPanel(Panel):
    key, title = "record", "Record"

    def build(self) -> None:
        g = self.gui
        g.add_markdown("Needs a registered goal. Drag the plug around the hole (±1 cm, touching to "
                       "inserted) while recording; frames go to the dataset below.")
        self.dataset = g.add_text("Dataset (follows the object)", "")
        self.near = g.add_button("Move above the goal")
        self.start = g.add_button("Start recording", color="red")
        self.stop = g.add_button("Stop recording")
        self.outcome = g.add_button_group("Label the last recording", ("success", "failure"))
        self.info = g.add_markdown("not recording")

        @self.outcome.on_click
        def _(ev):
            r = self.ctx.app.snapshot()["recording"]
            if r.get("active") or not r.get("files"):
                self.ctx.notify(ev, "Nothing to label", "stop a recording first, then label its attempt", error=True)
                return
            v = ev.target.value
            self.ctx.run(ev, "ds_outcome", dataset=r["dataset"], file=r["files"][-1], outcome=v,
                         ok_title=f"last recording labelled {v}")

        @self.start.on_click
        def _(ev):
            self.ctx.run(ev, "rec_start", dataset=self.dataset.value.strip() or None, ok_title="recording")

        @self.stop.on_click
        def _(ev):
            self.ctx.run(ev, "rec_stop", on_ok=lambda r: self.ctx.notify(ev, "recording saved",
                                                                          f"{r['samples']} samples"))

        @self.near.on_click
        def _(ev):
            gl = self.ctx.app.snapshot().get("goal")
            if gl is None:
                self.ctx.notify(ev, "no goal", "register a goal first", error=True)
                return
            p = np.asarray(gl["p_goal"]) + np.array([0, 0, 0.025, 0])
            self.ctx.view.panels["teleop"].send_target(ev, p.tolist(), source="panel")

    def on_workcell(self, wc) -> None:
        self.auto_name_field(self.dataset, wc.spec.name)

    def refresh(self, snap: dict) -> None:
        r = snap["recording"]
        if r.get("active"):
            md = (f"● **recording** into `{r['dataset']}`: **{r['samples']}** samples  \n"
                  f"rate {r['rate_hz_sim']:.1f} Hz sim time, {r['rate_hz_wall']:.1f} Hz wall")
        elif r.get("dataset"):
            md = f"last recording: {r['samples']} samples in `{r['dataset']}` ({', '.join(r.get('files', []))})"
        else:
            md = "not recording"
        self.set_if_changed(self.info, "content", md)
        self.set_if_changed(self.start, "disabled", bool(r.get("active")))
