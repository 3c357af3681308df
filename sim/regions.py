"""Sampling regions around a goal (SPEC §4, §7): pure math on 4-DoF poses, no simulator.

All regions are centred on a goal pose g = (x, y, z, psi) and sampled in the world axes
(the sweep box of a real robot is set up in its base frame). Yaw offsets are added to the
goal's yaw; heights are above the goal's z (the tip on the hole floor).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class SweepBox:
    """SPEC §4 free-space sweep: +-8 cm in x and y, +-40 deg yaw, 1-12 cm above the goal."""

    xy_m: float = 0.08
    yaw_rad: float = math.radians(40.0)
    z_lo_m: float = 0.01
    z_hi_m: float = 0.12

    def sample(self, goal: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        off = np.array([rng.uniform(-self.xy_m, self.xy_m), rng.uniform(-self.xy_m, self.xy_m),
                        rng.uniform(self.z_lo_m, self.z_hi_m), rng.uniform(-self.yaw_rad, self.yaw_rad)])
        return np.asarray(goal, dtype=float) + off

    def contains(self, goal: np.ndarray, p: np.ndarray, tol: float = 1e-6) -> bool:
        d = np.asarray(p, dtype=float) - np.asarray(goal, dtype=float)
        return bool(abs(d[0]) <= self.xy_m + tol and abs(d[1]) <= self.xy_m + tol
                    and self.z_lo_m - tol <= d[2] <= self.z_hi_m + tol and abs(d[3]) <= self.yaw_rad + tol)


@dataclass(frozen=True)
class StartRegion:
    """SPEC §7 evaluation start: 3-6 cm in x-y, 15-40 deg yaw, 6-10 cm above the goal."""

    r_lo_m: float = 0.03
    r_hi_m: float = 0.06
    yaw_lo_rad: float = math.radians(15.0)
    yaw_hi_rad: float = math.radians(40.0)
    z_lo_m: float = 0.06
    z_hi_m: float = 0.10

    def sample(self, goal: np.ndarray, rng: np.random.Generator, symmetry: int = 1) -> np.ndarray:
        r = rng.uniform(self.r_lo_m, self.r_hi_m)
        a = rng.uniform(-math.pi, math.pi)
        yaw = rng.uniform(self.yaw_lo_rad, self.yaw_hi_rad) * rng.choice([-1.0, 1.0])
        if symmetry >= 2:  # a yaw offset beyond half the symmetry period is a smaller one
            yaw = float(np.clip(yaw, -math.pi / symmetry + 1e-3, math.pi / symmetry - 1e-3))
        return np.asarray(goal, dtype=float) + np.array(
            [r * math.cos(a), r * math.sin(a), rng.uniform(self.z_lo_m, self.z_hi_m), yaw])


@dataclass(frozen=True)
class WiggleRegion:
    """SPEC §4 close contact: within +-1 cm of the goal in x and y, from touching the
    socket down into the hole."""

    xy_m: float = 0.01
    # +-15 deg: the first generalist, trained on wiggle yaw with sigma ~3 deg, learned
    # "yaw ~ 0 near the socket" and failed held-out objects 6-19 deg off (docs/RESULTS.md).
    yaw_rad: float = math.radians(15.0)
    # A round plug (symmetry 0) keeps the yaw it started with: its Δψ is 0, so the
    # controller never turns it and it meets the socket at the start's yaw offset (SPEC §7:
    # up to 40 deg). Its wiggle, into the hole too, spans that range and a margin; the
    # held-out round failures of the session-8 generalist were the trials started > 30 deg
    # off, beyond the +-15 deg it had seen in contact (docs/RESULTS.md).
    round_yaw_rad: float = math.radians(45.0)

    def yaw_limit(self, symmetry: int) -> float:
        """Largest |yaw offset| (rad) from the goal in this region for symmetry order n."""
        return self.round_yaw_rad if symmetry == 0 else self.yaw_rad
