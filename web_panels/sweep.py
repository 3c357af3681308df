"""Sweep panel: parameters, start, cancel and a progress bar for an automated free-space
sweep job around the registered goal (runs on its own Workcell copy of this scene)."""
from __future__ import annotations

from web_panels.base import Panel


class JobTracker:
    """Follows the newest job of one kind for a panel (whoever started it: this panel, the
    API or another browser): progress bar + status text."""

    def __init__(self, panel, bar, md, kind: str):
        self.panel, self.bar, self.md, self.kind = panel, bar, md, kind
        self.job_id = None

    def refresh(self) -> dict | None:
        jobs = [j for j in self.panel.ctx.app.jobs.list() if j.kind == self.kind]
        if jobs:
            self.job_id = jobs[-1].id
        if self.job_id is None:
            return None
        try:
            j = self.panel.ctx.app.jobs.get(self.job_id).to_dict()
        except Exception:
            return None
        pr = j["progress"]
        val = 100.0 if j["state"] == "succeeded" else round(100.0 * pr["fraction"], 1)
        self.panel.set_if_changed(self.bar, "value", val)
        self.panel.set_if_changed(self.bar, "animated", j["state"] == "running")
        color = {"failed": "red", "cancelled": "gray", "succeeded": "green"}.get(j["state"], "blue")
        self.panel.set_if_changed(self.bar, "color", color)
        return j


def job_error_md(j: dict) -> str:
    """A job's ending in plain words: a cancel is not an error."""
    if j["state"] == "cancelled":
        return "  \ncancelled: what was made before the cancel is kept"
    if j["state"] == "failed" and j.get("error"):
        return f"  \n**failed**: {j['error']}"
    return ""


class SweepPanel(Panel):
    key, title = "sweep", "Sweep"

    def build(self) -> None:
        g = self.gui
        g.add_markdown("Random collision-free poses ±8 cm / ±40° around the goal, 1–12 cm above it, "
                       "captured at 15 Hz while the arm moves. Needs a registered goal.")
        self.samples = g.add_number("Samples", 300, min=1, max=100000, step=10)
        self.seed = g.add_number("Seed (follows the scene's)", 0, min=0, max=2**31 - 1, step=1)
        self.dataset = g.add_text("Dataset (follows the object)", "")
        # 1: the job's own process; more split the samples over Ray workers (docs/SCALE.md)
        self.workers = g.add_number("Workers", 1, min=1, max=8, step=1)
        self.start = g.add_button("Start sweep")
        self.cancel = g.add_button("Cancel sweep", color="gray")
        self.bar = g.add_progress_bar(0.0, animated=False)
        self.info = g.add_markdown("no sweep yet")
        self.track = JobTracker(self, self.bar, self.info, "sweep")
        self._seed_edited = False

        @self.seed.on_update
        def _(ev):
            if ev.client_id is not None:
                self._seed_edited = True

        @self.start.on_click
        def _(ev):
            params = {"samples": int(self.samples.value), "seed": int(self.seed.value),
                      "workers": int(self.workers.value)}
            if self.dataset.value.strip():
                params["dataset"] = self.dataset.value.strip()
            if self.ctx.start_job(ev, "sweep", params) is not None:
                self.bar.value = 0.0

        @self.cancel.on_click
        def _(ev):
            if self.track.job_id:
                self.ctx.app.jobs.cancel(self.track.job_id)

    def on_workcell(self, wc) -> None:
        self.auto_name_field(self.dataset, wc.spec.name)
        self._seed_edited = False

    def refresh(self, snap: dict) -> None:
        if not self._seed_edited:
            self.set_if_changed(self.seed, "value", int(snap["seed"]))
        j = self.track.refresh()
        if j is None:
            return
        pr = j["progress"]
        md = f"job `{j['id']}` **{j['state']}** — {pr['done']}/{pr['total']} samples"
        if j["wall_s"]:
            md += f", {j['wall_s']:.1f} s"
        if j["result"]:
            r = j["result"]
            md += f"  \n{r['samples']} samples, {r['targets']} targets into `{r['dataset']}`"
        md += job_error_md(j)
        self.set_if_changed(self.info, "content", md)
