"""Pressing and dragging the Teleop gizmo in the real page with Playwright (tests, benches).

The page's 3-D view is a perspective camera that viser reports: server-side as a client's
`camera` (an in-process studio), or as the `ViewerCameraMessage` the page sends over its
websocket (a `studio serve` subprocess: `CameraWatch`). Either has `wxyz` (camera → world,
OpenCV axes), `position` and the vertical `fov`; the canvas fills the page between the left
(camera) panel and the right panels, so pixels are taken about its bounding box's centre.
"""
from __future__ import annotations

import math
import time

import numpy as np

#: Two drawn frames: the page hit-tests against the gizmo's pose of its last drawn frame,
#: and software WebGL draws about one frame a second on a loaded machine.
TWO_FRAMES_JS = "() => new Promise(r => requestAnimationFrame(() => requestAnimationFrame(r)))"


def project(cam, box: dict, p_world) -> tuple[float, float]:
    """World point → page pixels through the page's camera `cam` (canvas bounding box `box`)."""
    import viser.transforms as vtf

    R = vtf.SO3(np.asarray(cam.wxyz)).as_matrix()
    pc = R.T @ (np.asarray(p_world, float) - np.asarray(cam.position))
    f = box["height"] / 2 / math.tan(cam.fov / 2)
    return (box["x"] + box["width"] / 2 + f * pc[0] / pc[2], box["y"] + box["height"] / 2 + f * pc[1] / pc[2])


def wait_frames(page) -> None:
    page.evaluate(TWO_FRAMES_JS)


def drag(page, start, end, steps: int = 5, pause: float = 0.05) -> None:
    """Press at `start` (page pixels), move to `end` in `steps` equal moves `pause` s apart,
    release there."""
    (x0, y0), (x1, y1) = start, end
    page.mouse.move(x0, y0)
    page.mouse.down()
    for k in range(1, steps + 1):
        page.mouse.move(x0 + (x1 - x0) * k / steps, y0 + (y1 - y0) * k / steps)
        time.sleep(pause)
    page.mouse.up()


class CameraWatch:
    """The latest camera the page reported to its server (decoded from the websocket frames
    the page sends); attach before `page.goto`."""

    def __init__(self, page):
        self.camera = None
        self.n = 0
        page.on("websocket", self._on_ws)

    def _on_ws(self, ws) -> None:
        ws.on("framesent", self._on_frame)

    def _on_frame(self, payload) -> None:
        from viser.infra._messages import Message

        if not isinstance(payload, (bytes, bytearray)):
            return
        try:
            m = Message.deserialize(bytes(payload))
        except Exception:           # not one message (or not viser's): not a camera
            return
        if type(m).__name__ == "ViewerCameraMessage":
            self.camera, self.n = m, self.n + 1
