"""Dataset panel: episodes with counts and tags; scrub frames (both images + labels); tag
good / bad; delete with undo; relabel against the current goal with undo (a goal override
in the index: Δp is derived from stored poses when read, so nothing is recollected).

Relabelling is refused for episodes recorded at another socket placement unless the
override box is ticked (then the answer warns). The list refreshes by itself when a
recording or a job finishes, and every 15 s."""
from __future__ import annotations

import time

import numpy as np

from web_panels.base import Panel, upscale

BLANK = np.full((192, 192, 3), 30, np.uint8)
AUTO_REFRESH_S = 15.0


class DatasetPanel(Panel):
    key, title = "dataset", "Dataset"

    def build(self) -> None:
        g = self.gui
        self.ds = g.add_dropdown("Dataset", ["—"])
        self.ep = g.add_dropdown("Episode", ["—"])
        self.summary = g.add_markdown("")
        self.frame = g.add_slider("Frame", min=0, max=1, step=1, initial_value=0)
        self.img_a = g.add_image(BLANK, label="wrist_a", format="jpeg")
        self.img_b = g.add_image(BLANK, label="wrist_b", format="jpeg")
        self.labels = g.add_markdown("")
        self.tags = g.add_button_group("Tag", ("good", "bad", "clear"))
        with g.add_folder("Relabel (against the current goal)", expand_by_default=True):
            self.relabel = g.add_button("Relabel this episode")
            self.relabel_all = g.add_button("Relabel all of this object")
            self.override = g.add_checkbox("Override: also episodes of another socket placement", initial_value=False)
            self.relabel_undo = g.add_button("Undo relabel")
        with g.add_folder("Delete", expand_by_default=False):
            self.delete = g.add_button("Delete this episode (undoable)", color="red")
            self.undo = g.add_button("Undo delete")
        self.refresh_btn = g.add_button("Refresh list")
        self._episodes: dict[str, dict] = {}
        self._ds_names: list[str] = []
        self._select_after: str | None = None      # episode id to select on the next reload
        self._last_key = None
        self._next_auto = 0.0

        self.refresh_btn.on_click(lambda ev: self.reload(ev))
        self.ds.on_update(lambda ev: self.reload(ev, keep_ds=True))
        self.ep.on_update(lambda ev: self._select(ev))
        self.frame.on_update(lambda ev: self._show_frame(ev))

        @self.tags.on_click
        def _(ev):
            v = ev.target.value
            if v == "good":
                self._tag(ev, add=["good"], remove=["bad"])
            elif v == "bad":
                self._tag(ev, add=["bad"], remove=["good"])
            else:
                self._tag(ev, add=[], remove=["good", "bad"])

        @self.delete.on_click
        def _(ev):
            eid = self._eid()
            if eid:
                self._select_after = eid          # Undo brings it back selected
                self.ctx.run(ev, "ds_delete", dataset=self.ds.value, episodes=[eid],
                             on_ok=lambda r: self.reload(ev, keep_ds=True),
                             ok_title="episode deleted (Undo delete brings it back)")

        @self.undo.on_click
        def _(ev):
            def ok(r):
                if r.get("restored"):
                    self._select_after = r["restored"][0]
                self.reload(ev, keep_ds=True)
            self.ctx.run(ev, "ds_undo", dataset=self.ds.value, on_ok=ok, ok_title="restored")

        @self.relabel.on_click
        def _(ev):
            eid = self._eid()
            if eid:
                self._select_after = eid
                self.ctx.run(ev, "ds_relabel", dataset=self.ds.value, episodes=[eid],
                             override=bool(self.override.value), on_ok=lambda r: self._relabelled(ev, r))

        @self.relabel_all.on_click
        def _(ev):
            self._select_after = self._eid()
            self.ctx.run(ev, "ds_relabel", dataset=self.ds.value, episodes=None,
                         override=bool(self.override.value), on_ok=lambda r: self._relabelled(ev, r))

        @self.relabel_undo.on_click
        def _(ev):
            self._select_after = self._eid()
            self.ctx.run(ev, "ds_relabel_undo", dataset=self.ds.value, ok_title="relabel undone",
                         on_ok=lambda r: self.reload(ev, keep_ds=True))

    # ---------------------------------------------------------------- helpers
    def _relabelled(self, ev, r) -> None:
        n = len(r["relabelled"])
        if r.get("warning"):
            self.ctx.notify(ev, f"relabelled {n} episodes — check them", r["warning"], error=True)
        else:
            self.ctx.notify(ev, f"relabelled {n} episode{'s' if n != 1 else ''}", "Undo relabel restores the old labels")
        self.reload(ev, keep_ds=True)

    def _eid(self) -> str | None:
        lab = self.ep.value
        return None if lab not in self._episodes else self._episodes[lab]["id"]

    @staticmethod
    def _label(e: dict) -> str:
        tags = ",".join(t for t in e["tags"] if t) or "-"
        out = f" · {e['outcome']}" if e.get("outcome") else ""
        return f"{e['kind']} · {e['samples']} · {tags}{out}{' · relabelled' if e['relabelled'] else ''} · {e['id'][:8]}"

    def reload(self, ev=None, keep_ds: bool = False) -> None:
        def got_list(lst):
            names = [d["name"] for d in lst] or ["—"]
            self._ds_names = names
            if tuple(self.ds.options) != tuple(names):
                self.ds.options = tuple(names)
            if self.ds.value not in names:
                self.ds.value = names[0]
            if self.ds.value != "—":
                self.ctx.run(ev, "ds_episodes", dataset=self.ds.value, on_ok=got_eps)

        def got_eps(eps):
            want = self._select_after or self._eid()
            self._select_after = None
            self._episodes = {self._label(e): e for e in eps}
            labels = list(self._episodes) or ["—"]
            if tuple(self.ep.options) != tuple(labels):
                self.ep.options = tuple(labels)
            sel = next((lab for lab, e in self._episodes.items() if e["id"] == want), labels[0])
            self.ep.value = sel
            self._select(ev)

        self.ctx.run(ev, "ds_list", on_ok=got_list)

    def _select(self, ev) -> None:
        e = self._episodes.get(self.ep.value)
        if e is None:
            self.summary.content = "no episodes"
            return
        self.summary.content = (f"**{e['object']}** {e['kind']} · **{e['samples']}** samples · {e['duration_s']:.1f} s · "
                                f"{e['hz']:.0f} Hz  \ntags: {', '.join(e['tags']) or '—'}"
                                f"{' · **relabelled**' if e['relabelled'] else ''}  \n`{e['file']}`")
        n = max(1, e["samples"] - 1)
        self.frame.max = n
        if self.frame.value > n:
            self.frame.value = 0
        self._show_frame(ev)

    def _show_frame(self, ev) -> None:
        eid = self._eid()
        if eid is None:
            return
        idx = int(self.frame.value)

        def got(fr):
            a, b = fr.pop("images")
            with self.ctx.server.atomic():
                self.img_a.image = upscale(a)
                self.img_b.image = upscale(b)
                d = fr["delta_p_mm_deg"]
                p = fr["T_world_tcp"]
                self.labels.content = (f"frame {fr['index'] + 1}/{fr['n']} · t {fr['t_sim']:.2f} s · "
                                       f"{'contact' if fr['contact'] else 'free'}  \n"
                                       f"Δp = ({d[0]:.1f}, {d[1]:.1f}, {d[2]:.1f}) mm, {d[3]:.1f}°  \n"
                                       f"TCP ({p[0]*1000:.1f}, {p[1]*1000:.1f}, {p[2]*1000:.1f}) mm")

        self.ctx.run(ev, "ds_frame", dataset=self.ds.value, episode=eid, index=idx, images=True, on_ok=got)

    def _tag(self, ev, add, remove) -> None:
        eid = self._eid()
        if eid:
            self._select_after = eid
            self.ctx.run(ev, "ds_tag", dataset=self.ds.value, episode=eid, add=add, remove=remove,
                         on_ok=lambda r: self.reload(ev, keep_ds=True))

    def refresh(self, snap: dict) -> None:
        """Reload by itself when a recording was saved or a job ended, and every 15 s."""
        rec = snap["recording"]
        jobs = tuple((j.id, j.state) for j in self.ctx.app.jobs.list())
        key = (tuple(rec.get("files", [])), rec.get("active"), jobs)
        now = time.monotonic()
        if key != self._last_key or now >= self._next_auto:
            self._last_key = key
            self._next_auto = now + AUTO_REFRESH_S
            self.reload(None, keep_ds=True)
