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


#: What each command does, in the words a refusal's title uses ("Cannot change the scene").
ACTIONS = {"scene": "change the scene", "reset": "reset the arm", "distractors": "place the distractors",
           "goal": "register the goal", "teleop_target": "move the arm", "teleop_jog": "jog the arm", "teleop_stop": "stop",
           "teleop_settings": "change the teleop settings", "rec_start": "start recording",
           "rec_stop": "stop recording", "insert": "start the insertion", "run_stop": "stop the insertion",
           "load_policy": "load the policy", "take_control": "take control",
           "ds_list": "list the datasets", "ds_episodes": "list the episodes", "ds_frame": "show the frame",
           "ds_tag": "tag the episode", "ds_delete": "delete the episode", "ds_undo": "undo the delete",
           "ds_relabel": "relabel", "ds_relabel_undo": "undo the relabel",
           "sweep": "start the sweep", "finetune": "start the fine-tune", "train": "start the training",
           "eval": "start the evaluation"}


def refused_title(op: str) -> str:
    return f"Cannot {ACTIONS.get(op, op.replace('_', ' '))}"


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

    def busy(self, event, title: str):
        """A 'working…' notification with a spinner for a long action; `.remove()` it."""
        client = getattr(event, "client", None)
        if client is None:
            return None
        try:
            return client.add_notification(title, "working…", loading=True, with_close_button=False)
        except Exception:
            log.debug("notification failed", exc_info=True)
            return None

    def run(self, event, op: str, on_ok=None, ok_title: str | None = None, busy: str | None = None, **kw):
        """Submit op for this event's client; report refusals to that client in plain
        words. busy: a title for a spinner shown until the command answers (long actions)."""
        try:
            fut = self.app.submit(op, self.client(event), **kw)
        except StudioError as e:
            self.notify(event, refused_title(op), str(e), error=True)
            return None
        spinner = self.busy(event, busy) if busy else None

        def done(f):
            if spinner is not None:
                try:
                    spinner.remove()
                except Exception:
                    pass
            try:
                res = f.result()
            except StudioError as e:
                self.notify(event, refused_title(op), str(e), error=True)
                return
            except Exception as e:  # a bug: show it, keep the GUI alive
                self.notify(event, f"Failed to {ACTIONS.get(op, op)}", f"{type(e).__name__}: {e}", error=True)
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
        from studio.jobs import submit_job

        try:
            return submit_job(self.app, kind, params)
        except StudioError as e:
            self.notify(event, refused_title(kind), str(e), error=True)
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

    def auto_name_field(self, field, name: str) -> None:
        """A dataset / output name field that follows the loaded object until the user types
        into it: set it to `name` unless its value is the user's own."""
        auto = getattr(field, "_auto_value", None)
        if not field.value.strip() or field.value == auto:
            field.value = name
            field._auto_value = name

    @staticmethod
    def set_if_changed(handle, attr: str, value) -> None:
        if getattr(handle, attr) != value:
            setattr(handle, attr, value)
