"""4-DoF pose algebra of SPEC §1 (pure math, no IO).

A pose is ``p = (x, y, z, psi)``: the TCP (plug tip) position in the world frame in
metres and its yaw about world z in radians. ``delta_p = p_goal ⊖ p`` is expressed in the
current TCP yaw frame; ``p ⊕ delta_p`` inverts it. Arrays broadcast over leading axes:
every function takes ``(..., 4)`` and returns ``(..., 4)``.
"""
from __future__ import annotations

import numpy as np

TWO_PI = 2.0 * np.pi


def wrap_angle(a, symmetry: int = 1):
    """Wrap an angle (rad) into (-pi/n, pi/n] for symmetry order n (n=1: (-pi, pi]).

    n = 0 (round) returns zeros: yaw is unobservable and unlearnable there.
    """
    a = np.asarray(a, dtype=np.float64)
    if symmetry < 0:
        raise ValueError(f"symmetry must be >= 0, got {symmetry}")
    if symmetry == 0:
        return np.zeros_like(a)
    period = TWO_PI / symmetry
    half = period / 2.0
    # (-half, half]: use -(( -a + half) mod period - half) so +half maps to +half.
    return half - np.mod(half - a, period)


def _rot2(psi):
    c, s = np.cos(psi), np.sin(psi)
    return c, s


def ominus(p_goal, p, symmetry: int = 1):
    """delta_p = p_goal ⊖ p, in the yaw frame of p. Shapes (..., 4) -> (..., 4)."""
    g = np.asarray(p_goal, dtype=np.float64)
    p = np.asarray(p, dtype=np.float64)
    c, s = _rot2(p[..., 3])
    dx_w = g[..., 0] - p[..., 0]
    dy_w = g[..., 1] - p[..., 1]
    out = np.empty(np.broadcast(g, p).shape, dtype=np.float64)
    out[..., 0] = c * dx_w + s * dy_w
    out[..., 1] = -s * dx_w + c * dy_w
    out[..., 2] = g[..., 2] - p[..., 2]
    out[..., 3] = wrap_angle(g[..., 3] - p[..., 3], symmetry)
    return out


def oplus(p, delta_p):
    """g = p ⊕ delta_p: apply a delta expressed in p's yaw frame. (..., 4) -> (..., 4).

    The yaw of the result is p_psi + delta_psi, not wrapped, so that the commanded yaw
    stays continuous with the current one.
    """
    p = np.asarray(p, dtype=np.float64)
    d = np.asarray(delta_p, dtype=np.float64)
    c, s = _rot2(p[..., 3])
    out = np.empty(np.broadcast(p, d).shape, dtype=np.float64)
    out[..., 0] = p[..., 0] + c * d[..., 0] - s * d[..., 1]
    out[..., 1] = p[..., 1] + s * d[..., 0] + c * d[..., 1]
    out[..., 2] = p[..., 2] + d[..., 2]
    out[..., 3] = p[..., 3] + d[..., 3]
    return out


def to_mm_deg(delta_p):
    """(..., 4) metres/radians -> (..., 4) millimetres/degrees, for the UI and reports."""
    d = np.asarray(delta_p, dtype=np.float64)
    return np.concatenate([d[..., :3] * 1000.0, np.degrees(d[..., 3:4])], axis=-1)


def rot_z(psi: float) -> np.ndarray:
    """(3, 3) rotation about z by psi (rad)."""
    c, s = np.cos(psi), np.sin(psi)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
