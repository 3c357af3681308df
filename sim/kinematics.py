"""Pinocchio kinematics of the very MJCF robot subtree that MuJoCo simulates.

The 4-DoF task (TCP position + yaw, tool pointing straight down) fixes the full TCP
orientation R_world_tcp = Rz(psi), so IK solves a 6-D task with the 7-DoF arm; the one
redundant direction is spent pulling towards a comfortable posture (Q_NOMINAL), and every
iterate is clamped to the joint limits.
"""
from __future__ import annotations

import os
import tempfile
from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from sim import panda
from sim.pose import rot_z


_I6 = np.eye(6)
_I7 = np.eye(7)


@dataclass
class IKResult:
    q: np.ndarray          # (7,) joint angles (rad)
    ok: bool               # converged within tolerance
    pos_err_m: float
    rot_err_rad: float
    iterations: int


class PandaKinematics:
    """Forward kinematics and IK of the TCP frame `tcp` (plug tip)."""

    def __init__(self, arm_mjcf: str):
        # buildModelFromMJCF takes a path; the text is written to a private temp file.
        fd, path = tempfile.mkstemp(suffix=".xml", prefix="panda_")
        try:
            with os.fdopen(fd, "w") as f:
                f.write(arm_mjcf)
            self.model = pin.buildModelFromMJCF(path)
        finally:
            os.unlink(path)
        self.data = self.model.createData()
        self.fid = self.model.getFrameId("tcp")
        if self.fid >= self.model.nframes:
            raise RuntimeError("pinocchio model has no 'tcp' frame")
        self.nq = self.model.nq
        self._q = pin.neutral(self.model)
        self.lower = panda.Q_LOWER.copy()
        self.upper = panda.Q_UPPER.copy()

    def _full(self, q7: np.ndarray) -> np.ndarray:
        q = self._q.copy()
        q[:7] = q7
        return q

    def fk(self, q7: np.ndarray) -> pin.SE3:
        """T_world_tcp for joint angles q7 (7,)."""
        q = self._full(q7)
        pin.forwardKinematics(self.model, self.data, q)
        pin.updateFramePlacement(self.model, self.data, self.fid)
        return self.data.oMf[self.fid].copy()

    def fk_pose4(self, q7: np.ndarray) -> np.ndarray:
        M = self.fk(q7)
        R = M.rotation
        return np.array([*M.translation, np.arctan2(R[1, 0], R[0, 0])])

    def solve(self, pose4: np.ndarray, q_init: np.ndarray, *, max_iter: int = 60,
              tol_pos: float = 1e-5, tol_rot: float = 1e-4, damping: float = 1e-3,
              posture_gain: float = 0.05) -> IKResult:
        """Joint angles (7,) putting the TCP at pose4 = (x, y, z, psi), tool down.

        Damped least squares on the world-aligned 6-D error, warm-started at q_init, with a
        null-space pull to Q_NOMINAL and clamping to joint limits. Warm solves converge in
        1-3 iterations.
        """
        p_des = np.asarray(pose4[:3], dtype=float)
        R_des = rot_z(float(pose4[3]))
        q7 = np.clip(np.asarray(q_init, dtype=float).copy(), self.lower, self.upper)
        model, data, fid = self.model, self.data, self.fid
        q = self._full(q7)
        lam2 = damping ** 2
        e_pos = e_rot = np.inf
        it = 0
        for it in range(1, max_iter + 1):
            pin.forwardKinematics(model, data, q)
            pin.updateFramePlacement(model, data, fid)
            M = data.oMf[fid]
            ep = p_des - M.translation
            er = pin.log3(R_des @ M.rotation.T)
            e_pos, e_rot = float(np.linalg.norm(ep)), float(np.linalg.norm(er))
            if e_pos < tol_pos and e_rot < tol_rot:
                it -= 1
                break
            J = pin.computeFrameJacobian(model, data, q, fid, pin.LOCAL_WORLD_ALIGNED)[:, :7]
            e = np.concatenate([ep, er])
            # One factorisation gives both (J J^T + l^2 I)^-1 e and (...)^-1 J.
            A = np.linalg.solve(J @ J.T + lam2 * _I6, np.column_stack([e, J]))
            dq = J.T @ A[:, 0]
            # Null-space posture term: moves the elbow, not the TCP.
            N = _I7 - J.T @ A[:, 1:]
            dq += N @ (posture_gain * (panda.Q_NOMINAL - q[:7]))
            q[:7] = np.clip(q[:7] + dq, self.lower, self.upper)
        ok = e_pos < max(tol_pos * 10, 1e-4) and e_rot < max(tol_rot * 10, 1e-3)
        return IKResult(q=q[:7].copy(), ok=bool(ok), pos_err_m=e_pos, rot_err_rad=e_rot,
                        iterations=it)
