"""Run panel: the Insert button; live plots of each predicted Δp component against the
true Δp and of the controller phase; diffusion samples as ghost frames in the 3-D view
(each sample k drawn at p ⊕ Δp_k); success or failure.

Δx, Δy, Δz in mm and Δψ in degrees, in the TCP yaw frame at each iteration (SPEC §1),
on an arcsinh axis (linear within ±0.5 mm / °, logarithmic beyond), so the sub-millimetre
fine phase stays readable next to the first coarse step of several centimetres.
Phases: 1 coarse alignment, 2 fine vertical, 3 close contact (SPEC §6), one named series
each. Plots are compact and the options folded, so the four Δp plots and the phase fit a
1440 x 900 screen. Options holds "Save last run to rerun": the ended insertion as
DATA_DIR/rollouts/<name>.rrd with the entities of `studio eval --rrd` (command `save_to_rerun`,
also POST /api/run/rrd).
"""
from __future__ import annotations

import threading

import numpy as np

from web_panels.base import Panel

COMPONENTS = (("Δx (mm)", 1000.0), ("Δy (mm)", 1000.0), ("Δz (mm)", 1000.0), ("Δψ (deg)", 180.0 / np.pi))
PHASES = ((1, "1 coarse", "#f08c00"), (2, "2 fine z", "#1971c2"), (3, "3 contact", "#2f9e44"))
#: The controllers, named for what they are (value: the API's controller name).
CONTROLLER_LABELS = {"c2f": "c2f: coarse-to-fine policy",
                     "direct": "direct: straight move to the prediction",
                     "oracle": "oracle: pose estimate (3 mm noise) + one move"}
_LABEL_TO_CONTROLLER = {v: k for k, v in CONTROLLER_LABELS.items()}


class RunPanel(Panel):
    key, title = "run", "Run"

    def build(self) -> None:
        g = self.gui
        self.controller = g.add_dropdown("Controller", tuple(CONTROLLER_LABELS.values()),
                                         initial_value=CONTROLLER_LABELS["c2f"])
        self.insert = g.add_button("Insert", color="green")
        self.stop = g.add_button("Stop insertion (any client)", color="red")
        self.info = g.add_markdown("")
        self._saved: dict | None = None       # the answer of the last "save to rerun"
        self._lock = threading.Lock()
        self._reset_data()
        series = lambda: ({"label": "iter"}, {"label": "pred", "stroke": "#e8590c", "width": 2},
                          {"label": "true", "stroke": "#1c7ed6", "width": 2})
        # No per-plot titles (they cost the height that keeps all five on a 900-px screen): the
        # y axis carries the component's short name (a longer label is cut at this height),
        # the phase plot's title says the Δ axes are arcsinh-scaled (so the fine phase's
        # sub-mm steps are not flattened by the first 46 mm coarse one), and its y axis names
        # the phases. The top padding keeps the highest tick value inside the plot.
        self.plots = []
        for i, (label, _) in enumerate(COMPONENTS):
            self.plots.append(g.add_uplot(self._data(i), series(), height=92, padding=(10, 8, 0, 0),
                                          axes=({"size": 22}, {"size": 62, "space": 18, "label": label,
                                                              "labelSize": 16}),
                                          legend={"show": i == 0},
                                          scales={"x": {"time": False}, "y": {"distr": 4, "asinh": 0.5}}))
        self.phase_plot = g.add_uplot(
            self._phase_data(), ({"label": "iter"}, *({"label": n, "stroke": c, "width": 6} for _, n, c in PHASES)),
            title="phase (Δ axes above: arcsinh scale)", height=90, padding=(8, 8, 0, 0),
            axes=({"size": 22}, {"size": 62, "label": "phase", "labelSize": 16, "splits": (1, 2, 3),
                                 "values": tuple(n.split(" ", 1)[1] for _, n, _c in PHASES)}), legend={"show": False},
            scales={"x": {"time": False}, "y": {"auto": False, "range": [0.5, 3.5]}})
        with g.add_folder("Options", expand_by_default=False):
            # In the folder: the four plots and the phase keep their room on a 900-px screen
            self.save_rrd = g.add_button("Save last run to rerun (.rrd)", disabled=True)
            self.seed = g.add_number("Seed", 0, min=0, max=2**31 - 1, step=1)
            self.random_start = g.add_checkbox("Random start (eval region)", initial_value=True)
            self.speed = g.add_slider("Speed (x real time)", min=0.5, max=10.0, step=0.5, initial_value=2.0)
            self.ghosts = g.add_checkbox("Show sample ghosts", initial_value=True)

        @self.insert.on_click
        def _(ev):
            self.ctx.run(ev, "insert", controller=_LABEL_TO_CONTROLLER[self.controller.value],
                         seed=int(self.seed.value), random_start=bool(self.random_start.value),
                         speed=float(self.speed.value))

        @self.stop.on_click
        def _(ev):
            self.ctx.run(ev, "run_stop")

        @self.save_rrd.on_click
        def _(ev):
            def ok(r):
                self._saved = r
                self.ctx.notify(ev, f"saved {r['name']}.rrd", f"{r['rrd']} ({r['iterations']} iterations): "
                                f"open it with `rerun {r['rrd']}`")
            self.ctx.run(ev, "save_to_rerun", on_ok=ok)

        @self.ghosts.on_update
        def _(ev):
            v = self.ctx.view
            v.show_ghosts = bool(self.ghosts.value)
            v.samples.visible = v.show_ghosts and v.samples.visible
            v.run_target.visible = v.show_ghosts and v.run_target.visible

    def _reset_data(self) -> None:
        self.it: list[float] = []
        self.pred: list[list[float]] = []
        self.true: list[list[float]] = []
        self.phase: list[float] = []

    def _data(self, i: int):
        if not self.it:      # the viser client breaks on zero-length uPlot data: send a blank
            return (np.array([0.0, 1.0]), np.full(2, np.nan), np.full(2, np.nan))
        s = COMPONENTS[i][1]
        x = np.asarray(self.it, float)
        p = np.asarray([d[i] for d in self.pred], float) * s
        t = np.asarray([d[i] for d in self.true], float) * s
        return (x, p, t)

    def _phase_data(self):
        """x, then one series per phase: its number where the controller was in it, else NaN."""
        if not self.it:
            return (np.array([0.0, 1.0]), *(np.full(2, np.nan) for _ in PHASES))
        ph = np.asarray(self.phase, float)
        return (np.asarray(self.it, float), *(np.where(ph == k, ph, np.nan) for k, _, _ in PHASES))

    def on_run_start(self, run) -> None:
        self._saved = None
        with self._lock:
            self._reset_data()
            self._push()

    def on_tick(self, tick: dict) -> None:
        with self._lock:
            self.it.append(float(tick["iteration"]))
            self.pred.append(tick["delta_p_pred"])
            self.true.append(tick["delta_p_true"])
            self.phase.append(float(tick["phase"]))
            self._push()

    def _push(self) -> None:
        with self.ctx.server.atomic():
            for i, h in enumerate(self.plots):
                h.data = self._data(i)
            self.phase_plot.data = self._phase_data()

    def on_run_end(self, run) -> None:
        """The insertion ended (any way): clear its sample ghosts and waypoint from the view."""
        v = self.ctx.view
        v.samples.visible = False
        v.run_target.visible = False

    def refresh(self, snap: dict) -> None:
        pol = snap["policy"]
        run = snap["run"]
        ptxt = {"none": "no checkpoint (use the oracle controller, or fine-tune / load one)",
                "loading": f"loading `{pol['name']}`…", "ready": f"policy `{pol['name']}` ready",
                "error": f"policy `{pol['name']}` failed to load: {pol.get('error')}"}[pol["state"]]
        st = run.get("status", "idle")
        badge = {"success": "**SUCCESS** (plug seated)", "failure": "**FAILURE** (not seated)",
                 "running": "running…", "aborted": "stopped", "error": "error", "idle": "idle"}.get(st, st)
        md = f"{ptxt}  \nrun: {badge}"
        sm = run.get("summary")
        if run.get("n_ticks"):
            md += f" · {run['n_ticks']} iterations"
        if sm:
            md += (f"  \nproximity {sm['proximity_mm']:.1f} mm, final error {sm['final_error_mm']:.1f} mm, "
                   f"{sm['final_yaw_error_deg']:.1f}°, {sm['sim_time_s']:.1f} s sim")
        if self._saved:
            md += f"  \nrerun: `{self._saved['rrd']}`"
        self.set_if_changed(self.info, "content", md)
        self.set_if_changed(self.insert, "disabled", st == "running")
        self.set_if_changed(self.save_rrd, "disabled", st in ("running", "idle") or not run.get("n_ticks"))
