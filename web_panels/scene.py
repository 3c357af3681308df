"""Scene panel: object choice, seed / randomise, arm reset, distractors.

The seed field and the distractor slider show the live scene (whoever changed it: this
page, another browser, the API) until the user edits them."""
from __future__ import annotations

from sim.scene import N_DISTRACTOR_SLOTS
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
        # the scene's own count from the start (not a fixed 5 until the first refresh)
        self.ndist = g.add_slider("Distractors", min=0, max=N_DISTRACTOR_SLOTS, step=1,
                                  initial_value=int(self.ctx.app.snapshot().get("n_distractors") or 0))
        self.shuffle = g.add_button("Place distractors")
        self.info = g.add_markdown("")
        self._edited: set[str] = set()       # fields the user changed since the last scene
        self._shown: tuple | None = None

        def edited(name):
            def cb(ev):
                if getattr(ev, "client_id", None) is not None:
                    self._edited.add(name)
            return cb

        self.seed.on_update(edited("seed"))
        self.ndist.on_update(edited("ndist"))
        self.obj.on_update(edited("obj"))

        @self.load.on_click
        def _(ev):
            self._edited.clear()
            self.ctx.run(ev, "scene", object=self.obj.value, seed=int(self.seed.value), ok_title="scene loaded",
                         busy=f"Loading {self.obj.value} (seed {int(self.seed.value)})")

        @self.rand.on_click
        def _(ev):
            self._edited.clear()
            self.ctx.run(ev, "scene", busy="Randomising the scene")

        @self.reset.on_click
        def _(ev):
            self.ctx.run(ev, "reset")

        @self.shuffle.on_click
        def _(ev):
            self._edited.discard("ndist")
            self.ctx.run(ev, "distractors", n=int(self.ndist.value))

    def on_workcell(self, wc) -> None:
        """Sim thread: a new scene. Its goal marker goes unless the goal carried over."""
        v = self.ctx.view
        if self.ctx.app.goal is None and getattr(v, "goal_frame", None) is not None:
            v.goal_frame.visible = False
            if v.goal_ghost is not None:
                v.goal_ghost.visible = False

    def refresh(self, snap: dict) -> None:
        key = (snap["object"], snap["seed"], snap["n_distractors"])
        if key != self._shown:
            self._shown = key
            self._edited.clear()
        if "seed" not in self._edited:
            self.set_if_changed(self.seed, "value", int(snap["seed"]))
        if "ndist" not in self._edited:
            self.set_if_changed(self.ndist, "value", int(snap["n_distractors"]))
        if self.obj.value != snap["object"] and snap["object"] in self.obj.options and "obj" not in self._edited:
            self.obj.value = snap["object"]
        s = snap["socket_pose"]
        md = (f"**{snap['object']}** (symmetry {snap['symmetry']}), seed {snap['seed']}  \n"
              f"socket at ({mm(s[0])}, {mm(s[1])}) mm, top {mm(s[2])} mm, yaw {deg(s[3])}°  \n"
              f"{snap['n_distractors']} distractors")
        for note in snap.get("object_notes") or ():     # what the loader changed in the file
            md += f"  \n⚠ {note}"
        self.set_if_changed(self.info, "content", md)
