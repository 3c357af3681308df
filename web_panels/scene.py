"""Scene panel: object choice, seed / randomise, arm reset, distractors."""
from __future__ import annotations

from web_panels.base import Panel, deg, mm


class ScenePanel(Panel):
    key, title = "scene", "Scene"

    def build(self) -> None:
        g = self.gui
        names = [o["name"] for o in self.ctx.app.store.objects()]
        cur = self.ctx.app.snapshot().get("object") or names[0]
        self.obj = g.add_dropdown("Object", names, initial_value=cur if cur in names else names[0])
        self.seed = g.add_number("Seed", 0, min=0, max=2**31 - 1, step=1)
        self.load = g.add_button("Load object + seed", icon=None)
        self.rand = g.add_button("Randomise (next seed)")
        self.reset = g.add_button("Reset arm")
        self.ndist = g.add_slider("Distractors", min=0, max=8, step=1, initial_value=5)
        self.shuffle = g.add_button("Place distractors")
        self.info = g.add_markdown("")

        @self.load.on_click
        def _(ev):
            self.ctx.run(ev, "scene", object=self.obj.value, seed=int(self.seed.value), ok_title="scene loaded")

        @self.rand.on_click
        def _(ev):
            self.ctx.run(ev, "scene", on_ok=lambda r: setattr(self.seed, "value", r["seed"]))

        @self.reset.on_click
        def _(ev):
            self.ctx.run(ev, "reset")

        @self.shuffle.on_click
        def _(ev):
            self.ctx.run(ev, "distractors", n=int(self.ndist.value))

    def refresh(self, snap: dict) -> None:
        s = snap["socket_pose"]
        md = (f"**{snap['object']}** (symmetry {snap['symmetry']}), seed {snap['seed']}  \n"
              f"socket at ({mm(s[0])}, {mm(s[1])}) mm, top {mm(s[2])} mm, yaw {deg(s[3])}°  \n"
              f"{snap['n_distractors']} distractors")
        self.set_if_changed(self.info, "content", md)
