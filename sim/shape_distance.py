"""Shape similarity of plug profiles: IoU after the best rigid alignment at the same scale,
and the rotational symmetry order a profile really has (pure geometry, no MuJoCo, no IO).

All polygons are cross-sections in millimetres (`sim.geometry.profile_polygon`). The
alignment searches rotations and translations of one profile over the other (no scaling,
no mirroring: a mirrored part is another part); the rotation range is cut by both
profiles' symmetry orders, since IoU repeats with period 360 / lcm(order_a, order_b) deg.
Used by `sim.procedural` to keep generated objects away from the held-out library objects
(SPEC §3: held-out objects are never used in pretraining).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
import shapely
from shapely import affinity
from shapely.geometry import Polygon

# iou, symmetry_order and the rest live in sim.geometry (the loader needs them); re-exported here
from sim.geometry import MAX_ORDER, iou, rotated_about_axis, rotation_is_symmetry, symmetry_order  # noqa: F401

#: Generated profiles at least this similar (aligned IoU) to a held-out one are refused.
HELDOUT_IOU_LIMIT = 0.9

def centred(g: Polygon) -> Polygon:
    c = g.centroid
    return affinity.translate(g, -c.x, -c.y)


def _period_deg(sym_a: int, sym_b: int) -> float:
    """IoU(a, R(theta) b) repeats with this period (deg); 0 if it does not depend on theta."""
    if sym_a == 0 or sym_b == 0:
        return 0.0
    return 360.0 / math.lcm(max(sym_a, 1), max(sym_b, 1))


@dataclass(frozen=True)
class Alignment:
    iou: float
    angle_deg: float        # b is rotated by this about its centroid ...
    dx_mm: float            # ... then shifted by this from centroid-on-centroid
    dy_mm: float


def aligned_iou(a: Polygon, b: Polygon, sym_a: int = 1, sym_b: int = 1, *,
                step_deg: float = 3.0, refine: bool = True) -> Alignment:
    """The best IoU of a and b over rotations and translations of b (same scale).

    Centroids first put on each other; then a grid over the rotation period
    (`_period_deg`), then a local pattern search over (angle, dx, dy) from the best grid
    angle. IoU <= min(area) / max(area) always, so a caller may skip pairs below a limit.
    """
    A, B = centred(a), centred(b)
    period = _period_deg(sym_a, sym_b)
    if period == 0.0:
        angles = [0.0]
    else:
        n = max(1, int(math.ceil(period / step_deg)))
        angles = [period * k / n for k in range(n)]
    rots = [rotated_about_axis(B, t) for t in angles]
    inter = shapely.area(shapely.intersection(A, np.array(rots, dtype=object)))
    k = int(np.argmax(inter))
    best_t, best_x, best_y = angles[k], 0.0, 0.0

    def value(t, x, y):
        return iou(A, affinity.translate(rotated_about_axis(B, t), x, y))

    best = value(best_t, 0.0, 0.0)
    if refine:
        size = math.sqrt(max(A.area, B.area))
        steps = [step_deg / 2 if period else 0.0, 0.05 * size, 0.05 * size]
        for _ in range(60):
            improved = False
            for dim in range(3):
                if steps[dim] == 0.0:
                    continue
                for sgn in (1.0, -1.0):
                    cand = [best_t, best_x, best_y]
                    cand[dim] += sgn * steps[dim]
                    v = value(*cand)
                    if v > best + 1e-9:
                        best, (best_t, best_x, best_y), improved = v, cand, True
                        break
            if not improved:
                steps = [s / 2 for s in steps]
                if max(steps[1], steps[2]) < 1e-3 * size:
                    break
    return Alignment(iou=round(float(best), 6), angle_deg=round(best_t, 3),
                     dx_mm=round(best_x, 4), dy_mm=round(best_y, 4))


# ------------------------------------------------------------------ held-out guard
@lru_cache(maxsize=1)
def _heldout() -> tuple[tuple[str, Polygon, int], ...]:
    from sim.geometry import profile_polygon
    from sim.objects import library

    return tuple((o.name, profile_polygon(o.plug.profile), o.symmetry)
                 for o in library() if o.split == "heldout")


def nearest(g: Polygon, sym: int, others, *, skip_below: float = 0.0) -> tuple[str | None, float]:
    """(name, aligned IoU) of the most similar of `others` ((name, polygon, symmetry), ...).
    Pairs whose area ratio caps the IoU below `skip_below` are not aligned (reported 0)."""
    best_name, best = None, 0.0
    for name, h, hs in others:
        cap = min(g.area, h.area) / max(g.area, h.area)
        if cap <= max(skip_below, best):
            continue
        v = aligned_iou(g, h, sym, hs).iou
        if v > best:
            best_name, best = name, v
    return best_name, best


def nearest_heldout(g: Polygon, sym: int, *, skip_below: float = 0.0) -> tuple[str | None, float]:
    """(held-out library object, aligned IoU) most similar to profile g of symmetry `sym`."""
    return nearest(g, sym, _heldout(), skip_below=skip_below)


def heldout_clash(g: Polygon, sym: int, limit: float = HELDOUT_IOU_LIMIT) -> tuple[str, float] | None:
    """(name, IoU) of a held-out object g is too close to (IoU >= limit), else None."""
    name, v = nearest_heldout(g, sym, skip_below=limit)
    return (name, v) if name is not None and v >= limit else None


def nearest_heldout_report(specs) -> list[dict]:
    """For each ObjectSpec: its nearest held-out library object and their aligned IoU."""
    from sim.geometry import profile_polygon

    rows = []
    for s in specs:
        name, v = nearest_heldout(profile_polygon(s.plug.profile), s.symmetry)
        rows.append({"object": s.name, "nearest_heldout": name, "iou": round(v, 4)})
    return rows


def heldout_neighbours_report(specs) -> list[dict]:
    """For each held-out library object: its nearest among `specs` (a training universe)
    and their aligned IoU (SPEC §3, issue 13: held-out objects stay unseen)."""
    from sim.geometry import profile_polygon

    train = [(s.name, profile_polygon(s.plug.profile), s.symmetry) for s in specs]
    rows = []
    for name, h, hs in _heldout():
        n, v = nearest(h, hs, train)
        rows.append({"heldout": name, "nearest": n, "iou": round(v, 4)})
    return rows
