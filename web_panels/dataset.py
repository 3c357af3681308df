"""Dataset panel: many episodes at once — a paged grid of cards (thumbnail, id, kind,
samples, tags, success label, quality flags), filtered by tag, flag and label — then the
selected episode: scrub frames (both images + labels); tag good / bad; delete with undo;
relabel against the current goal with undo (a goal override in the index: Δp is derived
from stored poses when read, so nothing is recollected). Below the frame, the selected
episode's Δp over time: Δx, Δy, Δz (mm) and Δψ (deg) of every sample against time (command
`ds_delta_p`, GET /api/datasets/{name}/episodes/{id}/delta_p), two uPlot charts created once
and updated together.

"Tag flagged episodes 'bad'" tags every episode the quality check flags (command
`ds_tag_flagged`, POST /api/datasets/{name}/tag-flagged, the CLI's `studio dataset check
--tag-flagged bad`); "Undo tag change" reverts it, or the last tag button (POST .../tags/undo).
The filters are data.curation.EpisodeFilter's, as in `studio dataset browse`.

The grid is one page of the `browse_dataset` command (studio.ops_dataset.ds_browse, also
GET /api/datasets/{name}/browse): the flags are `studio dataset check`'s, computed in the
background (cards say "checking…" until then, and the page refreshes every 2 s meanwhile);
the Episode selector lists the page's episodes, so paging and filtering choose what to scrub.

Relabelling is refused for episodes recorded at another socket placement unless the
override box is ticked (then the answer warns). The list refreshes by itself when a
recording or a job finishes, and every 15 s."""
from __future__ import annotations

import html
import time

import numpy as np

from data.curation import format_delta_p_summary
from web_panels.base import Panel, upscale

BLANK = np.full((192, 192, 3), 30, np.uint8)
AUTO_REFRESH_S = 15.0
CHECKING_REFRESH_S = 2.0      # while quality flags are still being computed
PAGE_SIZES = ("12", "24", "48", "96")
ALL_TAGS, ALL_FLAGS, ALL_LABELS = "all tags", "all episodes", "all labels"
FLAG_TEXT = {"any": "flagged (any check)", "none": "no flags"}
BULK_TAG = "bad"
#: the position chart of the Δp-over-time plots: (series name, colour)
DP_POS = (("Δx", "#e8590c"), ("Δy", "#2f9e44"), ("Δz", "#1c7ed6"))


class DatasetPanel(Panel):
    key, title = "dataset", "Dataset"

    def build(self) -> None:
        g = self.gui
        self.ds = g.add_dropdown("Dataset", ["—"])
        with g.add_folder("Browse episodes", expand_by_default=True):
            self.f_tag = g.add_dropdown("Tag", [ALL_TAGS])
            self.f_flag = g.add_dropdown("Flag", [ALL_FLAGS])
            self.f_label = g.add_dropdown("Label", [ALL_LABELS])
            self.per_page = g.add_dropdown("Per page", PAGE_SIZES, initial_value="24")
            self.pager = g.add_button_group("Page", ("Previous page", "Next page"))
            self.page_md = g.add_markdown("")
            self.tag_flagged = g.add_button(f"Tag flagged episodes '{BULK_TAG}'")
            self.grid = g.add_html("")
        self.ep = g.add_dropdown("Episode", ["—"])
        self.summary = g.add_markdown("")
        self.frame = g.add_slider("Frame", min=0, max=1, step=1, initial_value=0)
        self.img_a = g.add_image(BLANK, label="wrist_a", format="jpeg")
        self.img_b = g.add_image(BLANK, label="wrist_b", format="jpeg")
        self.labels = g.add_markdown("")
        # Δp over time of the selected episode; blank until one is selected (the viser client
        # breaks on zero-length uPlot data)
        self.dp_pos = g.add_uplot(self._dp_blank(3), ({"label": "t (s)"}, *({"label": f"{n} (mm)", "stroke": c,
                                                                          "width": 2} for n, c in DP_POS)),
                                  title="Δp over time: Δx, Δy, Δz (mm)", height=175, padding=(8, 8, 0, 0),
                                  axes=({"size": 34}, {"size": 48}), scales={"x": {"time": False}})
        self.dp_yaw = g.add_uplot(self._dp_blank(1), ({"label": "t (s)"}, {"label": "Δψ (deg)", "stroke": "#7048e8",
                                                                           "width": 2}),
                                  title="Δψ (deg)", height=130, padding=(8, 8, 0, 0), legend={"show": False},
                                  axes=({"size": 40, "label": "t (s)", "labelSize": 16}, {"size": 48}),
                                  scales={"x": {"time": False}})
        self._dp_episode: str | None = None       # whose Δp the charts show
        self._dp_key: tuple | None = None
        self.tags = g.add_button_group("Tag", ("good", "bad", "clear"))
        self.tags_undo = g.add_button("Undo tag change")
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
        self._offset = 0
        self._filters: dict[str, dict[str, str | None]] = {"tag": {ALL_TAGS: None}, "flag": {ALL_FLAGS: None},
                                                           "label": {ALL_LABELS: None}}
        self._page: dict | None = None            # the last browse answer
        self._pending = 0                         # episodes whose flags are still being computed

        for box in (self.f_tag, self.f_flag, self.f_label, self.per_page):
            box.on_update(lambda ev: self._refilter(ev))

        @self.pager.on_click
        def _(ev):
            lim = int(self.per_page.value)
            n = (self._page or {}).get("matching", 0)
            if ev.target.value == "Next page":
                if self._offset + lim < n:
                    self._offset += lim
            else:
                self._offset = max(0, self._offset - lim)
            self.reload(ev, keep_ds=True)

        self.refresh_btn.on_click(lambda ev: self.reload(ev))
        self.ds.on_update(lambda ev: self._refilter(ev))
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

        @self.tag_flagged.on_click
        def _(ev):
            def ok(r):
                n, new = len(r["flagged"]), len(r["added"])
                self.ctx.notify(ev, f"tagged {n} flagged episode{'s' if n != 1 else ''} '{r['tag']}'",
                                f"{new} newly tagged; Undo tag change reverts it" if n else "no episode is flagged")
                self.reload(ev, keep_ds=True)
            self._select_after = self._eid()
            self.ctx.run(ev, "ds_tag_flagged", dataset=self.ds.value, tag=BULK_TAG, on_ok=ok)

        @self.tags_undo.on_click
        def _(ev):
            self._select_after = self._eid()
            self.ctx.run(ev, "ds_tags_undo", dataset=self.ds.value, ok_title="tag change undone",
                         on_ok=lambda r: self.reload(ev, keep_ds=True))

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

    @staticmethod
    def _dp_blank(n: int) -> tuple:
        return (np.array([0.0, 1.0]), *(np.full(2, np.nan) for _ in range(n)))

    def _show_delta_p(self, ev, e: dict | None) -> None:
        """The charts show the Δp of episode e (a browse row); fetched again only when another
        episode is selected or its goal (a relabel) or length changed."""
        key = None if e is None else (self.ds.value, e["id"], tuple(e["p_goal"]), e["samples"])
        if key == self._dp_key:
            return
        self._dp_key = key
        eid = None if e is None else e["id"]
        self._dp_episode = eid
        if eid is None:
            with self.ctx.server.atomic():
                self.dp_pos.data, self.dp_yaw.data = self._dp_blank(3), self._dp_blank(1)
            return

        def got(d):
            if d["episode"] != self._dp_episode:     # another episode was selected meanwhile
                return
            t = np.asarray(d["t_s"], float)
            if t.size == 0:
                pos, yaw = self._dp_blank(3), self._dp_blank(1)
            else:
                pos = (t, *(np.asarray(d[k], float) for k in ("dx_mm", "dy_mm", "dz_mm")))
                yaw = (t, np.asarray(d["dpsi_deg"], float))
            with self.ctx.server.atomic():
                self.dp_pos.data, self.dp_yaw.data = pos, yaw

        self.ctx.run(ev, "ds_delta_p", dataset=self.ds.value, episode=eid, on_ok=got)

    def _eid(self) -> str | None:
        lab = self.ep.value
        return None if lab not in self._episodes else self._episodes[lab]["id"]

    @staticmethod
    def _label(e: dict) -> str:
        tags = ",".join(t for t in e["tags"] if t) or "-"
        out = f" · {e['outcome']}" if e.get("outcome") else ""
        return f"{e['kind']} · {e['samples']} · {tags}{out}{' · relabelled' if e['relabelled'] else ''} · {e['id'][:8]}"

    def _refilter(self, ev) -> None:
        """A filter, the page size or the dataset changed: back to the first page."""
        self._offset = 0
        self.reload(ev, keep_ds=True)

    def _value(self, what: str, box) -> str | None:
        return self._filters[what].get(box.value)

    def reload(self, ev=None, keep_ds: bool = False) -> None:
        def got_list(lst):
            names = [d["name"] for d in lst] or ["—"]
            self._ds_names = names
            if tuple(self.ds.options) != tuple(names):
                self.ds.options = tuple(names)
            if self.ds.value not in names:
                self.ds.value = names[0]
            if self.ds.value != "—":
                self.ctx.run(ev, "browse_dataset", dataset=self.ds.value, tag=self._value("tag", self.f_tag),
                             flag=self._value("flag", self.f_flag), outcome=self._value("label", self.f_label),
                             offset=self._offset, limit=int(self.per_page.value), thumbs=True, on_ok=got_page)
            else:
                self._page = None
                self.page_md.content = "no datasets yet (record or sweep one)"
                self.grid.content = ""

        def got_page(pg):
            if pg["offset"] > 0 and not pg["episodes"] and pg["matching"]:   # the page emptied (deletes)
                self._offset = max(0, (pg["matching"] - 1) // pg["limit"] * pg["limit"])
                self.reload(ev, keep_ds=True)
                return
            self._page = pg
            self._pending = pg["quality"]["pending"]
            self._set_filters(pg)
            want = self._select_after or self._eid()
            self._select_after = None
            self._episodes = {self._label(e): e for e in pg["episodes"]}
            labels = list(self._episodes) or ["—"]
            if tuple(self.ep.options) != tuple(labels):
                self.ep.options = tuple(labels)
            sel = next((lab for lab, e in self._episodes.items() if e["id"] == want), labels[0])
            self.ep.value = sel
            self._render_page()
            self._select(ev)

        self.ctx.run(ev, "ds_list", on_ok=got_list)

    def _set_filters(self, pg: dict) -> None:
        """Filter choices with their counts over the whole dataset; the chosen filter stays."""
        from data.quality import CHECKS

        n = pg["total"]
        tag = {ALL_TAGS: None, **{f"{t} ({k})": t for t, k in pg["tags"].items()}}
        fl, q = pg["flags"], pg["quality"]
        flag = {ALL_FLAGS: None, f"{FLAG_TEXT['any']} ({q['flagged']})": "any",
                f"{FLAG_TEXT['none']} ({q['checked'] - q['flagged']})": "none",
                **{f"{c} ({fl[c]})": c for c in (*CHECKS, "unreadable") if fl.get(c)}}
        lab = {ALL_LABELS: None, **{f"{o} ({k})": o for o, k in pg["outcomes"].items() if k}}
        for what, box, opts in (("tag", self.f_tag, tag), ("flag", self.f_flag, flag), ("label", self.f_label, lab)):
            cur = self._filters[what].get(box.value)
            if cur is not None and cur not in opts.values():
                opts[f"{cur} (0)"] = cur              # keep a chosen filter that now matches nothing
            self._filters[what] = opts
            if tuple(box.options) != tuple(opts):
                box.options = tuple(opts)
            want = next(k for k, v in opts.items() if v == cur)
            if box.value != want:
                box.value = want
        lo = pg["offset"] + 1 if pg["episodes"] else 0
        hi = pg["offset"] + len(pg["episodes"])
        filt = "" if pg["matching"] == n else f" (filtered from {n})"
        qtxt = (f"quality flags: checking… {q['checked']}/{n}" if q["pending"] else
                f"quality: {q['flagged']} of {n} flagged")
        self.set_if_changed(self.page_md, "content", f"**{lo}–{hi} of {pg['matching']}**{filt} · {qtxt}")

    def _render_page(self) -> None:
        """The page's cards as HTML (every text escaped: tags are whatever users typed)."""
        pg = self._page
        if pg is None:
            return
        sel = self._eid()
        cards = []
        for e in pg["episodes"]:
            esc = html.escape
            th = e.get("thumbnail") or {}
            img = (f'<img src="data:image/jpeg;base64,{th["jpeg_b64"]}" alt="wrist_a frame {th["index"]}" '
                   'style="width:100%;aspect-ratio:1;image-rendering:pixelated;display:block">'
                   if th.get("jpeg_b64") else '<div style="width:100%;aspect-ratio:1;background:#333"></div>')
            tags = ", ".join(esc(t) for t in e["tags"]) or "—"
            out = e.get("outcome")
            lab = (f'<span style="color:{"#2f9e44" if out == "success" else "#e03131"}">{esc(out)}</span>'
                   if out else '<span style="color:#868e96">unlabelled</span>')
            if e["flags"] is None:
                fl = '<span style="color:#868e96">checking…</span>'
            elif e["flags"]:
                fl = "".join(f'<span title="{esc(f["detail"])}" style="background:#e03131;color:#fff;border-radius:3px;'
                             f'padding:0 3px;margin-right:2px">{esc(f["check"])}'
                             f'{" ×" + str(f["n_frames"]) if f["n_frames"] else ""}</span>' for f in e["flags"])
            else:
                fl = '<span style="color:#2f9e44">no flags</span>'
            border = "2px solid #1c7ed6" if e["id"] == sel else "1px solid #ced4da"
            cards.append(f'<div class="ds-card" data-id="{esc(e["id"])}" style="border:{border};border-radius:4px;'
                         f'padding:3px;font-size:11px;line-height:1.3;overflow:hidden">{img}'
                         f'<div><b>{esc(e["id"][:8])}</b> {esc(e["kind"])} · {e["samples"]}</div>'
                         f'<div>{tags} · {lab}{" · relabelled" if e["relabelled"] else ""}</div><div>{fl}</div></div>')
        body = ('<div class="ds-grid" style="display:grid;grid-template-columns:repeat(4,minmax(0,1fr));gap:4px">'
                + "".join(cards) + "</div>") if cards else "<p>no episode matches the filters</p>"
        self.set_if_changed(self.grid, "content", body)

    def _select(self, ev) -> None:
        e = self._episodes.get(self.ep.value)
        self._render_page()              # the selected card is outlined
        self._show_delta_p(ev, e)
        if e is None:
            self.summary.content = "no episodes"
            return
        flags = e.get("flags")
        ftxt = ("flags: checking…" if flags is None else "flags: none" if not flags else "flags: " + "; ".join(
            f"**{f['check']}** ({f['n_frames'] or 'whole episode'}{' frames' if f['n_frames'] else ''}): {f['detail']}"
            for f in flags))
        self.summary.content = (f"**{e['object']}** {e['kind']} · **{e['samples']}** samples · {e['duration_s']:.1f} s · "
                                f"{e['hz']:.0f} Hz  \ntags: {', '.join(e['tags']) or '—'} · label: "
                                f"{e.get('outcome') or 'unlabelled'}"
                                f"{' · **relabelled**' if e['relabelled'] else ''}  \n{ftxt}  \n"
                                f"Δp start→end: {format_delta_p_summary(e.get('delta_p'))}  \n`{e['file']}`")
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
        """Reload by itself when a recording was saved or a job ended, and every 15 s (every
        2 s while quality flags are being computed)."""
        rec = snap["recording"]
        jobs = tuple((j.id, j.state) for j in self.ctx.app.jobs.list())
        key = (tuple(rec.get("files", [])), rec.get("active"), jobs)
        now = time.monotonic()
        if key != self._last_key or now >= self._next_auto:
            self._last_key = key
            self._next_auto = now + (CHECKING_REFRESH_S if self._pending else AUTO_REFRESH_S)
            self.reload(None, keep_ds=True)
