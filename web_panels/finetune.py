"""Fine-tune panel: one click runs register → collect (sweep + wiggle) → eval before →
(rollouts → train) per DAgger round → eval after on this object (`policy.finetune`), with stage progress and the
before/after table; the fine-tuned checkpoint is loaded for the Run panel afterwards.

Below it, a folded "Train on datasets" section starts a plain training job (studio.jobs
`train`). Both output-name fields show the name the job will write (the first free
`<object>-ft[-N]` / `<object>-train[-N]`, following the object and the checkpoints on disk)
until the user types one; "From checkpoint" shows the loaded policy until the user picks
another (a newly loaded policy takes it over again)."""
from __future__ import annotations

import time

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
        self.loaded = g.add_markdown("")
        self.out = g.add_text("Output name", "", hint="the checkpoint this writes (must be a free name)")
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
        self._policy_shown = None
        self._names_at = 0.0
        with g.add_folder("Train on datasets", expand_by_default=False):
            self.t_datasets = g.add_text("Datasets", "", hint="comma-separated dataset names")
            self.t_init = g.add_dropdown("Train from", ("(scratch)", *(self._ckpts() or ["generalist"])),
                                         initial_value="(scratch)")
            self.t_steps = g.add_number("Steps", 200, min=1, max=1_000_000, step=50)
            self.t_out = g.add_text("Train output name", "", hint="the checkpoint this writes")
            self.t_load = g.add_checkbox("Load it when done", initial_value=True)
            self.t_start = g.add_button("Train", color="green")
            self.t_cancel = g.add_button("Cancel training", color="gray")
            self.t_bar = g.add_progress_bar(0.0)
            self.t_info = g.add_markdown("")
        self.t_track = JobTracker(self, self.t_bar, self.t_info, "train")

        @self.init.on_update
        def _(ev):
            if ev.client_id is not None:
                self._init_edited = True

        @self.t_start.on_click
        def _(ev):
            ds = [d.strip() for d in self.t_datasets.value.split(",") if d.strip()]
            params = {"steps": int(self.t_steps.value), "load_after": bool(self.t_load.value)}
            if ds:
                params["datasets"] = ds
            if self.t_init.value != "(scratch)":
                params["init"] = self.t_init.value
            if self.t_out.value.strip() and self.t_out.value != getattr(self.t_out, "_auto_value", None):
                params["out"] = self.t_out.value.strip()
            if self.ctx.start_job(ev, "train", params) is not None:
                self.ctx.notify(ev, "training queued", f"writes {params.get('out', 'a new checkpoint')}")

        @self.t_cancel.on_click
        def _(ev):
            if self.t_track.job_id:
                self.ctx.app.jobs.cancel(self.t_track.job_id)

        @self.start.on_click
        def _(ev):
            params = {"init": self.init.value, "sim_minutes": float(self.minutes.value),
                      "steps": int(self.steps.value), "eval_trials": int(self.trials.value)}
            if self.out.value.strip() and self.out.value != getattr(self.out, "_auto_value", None):
                params["out"] = self.out.value.strip()      # the user's own name (else the job's default)
            if self.ctx.start_job(ev, "finetune", params) is not None:
                self.ctx.notify(ev, "fine-tune queued", "progress below; the result is loaded when it ends")

        @self.cancel.on_click
        def _(ev):
            if self.track.job_id:
                self.ctx.app.jobs.cancel(self.track.job_id)

    def _ckpts(self) -> list[str]:
        return [c["name"] for c in self.ctx.app.store.checkpoints()]

    def _default_names(self, obj: str) -> None:
        """Fill the output fields with the names the jobs would pick (once a second: it
        reads the checkpoint folder), unless the user typed their own."""
        now = time.monotonic()
        if now - self._names_at < 1.0:
            return
        self._names_at = now
        store = self.ctx.app.store
        reserved = {j.params.get("out") for j in self.ctx.app.jobs.active()}
        self.auto_name_field(self.out, store.free_checkpoint_name(f"{obj}-ft", reserved))
        self.auto_name_field(self.t_out, store.free_checkpoint_name(f"{obj}-train", reserved))
        self.auto_name_field(self.t_datasets, obj)

    def refresh(self, snap: dict) -> None:
        opts = tuple(self._ckpts() or ["generalist"])
        if tuple(self.init.options) != opts:
            self.init.options = opts
        t_opts = ("(scratch)", *opts)
        if tuple(self.t_init.options) != t_opts:
            self.t_init.options = t_opts
        pol, pstate = snap["policy"].get("name"), snap["policy"].get("state")
        if (pol, pstate) != self._policy_shown:       # a newly loaded policy is the default again
            self._policy_shown = (pol, pstate)
            self._init_edited = False
        if not self._init_edited and pol in opts:
            self.set_if_changed(self.init, "value", pol)
        self.set_if_changed(self.loaded, "content", f"loaded policy: `{pol}` ({pstate})" if pol
                            else "loaded policy: none")
        self._default_names(snap["object"])
        self._refresh_train()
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

    def _refresh_train(self) -> None:
        j = self.t_track.refresh()
        if j is None:
            self.set_if_changed(self.t_info, "content", "no training yet")
            return
        pr = j["progress"]
        md = (f"job `{j['id']}` **{j['state']}** → `{j['params'].get('out', '?')}`"
              + (f", step {pr['done']}/{pr['total']}" if pr.get("total") else "")
              + (f", {j['wall_s']:.0f} s" if j["wall_s"] else ""))
        loss = (pr.get("info") or {}).get("loss")
        if loss is not None:
            md += f", loss {loss}"
        md += job_error_md(j)
        self.set_if_changed(self.t_info, "content", md)
