"""Goal registration (SPEC §4): the TCP pose with plug and socket mated becomes p_goal.

Interactive: the operator mates the plug and registers the current TCP pose. Headless: the
scripted guided insertion does it. Either way the record keeps the object, the socket
pose and the time, and the error against the simulator's ground truth (only a simulator
can report it).
"""
from __future__ import annotations

import json
import math
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from sim.files import atomic_write_json
from sim.guided import guided_insertion
from sim.pose import wrap_angle
from sim.workcell import Workcell


@dataclass
class GoalRecord:
    object_name: str
    p_goal: list[float]            # (4,) registered TCP pose, world, m / rad
    T_world_socket: list[float]    # (4,) socket pose at registration (ground truth)
    p_goal_true: list[float]       # (4,) ground-truth mated pose
    error_mm: float                # horizontal + vertical position error vs ground truth
    error_deg: float               # yaw error (symmetry-wrapped) vs ground truth
    mode: str                      # "current" | "auto"
    created_unix: float
    inserted: bool = True          # the plug was seated when registered

    def to_dict(self) -> dict:
        return asdict(self)

    def save(self, path: str | Path) -> None:
        """Atomic JSON write (tmp + rename), so a crash never leaves half a goal file."""
        atomic_write_json(path, self.to_dict(), indent=1)

    @classmethod
    def load(cls, path: str | Path) -> "GoalRecord":
        d = json.loads(Path(path).read_text())
        return cls(**d)


def _record(wc: Workcell, p_goal: np.ndarray, mode: str, inserted: bool) -> GoalRecord:
    g_true = wc.goal_near(wc.goal_true(), float(p_goal[3]))
    err = np.asarray(p_goal) - g_true
    return GoalRecord(
        object_name=wc.spec.name, p_goal=[float(x) for x in p_goal],
        T_world_socket=[float(x) for x in wc.socket_pose],
        p_goal_true=[float(x) for x in g_true],
        error_mm=round(float(np.linalg.norm(err[:3]) * 1000.0), 4),
        error_deg=round(abs(math.degrees(float(wrap_angle(err[3], max(wc.symmetry, 1))))) if wc.symmetry else 0.0, 4),
        mode=mode, created_unix=time.time(), inserted=bool(inserted))


def register_current(wc: Workcell) -> GoalRecord:
    """Register the current measured TCP pose (the operator has mated plug and socket)."""
    return _record(wc, wc.tcp_pose(), "current", wc.success())


#: Guided insertions register_auto tries before it gives up. Tight fits (0.05-0.15 mm) jam
#: now and then from one start and go in from the next: on six generated objects that had
#: failed registration, 19 of 30 scenes seated at the first try and 28 of 30 within three
#: (docs/RESULTS.md, session 17). A first-try success draws what it always drew.
REGISTER_ATTEMPTS = 3


def register_auto(wc: Workcell, rng: np.random.Generator, attempts: int = REGISTER_ATTEMPTS) -> GoalRecord:
    """Run the scripted guided insertion and register the seated pose, centred in the
    hole's clearance (see `GuidedParams.centre_s`); each failed try starts again from a new
    start error (the same scene). Raises, naming each try's depth, if none seats."""
    depths = []
    for _ in range(max(1, int(attempts))):
        res = guided_insertion(wc, rng)
        if res.inserted:
            p = np.asarray(res.p_registered if res.p_registered is not None else wc.tcp_pose(), dtype=float)
            return _record(wc, p, "auto", True)
        depths.append(f"{res.depth_mm:.2f}")
    raise RuntimeError(f"automatic goal registration failed: guided insertion of {wc.spec.name} did not "
                       f"seat the plug in {len(depths)} tries (depths {', '.join(depths)} mm of "
                       f"{wc.depth_m * 1e3:.1f}); a fit this tight may need a looser clearance_mm "
                       f"(it is {wc.spec.socket.clearance_mm} mm)")
