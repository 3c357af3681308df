"""Fine-tune panel: one click runs register → collect (sweep + wiggle) → eval before →
(rollouts → train) per DAgger round → eval after on this object (`policy.finetune`), with stage progress and the
before/after table; the fine-tuned checkpoint is loaded for the Run panel afterwards."""
from __future__ import annotations

from policy.finetune import FinetuneConfig
from web_panels.base import Panel
from web_panels.sweep import JobTracker, job_error_md

STAGES = ("register", "collect", "eval_before", "rollouts", "train", "eval_after")


class FinetunePanel(Panel):
    key, title = "finetune", "Fine-tune"

    def build(self) -> None:
        g = self.gui
        g.add_markdown("One click: about 4 simulated minutes of targeted data around the goal, "
                       "fine-tune from the chosen checkpoint, evaluate before and after (same seeds).")
        self.init = g.add_dropdown("From checkpoint", self._ckpts() or ["generalist"])
        self.out = g.add_text("Output name", "", hint="empty: the first free <object>-ft[-N]")
        self.minutes = g.add_number("Sim minutes of data", FinetuneConfig.sim_minutes, min=0.05, max=60, step=0.5)
        self.steps = g.add_number("Train steps", FinetuneConfig.steps, min=1, max=200000, step=50)
        self.trials = g.add_number("Eval trials", FinetuneConfig.eval_trials, min=1, max=200, step=1)
        self.start = g.add_button("Fine-tune (one click)", color="green")
        self.cancel = g.add_button("Cancel fine-tune", color="gray")
        self.bar = g.add_progress_bar(0.0)
        self.info = g.add_markdown("")
        self.track = JobTracker(self, self.bar, self.info, "finetune")
        self._stage_walls: dict[str, float] = {}
        self._init_edited = False

        @self.init.on_update
        def _(ev):
            if ev.client_id is not None:
                self._init_edited = True

        @self.start.on_click
        def _(ev):
            params = {"init": self.init.value, "sim_minutes": float(self.minutes.value),
                      "steps": int(self.steps.value), "eval_trials": int(self.trials.value)}
            if self.out.value.strip():
                params["out"] = self.out.value.strip()
            if self.ctx.start_job(ev, "finetune", params) is not None:
                self.ctx.notify(ev, "fine-tune queued", "progress below; the result is loaded when it ends")

        @self.cancel.on_click
        def _(ev):
            if self.track.job_id:
                self.ctx.app.jobs.cancel(self.track.job_id)

    def _ckpts(self) -> list[str]:
        return [c["name"] for c in self.ctx.app.store.checkpoints()]

    def refresh(self, snap: dict) -> None:
        opts = tuple(self._ckpts() or ["generalist"])
        if tuple(self.init.options) != opts:
            self.init.options = opts
        pol = snap["policy"].get("name")
        if not self._init_edited and pol in opts:
            self.set_if_changed(self.init, "value", pol)
        j = self.track.refresh()
        if j is None:
            self.set_if_changed(self.info, "content", "no fine-tune yet")
            return
        pr = j["progress"]
        cur = pr.get("stage")
        idx = STAGES.index(cur) if cur in STAGES else -1
        rows = []
        for i, s in enumerate(STAGES):
            if j["state"] == "succeeded" or i < idx:
                mark = "✓"
            elif i == idx:
                mark = f"▶ {pr['done']}/{pr['total']}" if j["state"] == "running" else j["state"]
                info = pr.get("info") or {}
                if info.get("rounds", 1) > 1:
                    mark += f" (round {info['round']}/{info['rounds']})"
            else:
                mark = ""
            rows.append(f"| {s} | {mark} |")
        md = (f"job `{j['id']}` **{j['state']}** → `{j['params'].get('out', '?')}`"
              + (f", {j['wall_s']:.0f} s" if j["wall_s"] else ""))
        md += "\n\n| stage | |\n|---|---|\n" + "\n".join(rows)
        r = j.get("result")
        if r:
            b, a = r.get("before"), r.get("after")
            fmt = lambda x: "—" if not x else f"{x['successes']}/{x['trials']} ({x['within_5mm']}/{x['trials']} < 5 mm)"
            md += (f"\n\n| | success |\n|---|---|\n| before | {fmt(b)} |\n| after | {fmt(a)} |\n\n"
                   f"stage wall s: " + ", ".join(f"{k} {v:.0f}" for k, v in r.get("stage_wall_s", {}).items()))
        md += job_error_md(j).replace("  \n", "\n\n")
        self.set_if_changed(self.info, "content", md)
