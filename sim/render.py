"""Both wrist views in one offscreen pass.

`DualViewRenderer` draws the two cameras into the two halves of one framebuffer (one GL
context, one scene) and reads them back with a single `mjr_readPixels`. Measured against
two `mujoco.Renderer` calls on llvmpipe it is pixel-identical and no faster (3.8 vs 3.6 ms
for both 96 px views under load): read-back cost scales with pixels, not with calls.
"""
from __future__ import annotations

import mujoco
import numpy as np


class DualViewRenderer:
    """Render cameras (cam_a, cam_b) side by side; returns two (H, W, 3) uint8 RGB arrays."""

    def __init__(self, model: mujoco.MjModel, size: int, cameras: tuple[str, str],
                 option: mujoco.MjvOption):
        if 2 * size > model.vis.global_.offwidth or size > model.vis.global_.offheight:
            raise ValueError(f"image size {size} px exceeds the offscreen buffer "
                             f"({model.vis.global_.offwidth}x{model.vis.global_.offheight})")
        self.model = model
        self.size = size
        self.cam_ids = [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, c) for c in cameras]
        self.option = option
        self._gl = mujoco.GLContext(2 * size, size)
        self._gl.make_current()
        self.scene = mujoco.MjvScene(model, maxgeom=max(1000, 4 * model.ngeom))
        self.ctx = mujoco.MjrContext(model, mujoco.mjtFontScale.mjFONTSCALE_100)
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN, self.ctx)
        self.cam = mujoco.MjvCamera()
        self.cam.type = mujoco.mjtCamera.mjCAMERA_FIXED
        self.pert = mujoco.MjvPerturb()
        self.full = mujoco.MjrRect(0, 0, 2 * size, size)
        self.halves = [mujoco.MjrRect(0, 0, size, size), mujoco.MjrRect(size, 0, size, size)]
        self.buf = np.empty((size, 2 * size, 3), dtype=np.uint8)

    def render(self, data: mujoco.MjData) -> tuple[np.ndarray, np.ndarray]:
        self._gl.make_current()
        for cid, rect in zip(self.cam_ids, self.halves):
            self.cam.fixedcamid = cid
            mujoco.mjv_updateScene(self.model, data, self.option, self.pert, self.cam,
                                   mujoco.mjtCatBit.mjCAT_ALL, self.scene)
            mujoco.mjr_render(rect, self.scene, self.ctx)
        mujoco.mjr_readPixels(self.buf, None, self.full, self.ctx)
        img = self.buf[::-1]          # OpenGL rows start at the bottom
        s = self.size
        return np.ascontiguousarray(img[:, :s]), np.ascontiguousarray(img[:, s:])

    def close(self) -> None:
        if self._gl is not None:
            self.ctx.free()
            self._gl.free()
            self._gl = None
