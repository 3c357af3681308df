"""The browser front end: a viser server showing the live workcell, both wrist cameras and
the panels of `web_panels`.

Scene sync uses mjviser (`mjviser.ViserMujocoScene`): it turns the MuJoCo model's geoms
into viser meshes once per Workcell (object / seed change) and afterwards only sends body
poses, batched per geometry, inside `server.atomic()`. Overlays (teleop gizmo, goal
ghost, diffusion-sample ghost frames, controller target) are viser handles created once
and moved in place. All of it is driven from the sim thread through the listener hooks of
`studio.app.StudioApp` (on_workcell / on_frame / on_tick ...), so the Workcell is read only
by its owner; GUI callbacks only submit commands. A UI thread refreshes panel text and
progress bars from the published snapshot at 4 Hz.

The arm is drawn with the Panda's own visual meshes (`studio.arm_meshes`, when the
`example-robot-data` package is installed; else the sim's capsules), placed per frame at
the MuJoCo bodies' poses; the physics and the wrist cameras never see them. Distractor
slots the scene does not use (parked below the floor by `Workcell.shuffle_distractors`)
are hidden, not drawn under the grid. During an insertion the gizmo is hidden (teleop is
refused then anyway) so the diffusion-sample ghosts are not covered by it: the gizmo draws
without depth test, on top of everything.

Frames: viser's world = MuJoCo's world (z up, metres). The gizmo is a yaw-only frame at
the TCP target: translate along x / y / z, rotate about z; tilts are snapped away.
"""
from __future__ import annotations

import contextlib
import logging
import math
import os
import threading
import time

import numpy as np

from web_panels.base import upscale

log = logging.getLogger(__name__)

BLANK = np.full((192, 192, 3), 40, np.uint8)
#: A distractor slot below this z (m) is parked (unused): `Workcell.shuffle_distractors`
#: puts unused slots at z = -1 m.
PARKED_BELOW_Z = -0.5


def yaw_wxyz(psi: float) -> tuple[float, float, float, float]:
    return (math.cos(psi / 2), 0.0, 0.0, math.sin(psi / 2))


def wxyz_yaw(wxyz) -> float:
    w, x, y, z = (float(v) for v in wxyz)
    return math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))


@contextlib.contextmanager
def _handshake_guard(check):
    """While viser starts its server, have ``websockets.asyncio.server.serve`` run `check`
    before viser's own ``process_request`` on every HTTP request and websocket handshake.

    viser 1.1 builds its websockets server inside its background thread with a fixed
    ``process_request`` (its static file server) and no hook of its own; the handshake is
    the one place to refuse a foreign Host or Origin before a client gets the scene.
    ViserServer() returns only after that server is bound, so the wrapper is in place for
    exactly that call. Yields an Event set once the check was installed.

    The same wrapper runs viser's connection handler through `_clearing_frame`, which drops
    each finished handler's locals (a client's whole state would otherwise stay in a
    reference cycle until a rare full garbage collection)."""
    import websockets.asyncio.server as wss

    original = wss.serve
    installed = threading.Event()

    class guarded_serve(original):
        def __init__(self, handler, *args, process_request=None, **kw):
            inner = process_request

            def process(connection, request):
                refused = check(connection, request)
                if refused is not None:
                    return refused
                return inner(connection, request) if inner is not None else None

            installed.set()
            if os.environ.get(KEEP_CYCLES_ENV) != "1":
                handler = _clearing_frame(handler)
            super().__init__(handler, *args, process_request=process, **kw)

    with _GUARD_LOCK:
        wss.serve = guarded_serve
        try:
            yield installed
        finally:
            wss.serve = original


_GUARD_LOCK = threading.Lock()
#: set to 1 to leave viser's connection handler as it is (the "before" of
#: `bench/bench_soak.py --reconnects`: each client's state kept in a reference cycle)
KEEP_CYCLES_ENV = "STUDIO_WS_KEEP_CYCLES"


def _clearing_frame(handler):
    """`handler` (viser's per-connection coroutine function), whose frame is cleared once it
    has finished.

    viser 1.1's handler ends a connection by catching the ``ConnectionClosed`` that
    ``asyncio.gather`` re-raises from the message consumer task: the exception's traceback
    then holds the handler's frame, whose locals hold that task (and so the exception):
    a reference cycle that keeps the client's connection, its two producer tasks and their
    frames, the windows of messages they were sending and their binary buffers.
    Reference counting never frees a cycle, and CPython runs the full collection that
    would only once the objects pending in the oldest generation reach a quarter of the
    long-lived ones (a studio holds about 300,000: some 1,600 reconnects between two), so
    `studio serve` grew by about 110 kB per reconnect (docs/RELIABILITY.md). Clearing the
    finished frame breaks the cycle and everything goes at once: 4 kB per reconnect.

    websockets 16 has a smaller cycle of its own: the connection holds its keepalive task,
    which (cancelled when the connection is lost) holds its CancelledError, whose traceback
    holds the keepalive frame, which holds the connection. The task is let go of once it
    has finished."""
    import functools

    def drop_keepalive(connection) -> None:
        task = getattr(connection, "keepalive_task", None)
        if task is not None:
            task.add_done_callback(lambda _t: setattr(connection, "keepalive_task", None))

    @functools.wraps(handler)
    async def run(connection):
        coro = handler(connection)
        frame = coro.cr_frame
        try:
            await coro
        finally:
            try:
                frame.clear()
            except RuntimeError:    # still executing: cannot happen once the await is over
                pass
            drop_keepalive(connection)

    return run


class WebView:
    """Owns the viser server; an app listener (hooks run on the sim thread)."""

    def __init__(self, app, host: str = "127.0.0.1", port: int = 8080, policy=None,
                 proxy_secret: str | None = None, arm_meshes: bool = True, api_port: int | None = None,
                 shadows: bool = True):
        """policy: the `studio.security.OriginPolicy` for the page and its websocket
        (default: loopback names on `port`); proxy_secret: in token mode, the header secret
        only the token gate in front of this (loopback) port knows; arm_meshes: draw the
        Panda's meshes (False, or the package missing: the capsules); api_port: the REST
        API's port, whose keyboard / gamepad box the Teleop panel shows (None: no box);
        shadows: whether a browser's 3-D view starts with the default lights' shadows (each
        client can turn them off in the Teleop panel; software WebGL draws far faster without)."""
        import viser
        from viser import _messages

        from studio.malloc import fix_malloc_thresholds, install_memory_dump
        from studio.security import OriginPolicy, websocket_guard

        self.app = app
        self.api_port = api_port
        self.shadows = bool(shadows)
        fix_malloc_thresholds()     # a reconnecting client must not grow the RSS (studio.malloc)
        install_memory_dump()       # only with $STUDIO_MEMORY_DUMP set (a debugging aid)
        policy = policy or OriginPolicy.for_bind(host, [port], token_mode=False)
        with _handshake_guard(websocket_guard(policy, proxy_secret)) as installed:
            self.server = viser.ViserServer(host=host, port=port, label="EasyInsert Studio", verbose=False)
        if not installed.is_set():      # a viser that no longer serves through websockets.serve
            self.server.stop()
            raise RuntimeError("could not install the Host/Origin check on viser's websocket server")
        if self.server.get_port() != port:
            self.server.stop()
            raise OSError(f"port {port} is in use (viser would have moved to {self.server.get_port()})")
        # No share link: hide the button and drop the request handler.
        self.server.gui.configure_theme(show_share_button=False, control_width="large", show_logo=False)
        try:
            self.server._websock_server.unregister_handler(_messages.ShareUrlRequest)
        except Exception:  # older / newer viser without it: the hidden button is enough
            pass
        self.server.initial_camera.position = (0.95, -0.42, 0.40)
        self.server.initial_camera.look_at = (0.55, 0.0, 0.05)
        self._mj = None
        self._goal_key = None
        self._images_seen = 0
        self._gizmo_dragging = False
        self._last_gizmo_sync = 0.0
        self._distractor_groups: list = []       # (mesh group, its mocap ids) per distractor geometry
        self._arm: dict = {}                     # MuJoCo body name -> GLB handle
        self._arm_ids: list[tuple[int, object]] = []
        if arm_meshes:
            self._build_arm()
        self._build_overlays()
        self._build_gui()
        self.server.on_client_connect(self.panels["teleop"].add_keys_box)
        self.server.on_client_connect(self.panels["teleop"].add_view_options)
        app.add_listener(self)
        self._ui_stop = threading.Event()
        self._ui = threading.Thread(target=self._ui_loop, name="studio-ui", daemon=True)
        self._ui.start()

    # ---------------------------------------------------------------- building
    def _build_arm(self) -> None:
        """One GLB handle per arm body, made once (the arm is the same for every object)."""
        from studio.arm_meshes import load_arm_glbs

        glbs = load_arm_glbs()
        if not glbs:
            return
        for body, glb in glbs.items():
            self._arm[body] = self.server.scene.add_glb(f"/arm/{body}", glb, cast_shadow=True,
                                                        receive_shadow=False)

    def _build_overlays(self) -> None:
        sc = self.server.scene
        self.tcp_frame = sc.add_frame("/overlay/tcp", axes_length=0.04, axes_radius=0.0015)
        self.gizmo = sc.add_transform_controls("/overlay/gizmo", scale=0.075, depth_test=False, line_width=3.0)
        self.goal_frame = sc.add_frame("/overlay/goal", axes_length=0.03, axes_radius=0.0012, visible=False)
        self.goal_ghost = None
        self.samples = sc.add_batched_axes("/overlay/samples", np.tile([1.0, 0, 0, 0], (1, 1)), np.zeros((1, 3)),
                                           axes_length=0.02, axes_radius=0.001, visible=False)
        self.run_target = sc.add_frame("/overlay/run_target", axes_length=0.035, axes_radius=0.002, visible=False)
        self.show_ghosts = True

        self.gizmo.on_update(self._on_gizmo)

    def _on_gizmo(self, event) -> None:
        """A drag of the gizmo: its position and yaw become the teleop target (x, y, z, psi)."""
        h = event.target
        psi = wxyz_yaw(h.wxyz)
        phase = getattr(event, "phase", "update")
        self._gizmo_dragging = phase != "end"
        if phase == "end":            # snap away tilts (only yaw is commanded)
            h.wxyz = yaw_wxyz(psi)
        p = h.position
        self.panels["teleop"].send_target(event, [float(p[0]), float(p[1]), float(p[2]), psi])

    def _build_gui(self) -> None:
        from web_panels import PANEL_CLASSES, PanelContext

        gui = self.server.gui
        ctx = PanelContext(self.app, self.server, self)
        self.ctx = ctx
        cams = gui.add_panel()
        with cams.add_tab("Wrist cameras"):
            self.cam_a = gui.add_image(BLANK, label="wrist_a (cam 0)", format="jpeg", jpeg_quality=85)
            self.cam_b = gui.add_image(BLANK, label="wrist_b (cam 1)", format="jpeg", jpeg_quality=85)
            self.status_md = gui.add_markdown("connecting…")
        try:
            cams.dock_left()
        except Exception:
            pass
        self.panels = {}
        tabs = gui.add_tab_group()
        for cls in PANEL_CLASSES:
            with tabs.add_tab(cls.title):
                p = cls(ctx)
                p.build()
                self.panels[cls.key] = p

    # ------------------------------------------------------------- sim hooks
    def on_workcell(self, app, wc) -> None:
        """A new Workcell (object or seed): rebuild the meshes once."""
        from mjviser import ViserMujocoScene

        with self.server.atomic():
            if self._mj is not None:
                self._remove_mj(self._mj)
            mj = ViserMujocoScene(self.server, wc.model, 1)
            mj.camera_tracking_enabled = False
            # arm capsules are group 3: drawn only when the Panda's meshes are not
            mj.geom_groups_visible = [True, True, True, not self._arm, False, False]
            mj._sync_visibilities()
            self._mj = mj
            self._arm_ids = [(int(wc.model.body(name).id), h) for name, h in self._arm.items()]
            dm = set(int(k) for k in wc.ids.distractor_mocap)
            self._distractor_groups = [(g, np.asarray(g.mocap_ids)) for g in mj._mesh_groups
                                       if g.mocap_ids is not None and set(map(int, g.mocap_ids)) <= dm]
            self._build_goal_ghost(wc)
            self._sync_scene(wc)
        self._goal_key = None
        self._sync_gizmo(wc, force=True)
        for p in self.panels.values():
            p.on_workcell(wc)

    @staticmethod
    def _remove_mj(mj) -> None:
        handles = [g.handle for g in mj._mesh_groups] + list(mj._fixed_geom_handles.values()) \
            + list(mj._fixed_site_handles.values()) + list(mj.site_handles_by_group.values()) \
            + list(mj._decor_handles.values()) + list(mj._hull_fixed_handles.values()) \
            + [h for h, _ in mj._hull_dynamic_handles] + [mj.fixed_bodies_frame]
        for h in handles:
            try:
                h.remove()
            except Exception:
                pass

    def _build_goal_ghost(self, wc) -> None:
        """A translucent copy of the plug, placed at the registered goal."""
        from mjviser.conversions import merge_geoms

        if self.goal_ghost is not None:
            self.goal_ghost.remove()
        mesh = merge_geoms(wc.model, [int(g) for g in wc.ids.plug_geoms])
        # Fixed rotation of the tcp body relative to its yaw-only frame (plug points down).
        R = wc.data.xmat[wc.ids.tcp_body].reshape(3, 3)
        psi = math.atan2(R[1, 0], R[0, 0])
        c, s = math.cos(-psi), math.sin(-psi)
        self._R_fixed = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]]) @ R
        self.goal_ghost = self.server.scene.add_mesh_simple(
            "/overlay/goal_ghost", mesh.vertices.astype(np.float32), mesh.faces.astype(np.uint32),
            color=(60, 220, 120), opacity=0.45, visible=False)

    def _ghost_wxyz(self, psi: float):
        import viser.transforms as vtf

        c, s = math.cos(psi), math.sin(psi)
        Rz = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
        return vtf.SO3.from_matrix(Rz @ self._R_fixed).wxyz

    def _sync_scene(self, wc) -> None:
        """Move the MuJoCo meshes and the arm to wc's state (inside server.atomic()).

        A distractor geometry is shown only while one of its slots is on the table (a parked
        slot sits at z = -1 m); its visibility is set before mjviser's update, which skips
        hidden groups, so a slot coming back is placed in the same message."""
        d = wc.data
        for g, mids in self._distractor_groups:
            placed = bool((d.mocap_pos[mids, 2] > PARKED_BELOW_Z).any())
            if g.handle.visible != placed:
                g.handle.visible = placed
        self._mj.update_from_mjdata(d)
        for bid, h in self._arm_ids:
            h.position = d.xpos[bid]
            h.wxyz = d.xquat[bid]

    def on_frame(self, app, wc, images) -> None:
        with self.server.atomic():
            self._sync_scene(wc)
            p = wc.tcp_pose()
            self.tcp_frame.position = p[:3]
            self.tcp_frame.wxyz = yaw_wxyz(p[3])
            g = app.goal
            key = None if g is None else (tuple(g.p_goal), g.created_unix)
            if key != self._goal_key:
                self._goal_key = key
                vis = g is not None
                if vis:
                    self.goal_frame.position = g.p_goal[:3]
                    self.goal_frame.wxyz = yaw_wxyz(g.p_goal[3])
                    self.goal_ghost.position = g.p_goal[:3]
                    self.goal_ghost.wxyz = self._ghost_wxyz(g.p_goal[3])
                self.goal_frame.visible = vis
                self.goal_ghost.visible = vis and self.panels["goal"].show_ghost
            if images is not None:
                self.cam_a.image = upscale(images[0])
                self.cam_b.image = upscale(images[1])
                self._images_seen += 1
            if app.mode != "teleop" and not self._gizmo_dragging:
                self._sync_gizmo(wc)

    def _sync_gizmo(self, wc, force: bool = False) -> None:
        now = time.monotonic()
        if not force and now - self._last_gizmo_sync < 0.5:
            return
        self._last_gizmo_sync = now
        p = wc.tcp_pose()
        self.gizmo.position = p[:3]
        self.gizmo.wxyz = yaw_wxyz(p[3])

    def on_teleport(self, app, wc) -> None:
        self._sync_gizmo(wc, force=True)

    def on_run_start(self, app, run) -> None:
        # the gizmo draws on top of everything: out of the way of the sample ghosts
        self.gizmo.visible = False
        self.panels["run"].on_run_start(run)

    def on_tick(self, app, tick: dict) -> None:
        from sim.pose import oplus

        p = np.asarray(tick["p_meas"])
        smp = np.asarray(tick["samples"]).reshape(-1, 4)
        g = oplus(p[None], smp)
        with self.server.atomic():
            self.samples.batched_positions = g[:, :3]
            self.samples.batched_wxyzs = np.array([yaw_wxyz(a) for a in g[:, 3]])
            self.samples.visible = self.show_ghosts
            self.run_target.position = tick["p_next"][:3]
            self.run_target.wxyz = yaw_wxyz(tick["p_next"][3])
            self.run_target.visible = self.show_ghosts
        self.panels["run"].on_tick(tick)

    def on_run_end(self, app, run) -> None:
        self.panels["run"].on_run_end(run)
        self._sync_gizmo(app.wc, force=True)
        self.gizmo.visible = True

    # -------------------------------------------------------------- UI loop
    def _ui_loop(self) -> None:
        while not self._ui_stop.wait(0.25):
            snap = self.app.snapshot()
            if not snap:
                continue
            try:
                self._status(snap)
                for p in self.panels.values():
                    p.refresh(snap)
            except Exception:
                log.exception("panel refresh failed")

    def _status(self, snap: dict) -> None:
        from sim.pose import to_mm_deg
        from web_panels.guide import next_step

        p = snap["tcp_pose"]
        live = snap["telemetry"]["live"]
        d = to_mm_deg(live.get("delta_p_goal", live["delta_p_true"]))
        src = "registered goal" if "delta_p_goal" in live else "true goal"
        md = (f"{next_step(snap, self.app)}  \n"
              f"**{snap['object']}** · seed {snap['seed']} · t = {snap['t_sim']:.1f} s · mode **{snap['mode']}**  \n"
              f"TCP ({p[0]*1000:.1f}, {p[1]*1000:.1f}, {p[2]*1000:.1f}) mm, ψ {math.degrees(p[3]):.1f}°  \n"
              f"Δp to {src}: ({d[0]:.1f}, {d[1]:.1f}, {d[2]:.1f}) mm, {d[3]:.1f}°  \n"
              f"{'**contact**' if snap['contact'] else 'free'} · {'**inserted**' if snap['inserted'] else 'not inserted'}"
              f" · driver: {snap['driver'] or 'none'}")
        if md != getattr(self, "_last_status", None):
            self._last_status = md
            self.status_md.content = md

    def stop(self) -> None:
        """Stop updating, then stop the server: a panel refresh or a sim hook that ran after
        the server had stopped queued messages it would never send (viser warns)."""
        self._ui_stop.set()
        self.app.remove_listener(self)
        self._ui.join(5.0)
        self.server.stop()
