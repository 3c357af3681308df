"""Procedural object universe: parametric plug/socket families drawn into SPEC §3 files.

Each family is a frozen dataclass of typed parameters (millimetres, degrees) with
`draw(rng)` (sample the parameters) and `build()` (the TOML profile table and the
rotational symmetry order it has); `FAMILIES` maps family names to them. Around the
profile, every object draws its own clearance (0.2-1.0 mm), depth, chamfer, plug length,
housing (30-60 mm wide, 12-30 mm high) and plug and housing colours over the whole hue
range, sized for the Panda and its gripper like the library (plugs up to ~48 mm across).
`RANGES` holds these ("standard") and a "wide" universe (each shape scaled 0.3-2.2x,
gears, fits 0.05-2 mm, sockets 3-35 mm deep, housings with 2 mm walls to 90 mm).

`generate(n, seed, out_dir)` writes n object files. Draw (seed, index, attempt) is
deterministic; a draw is refused, with its reason in the report, when

- its symmetry is not the one the family claims, or is ambiguous (`sim.shape_distance`);
- it is too close to a held-out library object (aligned IoU >= 0.9: held-out stays unseen);
- it does not fit a 60 mm housing, or the object file does not load (`sim.objects`);
- with check=True, the guided insertion (`studio sim check`, `guided_check`) fails;

and the next attempt of the same index replaces it, so n files are always written.
"""
from __future__ import annotations

import colorsys
import json
import math
import time
from dataclasses import dataclass, fields, replace
from pathlib import Path
from typing import Any, Callable

import numpy as np
from shapely import affinity
from shapely.geometry import Point, Polygon, box
from shapely.ops import unary_union

from sim.errors import ObjectFileError

#: Largest distance (mm) of a generated outline from the plug axis: with 1 mm clearance
#: and 4 mm of wall the hole fits the largest (60 mm) housing.
MAX_REACH_MM = 24.0
MIN_WALL_MM = 4.0
HOUSING_MM = (30.0, 60.0)
HOUSING_HEIGHT_MM = (12.0, 30.0)
CLEARANCE_MM = (0.2, 1.0)
MAX_ATTEMPTS = 60


@dataclass(frozen=True)
class Ranges:
    """What the generator draws around a family's shape (mm); the defaults are the
    "standard" universe, which every universe generated before the "wide" one used.

    scale: a log-uniform size factor applied to the family's whole profile ((1, 1) draws
    nothing, so standard draws stay what they were); min_feature_mm: with scaling, the
    thinnest part of the profile (shrunk by half of it, it must stay one area);
    wide_families: also draw the families registered as wide-only (gears).
    """

    name: str = "standard"
    reach_mm: float = MAX_REACH_MM
    min_wall_mm: float = MIN_WALL_MM
    housing_mm: tuple[float, float] = HOUSING_MM
    housing_height_mm: tuple[float, float] = HOUSING_HEIGHT_MM
    clearance_mm: tuple[float, float] = CLEARANCE_MM
    clearance_log: bool = False
    depth_mm: tuple[float, float] = (6.0, 20.0)
    scale: tuple[float, float] = (1.0, 1.0)
    min_feature_mm: float = 0.0
    wide_families: bool = False

    def __post_init__(self):
        # every socket is at least 3 mm shallower than its housing is high
        if self.housing_height_mm[0] - 3.0 < self.depth_mm[0]:
            raise ValueError(f"ranges {self.name!r}: a {self.housing_height_mm[0]:g} mm housing cannot hold a "
                             f"{self.depth_mm[0]:g} mm deep socket under a 3 mm floor")


#: The generator's universes (`studio objects generate --ranges NAME`). "wide" spans what
#: object files users write and the standard universe never drew: pins of ~2 mm to plugs of
#: ~55 mm, gears and splines to 24 teeth, fits from 0.05 to 2 mm (log-uniform, so tight
#: fits are as common as loose ones), sockets 3-35 mm deep and housings from barely
#: enclosing the hole (2 mm walls) to 90 mm.
RANGES: dict[str, Ranges] = {
    "standard": Ranges(),
    "wide": Ranges(name="wide", reach_mm=28.0, min_wall_mm=2.0, housing_mm=(12.0, 90.0),
                   housing_height_mm=(8.0, 45.0), clearance_mm=(0.05, 2.0), clearance_log=True,
                   depth_mm=(3.0, 35.0), scale=(0.3, 2.2), min_feature_mm=1.0, wide_families=True),
}
#: "wide-tight": the wide universe at fits of 0.04-0.2 mm only, the fits outside authors'
#: real parts have (USB, jacks, hex keys, splines) and where every checkpoint fails most.
RANGES["wide-tight"] = replace(RANGES["wide"], name="wide-tight", clearance_mm=(0.04, 0.2))
#: "wide-small": small plugs (the families scaled by 0.2-0.6: pins, keys and bits of ~1-18
#: mm) in housings that barely enclose the hole (8-24 mm, walls from 2 mm), as screw heads,
#: barrel jacks and fixture blocks are. The wide universe draws its housings independently of
#: the plug, so a small plug almost always sits in a large block; outside authors' small
#: parts sit in 10-12 mm ones, and the policy misreads those scenes by centimetres.
RANGES["wide-small"] = replace(RANGES["wide"], name="wide-small", scale=(0.2, 0.6), housing_mm=(8.0, 24.0),
                               housing_height_mm=(6.0, 20.0), depth_mm=(3.0, 20.0), min_feature_mm=0.8)
#: "wide-large": large plugs (scaled 1.6-3.2×, reaching 36 mm from the axis: pipes, tubes and
#: connectors of 50-70 mm) in housings up to 100 mm, where the wide universe stops at ~55 mm
#: and the policy over-reads the offsets of a 50 mm pipe by about 1.5-2×.
RANGES["wide-large"] = replace(RANGES["wide"], name="wide-large", reach_mm=36.0, scale=(1.6, 3.2),
                               housing_mm=(40.0, 100.0), housing_height_mm=(12.0, 45.0))


def ranges_named(name: str | Ranges) -> Ranges:
    if isinstance(name, Ranges):
        return name
    if name not in RANGES:
        raise ValueError(f"unknown ranges {name!r}; known: {sorted(RANGES)}")
    return RANGES[name]
#: Seeds of the guided-insertion check a generated file must pass (`studio sim check
#: --seed 0` is the command's default).
CHECK_SEEDS = (0,)


def _r(x: float, nd: int = 3) -> float:
    v = round(float(x), nd)
    return 0.0 if v == 0 else v


def _pts(g: Polygon) -> list[list[float]]:
    """CCW exterior points (mm, rounded to 1 µm), without the closing repeat."""
    from sim.geometry import _orient_ccw

    xy = np.asarray(_orient_ccw(g).exterior.coords)[:-1]
    return [[_r(x), _r(y)] for x, y in xy]


def _circle(r: float, n: int = 48) -> Polygon:
    a = 2 * math.pi * np.arange(n) / n
    return Polygon(np.column_stack([r * np.cos(a), r * np.sin(a)]))


def _rect(w: float, h: float, cx=0.0, cy=0.0, deg=0.0) -> Polygon:
    g = box(-w / 2, -h / 2, w / 2, h / 2)
    return affinity.translate(affinity.rotate(g, deg, origin=(0, 0)), cx, cy)


def _poly(points) -> dict:
    return {"kind": "polygon", "points_mm": points}


@dataclass(frozen=True)
class Draft:
    """A family's output: the TOML profile table and its symmetry (None: detect it)."""

    profile: dict
    symmetry: int | None


@dataclass(frozen=True)
class Family:
    name: str
    category: str
    params: type          # frozen dataclass: draw(rng) -> params, params.build() -> Draft
    doc: str
    wide_only: bool = False   # drawn only by Ranges.wide_families universes (or by name)
    #: drawn only when named in `families` (never by a default universe, so adding one
    #: leaves every earlier universe's draws as they were)
    named_only: bool = False
    #: the family sizes its own shapes: the universe's scale factor is not applied, and
    #: reach_mm (when set) replaces the universe's reach limit
    own_size: bool = False
    reach_mm: float | None = None

    def draw(self, rng: np.random.Generator):
        return self.params.draw(rng)


FAMILIES: dict[str, Family] = {}


def _family(name: str, category: str, wide_only: bool = False, **kw):
    def reg(cls):
        FAMILIES[name] = Family(name, category, cls, " ".join((cls.__doc__ or "").split()), wide_only, **kw)
        return cls
    return reg


# ---------------------------------------------------------------------------- families
@_family("round", "round")
@dataclass(frozen=True)
class Round:
    """Round peg, diameter 4-30 mm (symmetry 0)."""
    d_mm: float

    @staticmethod
    def draw(rng):
        return Round(d_mm=_r(rng.uniform(4, 30), 2))

    def build(self):
        return Draft({"kind": "circle", "d_mm": self.d_mm}, 0)


@_family("rect", "rect")
@dataclass(frozen=True)
class Rect:
    """Rectangle, sides 2-28 mm (symmetry 2, a square 4)."""
    w_mm: float
    h_mm: float

    @staticmethod
    def draw(rng):
        w = rng.uniform(2, 28)
        h = w if rng.random() < 0.15 else rng.uniform(2, 28)
        return Rect(_r(w, 2), _r(h, 2))

    def build(self):
        return Draft({"kind": "rect", "w_mm": self.w_mm, "h_mm": self.h_mm},
                     4 if self.w_mm == self.h_mm else 2)


@_family("rounded-rect", "rect")
@dataclass(frozen=True)
class RoundedRect:
    """Rounded rectangle (corner radius up to half the short side: a stadium), 2-28 mm."""
    w_mm: float
    h_mm: float
    corner_mm: float

    @staticmethod
    def draw(rng):
        w = rng.uniform(2, 28)
        h = w if rng.random() < 0.15 else rng.uniform(2, 28)
        f = rng.uniform(0.12, 0.5)
        c = 0.5 * min(w, h) if f > 0.46 else f * min(w, h)
        return RoundedRect(_r(w, 2), _r(h, 2), math.floor(c * 100) / 100)

    def build(self):
        return Draft({"kind": "rect", "w_mm": self.w_mm, "h_mm": self.h_mm,
                      "corner_mm": min(self.corner_mm, min(self.w_mm, self.h_mm) / 2)},
                     4 if self.w_mm == self.h_mm else 2)


@_family("d-shape", "d-shape")
@dataclass(frozen=True)
class DShape:
    """Round with one flat (symmetry 1) or two opposite flats (symmetry 2)."""
    d_mm: float
    flat_frac: float      # flat at this fraction of the radius from the centre
    flats: int

    @staticmethod
    def draw(rng):
        return DShape(_r(rng.uniform(6, 26), 2), _r(rng.uniform(0.25, 0.75), 3),
                      1 if rng.random() < 0.7 else 2)

    def build(self):
        r = self.d_mm / 2
        f = self.flat_frac * r
        cut = box(-r - 1, -r - 1 if self.flats == 1 else -f, r + 1, f)
        return Draft(_poly(_pts(_circle(r).intersection(cut))), self.flats)


@_family("keyed-round", "keyed")
@dataclass(frozen=True)
class KeyedRound:
    """Round with 1-4 equally spaced keys sticking out or notches cut in (symmetry = keys)."""
    d_mm: float
    keys: int
    key_w_mm: float
    key_h_mm: float
    notch: bool
    phase_deg: float

    @staticmethod
    def draw(rng):
        d = rng.uniform(6, 24)
        return KeyedRound(_r(d, 2), int(rng.choice([1, 2, 3, 4], p=[0.5, 0.2, 0.15, 0.15])),
                          _r(rng.uniform(1.5, max(1.6, 0.3 * d)), 2),
                          _r(rng.uniform(1.0, max(1.1, 0.18 * d)), 2),
                          bool(rng.random() < 0.4), _r(rng.uniform(0, 360), 1))

    def build(self):
        r = self.d_mm / 2
        if not self.notch:
            parts = [{"kind": "circle", "d_mm": self.d_mm}]
            for k in range(self.keys):
                a = math.radians(self.phase_deg + 360.0 * k / self.keys)
                rc = r + (self.key_h_mm - 1.0) / 2          # 1 mm of the key inside the round
                parts.append({"kind": "rect", "w_mm": _r(self.key_h_mm + 1.0), "h_mm": self.key_w_mm,
                              "center_mm": [_r(rc * math.cos(a)), _r(rc * math.sin(a))],
                              "angle_deg": _r(math.degrees(a))})
            return Draft({"kind": "union", "parts": parts}, self.keys)
        g = _circle(r)
        for k in range(self.keys):
            a = self.phase_deg + 360.0 * k / self.keys
            rc = r - self.key_h_mm + (self.key_h_mm + 1.0) / 2
            t = math.radians(a)
            g = g.difference(_rect(self.key_h_mm + 1.0, self.key_w_mm, rc * math.cos(t), rc * math.sin(t), a))
        return Draft(_poly(_pts(g)), self.keys)


@_family("doughnut", "doughnut")
@dataclass(frozen=True)
class Doughnut:
    """Doughnut-like wide rounds: with a key (1), gear-like notches (5-8), or an open C-ring
    whose axis lies in its hollow, outside the material (1)."""
    variant: str          # "key" | "gear" | "c-ring"
    d_mm: float
    feature_mm: float     # key/notch size, or the ring width
    count: int            # notches (gear)
    gap_mm: float         # C-ring opening (chord)

    @staticmethod
    def draw(rng):
        v = str(rng.choice(["key", "gear", "c-ring"]))
        if v == "c-ring":
            d = rng.uniform(14, 28)
            return Doughnut(v, _r(d, 2), _r(rng.uniform(2.5, 0.42 * d / 2), 2), 1,
                            _r(rng.uniform(4.0, max(4.5, 0.5 * d)), 2))
        d = rng.uniform(18, 30)
        return Doughnut(v, _r(d, 2), _r(rng.uniform(1.5, 3.5), 2),
                        int(rng.integers(5, 9)) if v == "gear" else 1, 0.0)

    def build(self):
        r = self.d_mm / 2
        if self.variant == "key":
            rc = r + (self.feature_mm - 1.0) / 2
            return Draft({"kind": "union", "parts": [
                {"kind": "circle", "d_mm": self.d_mm},
                {"kind": "rect", "w_mm": _r(self.feature_mm + 1), "h_mm": _r(1.2 * self.feature_mm),
                 "center_mm": [_r(rc), 0.0]}]}, 1)
        if self.variant == "gear":
            g = _circle(r, 96)
            for k in range(self.count):
                a = 360.0 * k / self.count
                t = math.radians(a)
                rc = r - self.feature_mm / 2 + 0.5
                g = g.difference(_rect(self.feature_mm + 1, self.feature_mm, rc * math.cos(t), rc * math.sin(t), a))
            return Draft(_poly(_pts(g)), self.count)
        ring = _circle(r, 64).difference(_circle(r - self.feature_mm, 64))
        g = ring.difference(box(0, -self.gap_mm / 2, r + 1, self.gap_mm / 2))
        return Draft(_poly(_pts(g)), 1)


@_family("cross", "cross")
@dataclass(frozen=True)
class Cross:
    """Plus-shaped cross of two bars (symmetry 4 when the bars are equal, else 2)."""
    l1_mm: float
    w1_mm: float
    l2_mm: float
    w2_mm: float

    @staticmethod
    def draw(rng):
        l1 = rng.uniform(8, 28)
        w1 = rng.uniform(2, 0.4 * l1)
        if rng.random() < 0.5:
            return Cross(_r(l1, 2), _r(w1, 2), _r(l1, 2), _r(w1, 2))
        l2 = rng.uniform(8, 28)
        w2 = min(rng.uniform(2, 0.4 * l2), l1 - 4)
        l2 = max(l2, w1 + 4)
        return Cross(_r(l1, 2), _r(w1, 2), _r(l2, 2), _r(w2, 2))

    def build(self):
        sym = 4 if (self.l1_mm, self.w1_mm) == (self.l2_mm, self.w2_mm) else 2
        return Draft({"kind": "union", "parts": [
            {"kind": "rect", "w_mm": self.l1_mm, "h_mm": self.w1_mm},
            {"kind": "rect", "w_mm": self.w2_mm, "h_mm": self.l2_mm}]}, sym)


def _axis_shift(g: Polygon, where: str) -> tuple[float, float]:
    """The point of g (mm) to become the plug axis."""
    if where == "centroid":
        c = g.centroid
        return c.x, c.y
    minx, miny, maxx, maxy = g.bounds
    return (minx + maxx) / 2, (miny + maxy) / 2


@_family("tee", "tee")
@dataclass(frozen=True)
class Tee:
    """T: a bar with a stem below; the axis at the bar's centre, the centroid or the box centre."""
    bar_w_mm: float
    bar_h_mm: float
    stem_w_mm: float
    stem_h_mm: float
    axis: str

    @staticmethod
    def draw(rng):
        bw = rng.uniform(8, 26)
        return Tee(_r(bw, 2), _r(rng.uniform(2.5, 7), 2), _r(rng.uniform(2, 0.6 * bw), 2),
                   _r(rng.uniform(3, 14), 2), str(rng.choice(["bar", "centroid", "bbox"])))

    def build(self):
        g = unary_union([_rect(self.bar_w_mm, self.bar_h_mm),
                         _rect(self.stem_w_mm, self.stem_h_mm + 0.5, 0, -(self.bar_h_mm + self.stem_h_mm) / 2 + 0.25)])
        sx, sy = (0.0, 0.0) if self.axis == "bar" else _axis_shift(g, self.axis)
        return Draft(_poly(_pts(affinity.translate(g, -sx, -sy))), 1)


@_family("ell", "ell")
@dataclass(frozen=True)
class Ell:
    """L: two arms; the axis at the centroid, in the corner's material, in the notch (outside
    the material), or at the bounding box's centre."""
    a_mm: float
    t1_mm: float
    b_mm: float
    t2_mm: float
    axis: str             # "centroid" | "corner" | "notch" | "bbox"
    notch_mm: tuple[float, float]

    @staticmethod
    def draw(rng):
        a, b = rng.uniform(8, 24), rng.uniform(8, 24)
        t1, t2 = rng.uniform(2.5, 0.45 * a), rng.uniform(2.5, 0.45 * b)
        return Ell(_r(a, 2), _r(t1, 2), _r(b, 2), _r(t2, 2),
                   str(rng.choice(["centroid", "corner", "notch", "bbox"])),
                   (_r(rng.uniform(0.5, 3.0), 2), _r(rng.uniform(0.5, 3.0), 2)))

    def build(self):
        a, t1, b, t2 = self.a_mm, self.t1_mm, self.b_mm, self.t2_mm
        g = Polygon([(0, 0), (a, 0), (a, t1), (t2, t1), (t2, b), (0, b)])
        if self.axis == "corner":
            sx, sy = t2 / 2, t1 / 2
        elif self.axis == "notch":
            sx, sy = t2 + min(self.notch_mm[0], (a - t2) / 2), t1 + min(self.notch_mm[1], (b - t1) / 2)
        else:
            sx, sy = _axis_shift(g, self.axis)
        return Draft(_poly(_pts(affinity.translate(g, -sx, -sy))), 1)


@_family("star", "star")
@dataclass(frozen=True)
class Star:
    """Star with 4-8 points (symmetry = points)."""
    points: int
    r_out_mm: float
    r_in_frac: float
    phase_deg: float

    @staticmethod
    def draw(rng):
        return Star(int(rng.integers(4, 9)), _r(rng.uniform(5, 14), 2), _r(rng.uniform(0.42, 0.75), 3),
                    _r(rng.uniform(0, 360), 1))

    def build(self):
        n, R = self.points, self.r_out_mm
        pts = []
        for k in range(2 * n):
            t = math.radians(self.phase_deg) + math.pi * k / n
            r = R if k % 2 == 0 else R * self.r_in_frac
            pts.append([_r(r * math.cos(t)), _r(r * math.sin(t))])
        return Draft(_poly(pts), n)


@_family("trapezoid", "trapezoid")
@dataclass(frozen=True)
class Trapezoid:
    """Trapezoid (possibly skewed), the axis at its centroid or its box centre (symmetry 1)."""
    bottom_mm: float
    top_mm: float
    height_mm: float
    skew_mm: float
    axis: str

    @staticmethod
    def draw(rng):
        b = rng.uniform(6, 26)
        t = rng.uniform(0.3, 0.85) * b
        return Trapezoid(_r(b, 2), _r(t, 2), _r(rng.uniform(3, 16), 2),
                         _r(rng.uniform(-0.3, 0.3) * (b - t), 2), str(rng.choice(["centroid", "bbox"])))

    def build(self):
        b, t, h, s = self.bottom_mm, self.top_mm, self.height_mm, self.skew_mm
        g = Polygon([(-b / 2, 0), (b / 2, 0), (t / 2 + s, h), (-t / 2 + s, h)])
        sx, sy = _axis_shift(g, self.axis)
        return Draft(_poly(_pts(affinity.translate(g, -sx, -sy))), 1)


@_family("regular-polygon", "polygon")
@dataclass(frozen=True)
class RegularPolygon:
    """Regular polygon with 3-10 sides (hexagon etc.; symmetry = sides)."""
    sides: int
    r_mm: float           # circumradius
    phase_deg: float

    @staticmethod
    def draw(rng):
        return RegularPolygon(int(rng.integers(3, 11)), _r(rng.uniform(3.5, 14), 2), _r(rng.uniform(0, 360), 1))

    def build(self):
        n = self.sides
        pts = [[_r(self.r_mm * math.cos(math.radians(self.phase_deg) + 2 * math.pi * k / n)),
                _r(self.r_mm * math.sin(math.radians(self.phase_deg) + 2 * math.pi * k / n))] for k in range(n)]
        return Draft(_poly(pts), n)


@_family("ellipse", "ellipse")
@dataclass(frozen=True)
class Ellipse:
    """Ellipse, semi-axes 3-14 mm, visibly not round (symmetry 2)."""
    a_mm: float
    b_frac: float

    @staticmethod
    def draw(rng):
        return Ellipse(_r(rng.uniform(3, 14), 2), _r(rng.uniform(0.35, 0.82), 3))

    def build(self):
        t = 2 * math.pi * np.arange(48) / 48
        pts = [[_r(self.a_mm * math.cos(x)), _r(self.a_mm * self.b_frac * math.sin(x))] for x in t]
        return Draft(_poly(pts), 2)


@_family("convex", "random")
@dataclass(frozen=True)
class Convex:
    """Random convex polygon of 5-12 vertices, 4-13 mm reach (symmetry detected)."""
    points_mm: tuple[tuple[float, float], ...]

    @staticmethod
    def draw(rng):
        k = int(rng.integers(5, 13))
        R = rng.uniform(4, 13)
        a = np.sort(rng.uniform(0, 2 * math.pi, k))
        r = R * rng.uniform(0.6, 1.0, k)
        g = Polygon(np.column_stack([r * np.cos(a), r * np.sin(a)])).convex_hull
        c = g.centroid
        g = affinity.translate(g, -c.x, -c.y)
        return Convex(tuple(tuple(p) for p in _pts(g)))

    def build(self):
        return Draft(_poly([list(p) for p in self.points_mm]), None)


@_family("nonconvex", "random")
@dataclass(frozen=True)
class NonConvex:
    """Random non-convex polygon: radial, 6-14 vertices, 5-13 mm reach (symmetry detected)."""
    points_mm: tuple[tuple[float, float], ...]

    @staticmethod
    def draw(rng):
        k = int(rng.integers(6, 15))
        R = rng.uniform(5, 13)
        a = (np.arange(k) + rng.uniform(-0.3, 0.3, k)) * 2 * math.pi / k + rng.uniform(0, 2 * math.pi)
        r = R * rng.uniform(0.4, 1.0, k)
        g = Polygon(np.column_stack([r * np.cos(a), r * np.sin(a)]))
        return NonConvex(tuple(tuple(p) for p in _pts(g)))

    def build(self):
        return Draft(_poly([list(p) for p in self.points_mm]), None)


@_family("union", "union")
@dataclass(frozen=True)
class Union:
    """Two or three overlapping rects/circles (a `union` profile; symmetry detected)."""
    parts: tuple[dict, ...]

    @staticmethod
    def draw(rng):
        from sim.geometry import profile_polygon
        from sim.objects import parse_profile

        parts: list[dict] = []
        shape = None
        for i in range(int(rng.integers(2, 4))):
            if shape is None:
                cx = cy = 0.0
            else:  # centred on a point of what is there, so the parts overlap
                minx, miny, maxx, maxy = shape.bounds
                for _ in range(100):
                    cx, cy = rng.uniform(minx, maxx), rng.uniform(miny, maxy)
                    if shape.buffer(-0.5).contains(Point(cx, cy)):
                        break
            if rng.random() < 0.6:
                p = {"kind": "rect", "w_mm": _r(rng.uniform(2.5, 16), 2), "h_mm": _r(rng.uniform(2.5, 16), 2),
                     "center_mm": [_r(cx), _r(cy)], "angle_deg": _r(rng.uniform(0, 180), 1)}
            else:
                p = {"kind": "circle", "d_mm": _r(rng.uniform(3, 14), 2), "center_mm": [_r(cx), _r(cy)]}
            parts.append(p)
            shape = profile_polygon(parse_profile({"kind": "union", "parts": parts}, "union"))
        c = shape.centroid
        if rng.random() < 0.7:   # axis at the centroid; else at the first part's centre
            for p in parts:
                p["center_mm"] = [_r(p["center_mm"][0] - c.x), _r(p["center_mm"][1] - c.y)]
        return Union(tuple(parts))

    def build(self):
        return Draft({"kind": "union", "parts": [dict(p) for p in self.parts]}, None)


#: Bases the off-axis family shifts (any family's shape, held away from its centre).
OFFSET_BASES = ("round", "rect", "rounded-rect", "d-shape", "regular-polygon", "ellipse", "trapezoid",
                "star", "cross")


@_family("offset-axis", "offset")
@dataclass(frozen=True)
class OffsetAxis:
    """Another family's shape held off its centre: the axis 1 mm or more from the centroid,
    inside the material (70 %) or just outside it (30 %); symmetry 1."""
    base: str
    base_params: Any
    axis_mm: tuple[float, float]     # the point of the base shape that becomes the plug axis

    @staticmethod
    def draw(rng):
        from sim.geometry import profile_polygon
        from sim.objects import parse_profile

        base = str(rng.choice(OFFSET_BASES))
        bp = FAMILIES[base].draw(rng)
        g = profile_polygon(parse_profile(bp.build().profile, "base"))
        c = g.centroid
        outside = rng.random() < 0.3
        minx, miny, maxx, maxy = g.bounds
        p = (c.x, c.y)
        for _ in range(200):
            q = (rng.uniform(minx - 4, maxx + 4), rng.uniform(miny - 4, maxy + 4))
            if math.dist(q, (c.x, c.y)) < 1.0:
                continue
            d = g.exterior.distance(Point(q))
            inside = g.contains(Point(q))
            if (outside and not inside and 0.5 <= d <= 4.0) or (not outside and inside and d >= 0.5):
                p = q
                break
        return OffsetAxis(base, bp, (_r(p[0]), _r(p[1])))

    def build(self):
        prof = dict(self.base_params.build().profile)
        return Draft(_moved(prof, 0.0, (-self.axis_mm[0], -self.axis_mm[1])), 1)


#: Long or L-shaped bases the held-far family holds near an end or a corner.
FAR_BASES = ("rect", "rounded-rect", "ellipse", "ell", "tee", "trapezoid", "union")


@_family("held-far", "offset", named_only=True, own_size=True, reach_mm=44.0)
@dataclass(frozen=True)
class HeldFar:
    """(named only) A long or L-shaped part, 20-50 mm over its longest side, held near an end
    or a corner: the axis 8-25 mm from the centroid, inside the material (75 %) or 1-10 mm
    outside it (a bracket held beside its edge); symmetry 1. Users' files do this (an L-bracket
    gripped at its corner, a connector held by its cable end) and the other families reach
    at most ~10 mm off the centroid."""
    base: str
    base_params: Any
    stretch: float                   # the base shape's scale factor
    axis_mm: tuple[float, float]     # the point of the scaled base shape that becomes the plug axis

    @staticmethod
    def draw(rng):
        from sim.geometry import profile_polygon
        from sim.objects import parse_profile

        base = str(rng.choice(FAR_BASES))
        bp = FAMILIES[base].draw(rng)
        prof = bp.build().profile
        minx, miny, maxx, maxy = profile_polygon(parse_profile(prof, "base")).bounds
        k = _r(rng.uniform(20.0, 50.0) / max(maxx - minx, maxy - miny, 1e-6), 3)
        g = profile_polygon(parse_profile(_scaled(prof, k), "base"))
        c = g.centroid
        outside = rng.random() < 0.25
        minx, miny, maxx, maxy = g.bounds
        best, best_d = (c.x, c.y), -1.0
        for _ in range(400):
            q = (rng.uniform(minx - 10, maxx + 10), rng.uniform(miny - 10, maxy + 10))
            r = math.dist(q, (c.x, c.y))
            if not 8.0 <= r <= 25.0:
                continue
            d = g.exterior.distance(Point(q))
            inside = g.contains(Point(q))
            if (outside and not inside and 1.0 <= d <= 10.0) or (not outside and inside and d >= 1.0):
                best = q
                break
            if inside and r > best_d:   # else the farthest point in the material found
                best, best_d = q, r
        return HeldFar(base, bp, k, (_r(best[0]), _r(best[1])))

    def build(self):
        prof = _scaled(self.base_params.build().profile, self.stretch)
        return Draft(_moved(prof, 0.0, (-self.axis_mm[0], -self.axis_mm[1])), 1)


@_family("gear", "gear", wide_only=True)
@dataclass(frozen=True)
class Gear:
    """Spur gear or splined shaft with 11-24 teeth (symmetry = teeth); wide universe only
    (the standard universe's symmetry stops at 10)."""
    teeth: int
    r_root_mm: float
    tooth_h_mm: float
    tooth_frac: float     # the tooth's share of its pitch angle at the root
    phase_deg: float

    @staticmethod
    def draw(rng):
        return Gear(int(rng.integers(11, 25)), _r(rng.uniform(4, 15), 2), _r(rng.uniform(0.6, 2.5), 2),
                    _r(rng.uniform(0.35, 0.6), 3), _r(rng.uniform(0, 360), 1))

    def build(self):
        n, r0, r1 = self.teeth, self.r_root_mm, self.r_root_mm + self.tooth_h_mm
        w_root = self.tooth_frac * 2 * math.pi / n
        w_tip = 0.7 * w_root          # flanks lean in, as a spur tooth's do
        pts = []
        for k in range(n):
            c = math.radians(self.phase_deg) + 2 * math.pi * k / n
            for r, a in ((r0, c - w_root / 2), (r1, c - w_tip / 2), (r1, c + w_tip / 2), (r0, c + w_root / 2)):
                pts.append([_r(r * math.cos(a)), _r(r * math.sin(a))])
        return Draft(_poly(pts), n)


def _scaled(profile: dict, k: float) -> dict:
    """The profile with every length (the *_mm fields, parts included) multiplied by k."""
    def mul(v):
        return [mul(x) for x in v] if isinstance(v, (list, tuple)) else _r(float(v) * k)

    out = {}
    for key, v in profile.items():
        if key == "parts":
            out[key] = [_scaled(p, k) for p in v]
        elif key.endswith("_mm"):
            out[key] = mul(v)
        else:
            out[key] = v
    return out


def _moved(profile: dict, deg: float, shift=(0.0, 0.0)) -> dict:
    """The profile rotated by deg about the plug axis, then shifted (mm): composes with
    the profile's own angle_deg / center_mm (rotate, then translate, as sim.geometry)."""
    out = dict(profile)
    a = float(out.get("angle_deg", 0.0))
    cx, cy = out.get("center_mm", [0.0, 0.0])
    t = math.radians(deg)
    nx, ny = cx * math.cos(t) - cy * math.sin(t) + shift[0], cx * math.sin(t) + cy * math.cos(t) + shift[1]
    if deg:
        out["angle_deg"] = _r((a + deg) % 360.0, 2)
    if nx or ny:
        out["center_mm"] = [_r(nx), _r(ny)]
    return out


# ------------------------------------------------------------------ object parameters
def _colour(rng, s_range, v_range) -> list[float]:
    r, g, b = colorsys.hsv_to_rgb(rng.uniform(0, 1), rng.uniform(*s_range), rng.uniform(*v_range))
    return [_r(r), _r(g), _r(b)]


@dataclass(frozen=True)
class ObjectParams:
    """Everything around the profile (mm)."""
    clearance_mm: float
    depth_mm: float
    chamfer_mm: float
    length_mm: float
    outer_mm: tuple[float, float, float]
    plug_rgba: tuple[float, float, float, float]
    socket_rgba: tuple[float, float, float, float]

    @staticmethod
    def draw(rng, hole_bounds_mm: tuple[float, float, float, float], clearance_mm: float,
             ranges: Ranges = RANGES["standard"]):
        """Housing sized to leave at least ranges.min_wall_mm around the hole (None if no
        housing of the largest size does)."""
        minx, miny, maxx, maxy = hole_bounds_mm
        need_x = 2 * max(-minx, maxx) + 2 * ranges.min_wall_mm
        need_y = 2 * max(-miny, maxy) + 2 * ranges.min_wall_mm
        if max(need_x, need_y) > ranges.housing_mm[1]:
            return None
        ox = max(rng.uniform(*ranges.housing_mm), math.ceil(need_x))
        oy = max(rng.uniform(*ranges.housing_mm), math.ceil(need_y))
        oz = rng.uniform(*ranges.housing_height_mm)
        depth = rng.uniform(ranges.depth_mm[0], min(ranges.depth_mm[1], oz - 3.0))
        chamfer = 0.0 if rng.random() < 0.1 else rng.uniform(0.3, min(1.5, depth / 3))
        length = min(60.0, max(25.0, rng.uniform(depth + 16, depth + 30)))
        plug = _colour(rng, (0.35, 1.0), (0.35, 1.0))
        for _ in range(20):  # the housing stays distinguishable from the plug
            sock = _colour(rng, (0.0, 0.8), (0.12, 0.85))
            if math.dist(plug, sock) >= 0.3:
                break
        alpha = 1.0 if rng.random() < 0.9 else _r(rng.uniform(0.55, 0.9), 2)
        return ObjectParams(clearance_mm, _r(depth, 1), _r(chamfer, 2), _r(length, 1),
                            (_r(ox, 1), _r(oy, 1), _r(oz, 1)), (*plug, alpha), (*sock, 1.0))


# -------------------------------------------------------------------------------- TOML
def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if not math.isfinite(v):
            raise ValueError(f"not a finite number: {v}")
        return repr(_r(v, 4))
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{ " + ", ".join(f"{k} = {_toml_value(x)}" for k, x in v.items()) + " }"
    raise TypeError(f"cannot write {type(v).__name__} to TOML")


def object_toml(name: str, category: str, symmetry: int, profile: dict, op: ObjectParams,
                description: str = "") -> str:
    """SPEC §3 object-file text (parse it with sim.objects.parse_object)."""
    lines = [f"# Generated by sim.procedural. {description}".rstrip(),
             f"name = {_toml_value(name)}", f"category = {_toml_value(category)}",
             f"symmetry = {int(symmetry)}"]
    if description:
        lines.append(f"description = {_toml_value(description)}")
    lines += ["[plug]", f"profile = {_toml_value(profile)}", f"length_mm = {_toml_value(op.length_mm)}",
              f"rgba = {_toml_value(list(op.plug_rgba))}",
              "[socket]", f"clearance_mm = {_toml_value(op.clearance_mm)}",
              f"depth_mm = {_toml_value(op.depth_mm)}", f"chamfer_mm = {_toml_value(op.chamfer_mm)}",
              f"outer_mm = {_toml_value(list(op.outer_mm))}", f"rgba = {_toml_value(list(op.socket_rgba))}"]
    return "\n".join(lines) + "\n"


# ------------------------------------------------------------------------------ drawing
@dataclass
class Drawn:
    """One draw: the file text when valid, else the reason it was refused."""
    family: str
    name: str
    text: str | None
    reason: str | None
    symmetry: int | None = None
    nearest_heldout: str | None = None
    heldout_iou: float | None = None
    params: dict | None = None


def _jsonable(x):
    if hasattr(x, "__dataclass_fields__"):
        return {f.name: _jsonable(getattr(x, f.name)) for f in fields(x)}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, dict):
        return {k: _jsonable(v) for k, v in x.items()}
    return x


def object_name(seed: int, index: int, family: str) -> str:
    return f"gen-{seed}-{index:05d}-{family}"


def default_families(ranges: Ranges) -> list[str]:
    """The families a universe draws from when none are named (in registration order,
    which the draws depend on)."""
    return [n for n, f in FAMILIES.items()
            if not f.named_only and (ranges.wide_families or not f.wide_only)]


def draw_object(seed: int, index: int, attempt: int = 0, families: list[str] | None = None,
                ranges: str | Ranges = "standard") -> Drawn:
    """Draw object `index` of universe `seed` (attempt k replaces a refused attempt k-1).

    Deterministic in (seed, index, attempt, families, ranges). Checks everything but the
    guided insertion: symmetry, the held-out distance, the housing, and the file's validation.
    """
    from sim.geometry import hole_polygon, profile_polygon
    from sim.objects import parse_object, parse_profile
    from sim.shape_distance import HELDOUT_IOU_LIMIT, nearest_heldout, symmetry_order

    rg = ranges_named(ranges)
    names = default_families(rg) if not families else list(families)
    rng = np.random.default_rng([seed, index, attempt])
    fam = FAMILIES[names[int(rng.integers(len(names)))]]
    name = object_name(seed, index, fam.name)
    p = fam.draw(rng)
    draft = p.build()
    k = 1.0
    if rg.scale != (1.0, 1.0):   # drawn only when scaling, so standard draws keep their stream
        k = _r(math.exp(rng.uniform(math.log(rg.scale[0]), math.log(rg.scale[1]))), 3)
        if fam.own_size:   # drawn all the same, so the stream stays the universe's
            k = 1.0
    deg = float(rng.uniform(0, 360)) if rng.random() < 0.25 else 0.0
    profile = _scaled(draft.profile, k) if k != 1.0 else draft.profile
    profile = _moved(profile, _r(deg, 1)) if deg else profile
    try:
        g = profile_polygon(parse_profile(profile, "profile"))
    except ObjectFileError as e:
        return Drawn(fam.name, name, None, f"invalid profile: {e}")
    if not isinstance(g, Polygon) or not g.is_valid or g.is_empty or len(g.interiors):
        return Drawn(fam.name, name, None, "profile is not one simple area")
    reach, reach_max = max(abs(c) for c in g.bounds), fam.reach_mm or rg.reach_mm
    if reach > reach_max:
        return Drawn(fam.name, name, None, f"reaches {reach:.1f} mm from the axis (> {reach_max:g})")
    if rg.min_feature_mm:
        core = g.buffer(-rg.min_feature_mm / 2)
        if core.is_empty or not isinstance(core, Polygon):
            return Drawn(fam.name, name, None, f"a part is thinner than {rg.min_feature_mm:g} mm "
                                               f"(scaled by {k:g})")
    found = symmetry_order(g)
    if found is None:
        return Drawn(fam.name, name, None, "ambiguous symmetry (a feature too small to tell)")
    if draft.symmetry is not None and found != draft.symmetry:
        return Drawn(fam.name, name, None, f"symmetry {found} found, family says {draft.symmetry}")
    sym = found
    near, v = nearest_heldout(g, sym)
    base = Drawn(fam.name, name, None, None, sym, near, round(v, 4),
                 {"shape": _jsonable(p), "angle_deg": _r(deg, 1), **({"scale": k} if k != 1.0 else {})})
    if v >= HELDOUT_IOU_LIMIT:
        base.reason = f"too close to held-out '{near}' (aligned IoU {v:.3f} >= {HELDOUT_IOU_LIMIT})"
        return base
    lo, hi = rg.clearance_mm
    clearance = _r(math.exp(rng.uniform(math.log(lo), math.log(hi))) if rg.clearance_log
                   else rng.uniform(lo, hi), 2)
    hole = g.buffer(clearance, join_style="mitre", mitre_limit=10.0)
    if symmetry_order(hole) != sym:
        base.reason = f"the {clearance} mm clearance fills the features (the hole's symmetry is not {sym})"
        return base
    op = ObjectParams.draw(rng, hole.bounds, clearance, rg)
    if op is None:
        base.reason = f"the hole does not fit a {rg.housing_mm[1]:g} mm housing"
        return base
    desc = f"family {fam.name}, universe seed {seed}, index {index}, attempt {attempt}"
    if rg.name != "standard":
        desc += f", ranges {rg.name}"
    text = object_toml(name, fam.category, sym, profile, op, desc)
    try:
        spec = parse_object(text, path=f"{name}.toml")
        hole_polygon(spec)
    except ObjectFileError as e:
        base.reason = f"does not load: {e}"
        return base
    base.text = text
    base.params["object"] = _jsonable(op)
    return base


def guided_check(spec, seed: int = 0) -> dict:
    """`studio sim check --object FILE --seed SEED` (sim.guided.check_object)."""
    from sim.guided import check_object

    return check_object(spec, seed)


def generate(n: int, seed: int, out_dir: str | Path, families: list[str] | None = None,
             check: bool = True, *, check_seeds: tuple[int, ...] = CHECK_SEEDS,
             progress: Callable[[int, int, dict], None] | None = None,
             ranges: str | Ranges = "standard") -> list[dict]:
    """Write n valid object files `<out_dir>/<name>.toml` (and `generate.json`, the report).

    Object i is the first attempt of (seed, i) that passes every check (`draw_object`;
    with check=True also the guided insertion at each of check_seeds). Files are written
    atomically; a file already there with the same text is kept (a rerun resumes), one
    with other text is an error. Returns the report rows, refused attempts included
    (status "rejected" with the reason).
    """
    from sim.files import atomic_write_json, atomic_write_text
    from sim.objects import parse_object

    if isinstance(n, bool) or not isinstance(n, int) or n < 0 or n > 100_000:
        raise ValueError(f"n must be an integer 0..100000, got {n!r}")
    if isinstance(seed, bool) or not isinstance(seed, int) or not 0 <= seed < 2 ** 32:
        raise ValueError(f"seed must be an integer 0..2**32-1, got {seed!r}")
    if families is not None:
        families = list(families)
        bad = [f for f in families if f not in FAMILIES]
        if bad or not families:
            raise ValueError(f"unknown famil{'y' if len(bad) == 1 else 'ies'} {bad}; known: {sorted(FAMILIES)}")
    rg = ranges_named(ranges)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    rows: list[dict] = []
    t0 = time.time()
    for i in range(n):
        for attempt in range(MAX_ATTEMPTS):
            d = draw_object(seed, i, attempt, families, rg)
            row = {"index": i, "attempt": attempt, "family": d.family, "name": d.name,
                   "symmetry": d.symmetry, "nearest_heldout": d.nearest_heldout,
                   "heldout_iou": d.heldout_iou}
            if d.text is None:
                rows.append({**row, "status": "rejected", "reason": d.reason})
                continue
            path = out / f"{d.name}.toml"
            if path.exists():
                if path.read_text(encoding="utf-8") != d.text:
                    raise FileExistsError(f"{path} exists with other content; not overwritten "
                                          f"(another universe or generator version: use a new --out)")
                rows.append({**row, "status": "exists", "file": str(path), "params": d.params})
                break
            if check:
                spec = parse_object(d.text, path=str(path))
                checks = [guided_check(spec, s) for s in check_seeds]
                failed = [c for c in checks if not c["inserted"]]
                if failed:
                    c = failed[0]
                    rows.append({**row, "status": "rejected", "checks": checks,
                                 "reason": f"guided insertion failed at seed {c['seed']} "
                                           f"(depth {c['depth_mm']:.2f} mm, axis error {c['axis_error_mm']:.2f} mm)"})
                    continue
                row["checks"] = checks
            atomic_write_text(path, d.text)
            rows.append({**row, "status": "written", "file": str(path), "params": d.params})
            break
        else:
            raise RuntimeError(f"object {i} of seed {seed}: {MAX_ATTEMPTS} attempts refused "
                               f"(last: {rows[-1].get('reason')})")
        if progress is not None:
            progress(i + 1, n, rows[-1])
    summary = {"n": n, "seed": seed, "ranges": rg.name, "families": families or sorted(default_families(rg)),
               "check": check,
               "check_seeds": list(check_seeds) if check else [], "wall_s": round(time.time() - t0, 1),
               "written": sum(r["status"] == "written" for r in rows),
               "kept": sum(r["status"] == "exists" for r in rows),
               "rejected": sum(r["status"] == "rejected" for r in rows), "rows": rows}
    atomic_write_json(out / "generate.json", summary)
    return rows


def families_table() -> list[dict]:
    """name, category, parameters and summary of every family (docs, `--list-families`)."""
    return [{"name": f.name, "category": f.category, "params": [x.name for x in fields(f.params)], "doc": f.doc,
             "wide_only": f.wide_only, "named_only": f.named_only} for f in FAMILIES.values()]
