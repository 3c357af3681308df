"""Shared panel plumbing: submitting commands on behalf of a browser client, notifying it."""
from __future__ import annotations

import logging
import math

import numpy as np

from studio.errors import StudioError

log = logging.getLogger(__name__)


def upscale(img: np.ndarray, min_px: int = 192) -> np.ndarray:
    """Pixel-double small wrist views for display (no smoothing: the pixels are the data)."""
    k = max(1, min_px // img.shape[0])
    return img if k == 1 else np.repeat(np.repeat(img, k, axis=0), k, axis=1)


def mm(x: float) -> str:
    return f"{x * 1000:.1f}"


def deg(a: float) -> str:
    return f"{math.degrees(a):.1f}"


def pose_md(p) -> str:
    """(x, y, z, psi) m / rad → 'x, y, z mm, psi°' for people."""
    return f"({mm(p[0])}, {mm(p[1])}, {mm(p[2])}) mm, ψ {deg(p[3])}°"


class PanelContext:
    def __init__(self, app, server, view):
        self.app, self.server, self.view = app, server, view

    @staticmethod
    def client(event) -> str:
        cid = getattr(event, "client_id", None) if event is not None else None
        return f"web-{cid}" if cid is not None else "web"

    def notify(self, event, title: str, body: str, error: bool = False) -> None:
        client = getattr(event, "client", None)
        if client is None:
            return
        try:
            client.add_notification(title, body, auto_close_seconds=6.0 if error else 3.0,
                                    color="red" if error else "green")
        except Exception:
            log.debug("notification failed", exc_info=True)

    def run(self, event, op: str, on_ok=None, ok_title: str | None = None, **kw):
        """Submit op for this event's client; report refusals to that client."""
        try:
            fut = self.app.submit(op, self.client(event), **kw)
        except StudioError as e:
            self.notify(event, f"{op}: refused", str(e), error=True)
            return None

        def done(f):
            try:
                res = f.result()
            except StudioError as e:
                self.notify(event, f"{op}: refused", str(e), error=True)
                return
            except Exception as e:  # a bug: show it, keep the GUI alive
                self.notify(event, f"{op}: failed", f"{type(e).__name__}: {e}", error=True)
                return
            if ok_title:
                self.notify(event, ok_title, "")
            if on_ok is not None:
                try:
                    on_ok(res)
                except Exception:
                    log.exception("panel callback after %s failed", op)

        fut.add_done_callback(done)
        return fut

    def start_job(self, event, kind: str, params: dict):
        """Validate and queue a job (same path as POST /api/jobs). Returns the Job or None."""
        from studio.job_runners import prepare

        try:
            clean, run = prepare(self.app, kind, params)
            return self.app.jobs.submit(kind, clean, run)
        except StudioError as e:
            self.notify(event, f"{kind}: refused", str(e), error=True)
            return None


class Panel:
    """One tab of the main panel."""

    key = ""
    title = ""

    def __init__(self, ctx: PanelContext):
        self.ctx = ctx
        self.gui = ctx.server.gui

    def build(self) -> None:
        raise NotImplementedError

    def refresh(self, snap: dict) -> None:
        """UI thread, 4 Hz: update texts and bars from the published snapshot."""

    def on_workcell(self, wc) -> None:
        """Sim thread: a new Workcell was built."""

    @staticmethod
    def set_if_changed(handle, attr: str, value) -> None:
        if getattr(handle, attr) != value:
            setattr(handle, attr, value)
