"""Dataset panel: episodes with counts and tags; scrub frames (both images + labels); tag
good / bad; delete with undo; relabel against the current goal (a goal override in the
index: Δp is derived from stored poses when read, so nothing is recollected)."""
from __future__ import annotations

import numpy as np

from web_panels.base import Panel, upscale

BLANK = np.full((192, 192, 3), 30, np.uint8)


class DatasetPanel(Panel):
    key, title = "dataset", "Dataset"

    def build(self) -> None:
        g = self.gui
        self.ds = g.add_dropdown("Dataset", ["—"])
        self.refresh_btn = g.add_button("Refresh list")
        self.ep = g.add_dropdown("Episode", ["—"])
        self.summary = g.add_markdown("")
        self.frame = g.add_slider("Frame", min=0, max=1, step=1, initial_value=0)
        self.img_a = g.add_image(BLANK, label="wrist_a", format="jpeg")
        self.img_b = g.add_image(BLANK, label="wrist_b", format="jpeg")
        self.labels = g.add_markdown("")
        self.good = g.add_button("Tag good", color="green")
        self.bad = g.add_button("Tag bad", color="orange")
        self.untag = g.add_button("Clear good/bad")
        self.delete = g.add_button("Delete episode", color="red")
        self.undo = g.add_button("Undo delete")
        self.relabel = g.add_button("Relabel episode (current goal)")
        self.relabel_all = g.add_button("Relabel all of this object")
        self._episodes: dict[str, dict] = {}
        self._ds_names: list[str] = []

        self.refresh_btn.on_click(lambda ev: self.reload(ev))
        self.ds.on_update(lambda ev: self.reload(ev, keep_ds=True))
        self.ep.on_update(lambda ev: self._select(ev))
        self.frame.on_update(lambda ev: self._show_frame(ev))
        self.good.on_click(lambda ev: self._tag(ev, add=["good"], remove=["bad"]))
        self.bad.on_click(lambda ev: self._tag(ev, add=["bad"], remove=["good"]))
        self.untag.on_click(lambda ev: self._tag(ev, add=[], remove=["good", "bad"]))

        @self.delete.on_click
        def _(ev):
            eid = self._eid()
            if eid:
                self.ctx.run(ev, "ds_delete", dataset=self.ds.value, episodes=[eid],
                             on_ok=lambda r: self.reload(ev, keep_ds=True), ok_title="deleted (undo possible)")

        @self.undo.on_click
        def _(ev):
            self.ctx.run(ev, "ds_undo", dataset=self.ds.value, on_ok=lambda r: self.reload(ev, keep_ds=True))

        @self.relabel.on_click
        def _(ev):
            eid = self._eid()
            if eid:
                self.ctx.run(ev, "ds_relabel", dataset=self.ds.value, episodes=[eid],
                             on_ok=lambda r: self.reload(ev, keep_ds=True), ok_title="relabelled")

        @self.relabel_all.on_click
        def _(ev):
            self.ctx.run(ev, "ds_relabel", dataset=self.ds.value, episodes=None,
                         on_ok=lambda r: (self.ctx.notify(ev, "relabelled", f"{len(r['relabelled'])} episodes"),
                                          self.reload(ev, keep_ds=True)))

    # ---------------------------------------------------------------- helpers
    def _eid(self) -> str | None:
        lab = self.ep.value
        return None if lab not in self._episodes else self._episodes[lab]["id"]

    @staticmethod
    def _label(e: dict) -> str:
        tags = ",".join(t for t in e["tags"] if t) or "-"
        return f"{e['kind']} · {e['samples']} · {tags} · {e['id'][:8]}"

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
            prev = self._eid()
            self._episodes = {self._label(e): e for e in eps}
            labels = list(self._episodes) or ["—"]
            self.ep.options = tuple(labels)
            sel = next((lab for lab, e in self._episodes.items() if e["id"] == prev), labels[0])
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
                                f"{' · relabelled' if e['relabelled'] else ''}  \n`{e['file']}`")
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
            self.ctx.run(ev, "ds_tag", dataset=self.ds.value, episode=eid, add=add, remove=remove,
                         on_ok=lambda r: self.reload(ev, keep_ds=True))

    def on_workcell(self, wc) -> None:
        pass

    def refresh(self, snap: dict) -> None:
        if not self._ds_names:
            self._ds_names = ["…"]
            self.reload(None)
