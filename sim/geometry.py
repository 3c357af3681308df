"""Profiles to collision geometry (pure geometry, no MuJoCo, no IO).

MuJoCo collides a mesh as its convex hull, so every solid here is emitted as a list of
convex pieces, each an (N, 3) vertex array in metres whose hull *is* the piece:

- the plug: its cross-section decomposed into convex polygons, each extruded over the
  plug length (TCP frame: z = 0 at the tip, z up towards the hand);
- the socket (socket frame: origin on the hole axis in the top face, z up, top face at
  z = 0): a floor slab, and walls around the hole (the profile grown by the clearance).
  Surfaces the plug slides on (the hole walls and the chamfer) never carry a seam between
  pieces: for a convex hole each wall piece spans one hole edge, bounded by the mitre
  bisectors at its ends and carrying its chamfer face (pieces tile exactly); for a
  non-convex hole each edge gets a wall strip as thick as the material allows, convex
  corners get a fan piece, and the rest of the block is filled with convex pieces of a
  constrained Delaunay triangulation merged greedily (Hertel-Mehlhorn). Pieces of one
  body may overlap; MuJoCo never collides geoms of the same body.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import shapely
from shapely import affinity
from shapely.geometry import MultiPolygon, Point, Polygon, box
from shapely.ops import unary_union

from sim.errors import MIN_FEATURE_MM, ObjectFileError

CIRCLE_SEGMENTS = 48          # polygon sides for a circle: 0.01 mm error at r = 5 mm
MM = 1e-3
#: Outlines with more vertices than this are simplified (Douglas-Peucker, topology kept)
#: at SIMPLIFY_MM, far below any clearance the arm can insert into: a CAD export's
#: finely sampled arcs lose their redundant points, real features stay.
SIMPLIFY_ABOVE_VERTICES = 128
SIMPLIFY_MM = 0.01
#: Most outline vertices (after simplification) an object may have. Each becomes a plug
#: piece edge and about two socket wall pieces; the limit bounds the model build and the
#: number of geoms the simulation collides (docs/OBJECTS.md).
MAX_OUTLINE_VERTICES = 400


# ------------------------------------------------------------------- profile polygons
def profile_polygon(profile) -> Polygon:
    """Cross-section polygon (mm) of a `sim.objects.Profile`, placed by center/angle.

    Outlines of more than SIMPLIFY_ABOVE_VERTICES vertices come back simplified at
    SIMPLIFY_MM (the library's and most hand-written files are far below it, unchanged).
    """
    g = _raw_polygon(profile)
    if isinstance(g, Polygon) and g.is_valid and len(g.exterior.coords) - 1 > SIMPLIFY_ABOVE_VERTICES:
        s = g.simplify(SIMPLIFY_MM, preserve_topology=True)
        if isinstance(s, Polygon) and s.is_valid and not s.is_empty:
            g = s
    return g


def _raw_polygon(profile) -> Polygon:
    k, p = profile.kind, profile.params
    if k == "rect":
        w, h, r = p["w_mm"], p["h_mm"], p.get("corner_mm", 0.0)
        if r > 0:
            g = box(-w / 2 + r, -h / 2 + r, w / 2 - r, h / 2 - r).buffer(
                r, quad_segs=max(2, CIRCLE_SEGMENTS // 8))
        else:
            g = box(-w / 2, -h / 2, w / 2, h / 2)
    elif k == "circle":
        g = Point(0, 0).buffer(p["d_mm"] / 2, quad_segs=CIRCLE_SEGMENTS // 4)
    elif k == "polygon":
        g = Polygon(p["points_mm"])
    elif k == "union":
        g = unary_union([_raw_polygon(c) for c in profile.parts])
    else:  # pragma: no cover - validated earlier
        raise ValueError(f"unknown profile kind {k!r}")
    if profile.angle_deg:
        g = affinity.rotate(g, profile.angle_deg, origin=(0, 0))
    cx, cy = profile.center_mm
    if cx or cy:
        g = affinity.translate(g, cx, cy)
    return g


def _orient_ccw(poly: Polygon) -> Polygon:
    return shapely.geometry.polygon.orient(poly, 1.0)


def validate_geometry(spec) -> None:
    """Geometric checks of an ObjectSpec; raises ObjectFileError naming the field."""
    where = f"{spec.path} [plug] profile"
    g = profile_polygon(spec.plug.profile)
    if spec.plug.profile.kind == "polygon" and not Polygon(spec.plug.profile.params["points_mm"]).is_valid:
        raise ObjectFileError(f"{where}: field 'points_mm' self-intersects "
                              f"({shapely.is_valid_reason(Polygon(spec.plug.profile.params['points_mm']))})")
    if not g.is_valid or g.is_empty:
        raise ObjectFileError(f"{where}: the profile is not a valid area ({shapely.is_valid_reason(g)})")
    if not isinstance(g, Polygon):
        raise ObjectFileError(f"{where}: union parts must overlap or touch into one piece "
                              f"(got {len(getattr(g, 'geoms', []))} separate pieces)")
    if len(g.interiors):
        raise ObjectFileError(
            f"{where}: the profile must have no holes ({len(g.interiors)} found): a plug with a hole "
            f"through it would need a post standing in the socket's hole, which the socket builder does "
            f"not make. Give the outline only (a ring-shaped part inserts by its outer wall), or join "
            f"the parts with a web that leaves no enclosed gap")
    # The plug axis (0, 0) may lie outside the material (SPEC §3: an L held at its notch):
    # the TCP is a frame on the gripper, and success is judged against the seated pose.
    n_vert = len(g.exterior.coords) - 1
    if n_vert > MAX_OUTLINE_VERTICES:
        raise ObjectFileError(
            f"{where}: the outline has {n_vert} vertices (after simplifying at {SIMPLIFY_MM} mm); "
            f"at most {MAX_OUTLINE_VERTICES} are supported, because each becomes collision "
            f"geometry. Simplify the outline (e.g. shapely's simplify with a tolerance well "
            f"below clearance_mm) or drop detail finer than the clearance")
    # Thinness: what survives an opening (erode, then grow back) by half the minimum
    # feature is the part at least MIN_FEATURE_MM thick; most of the plug must be.
    half = MIN_FEATURE_MM / 2
    thick = g.buffer(-half).buffer(half)
    if thick.area < 0.5 * g.area:
        width = 2.0 * shapely.maximum_inscribed_circle(g, tolerance=0.002).length
        raise ObjectFileError(
            f"{where}: the profile is too thin: {100 * (1 - thick.area / g.area):.0f} % of its "
            f"area is narrower than {MIN_FEATURE_MM} mm (at its widest {width:.3g} mm across); "
            f"plug features must exceed {MIN_FEATURE_MM} mm, as rect w_mm/h_mm and circle d_mm must")
    minx, miny, maxx, maxy = g.bounds
    ox, oy, _ = spec.socket.outer_mm
    hole = hole_polygon(spec)
    hb = hole.bounds
    margin = 2.0
    # the thinnest wall between the hole's bounds and the block's sides, with 10 µm of slack:
    # a block of exactly hole + 2 x 2 mm must pass, and the mitred outline of a round corner
    # grown by the clearance overshoots by a few µm (a 4 mm stadium end: 4.3 µm)
    wall = min(ox / 2 - max(-hb[0], hb[2]), oy / 2 - max(-hb[1], hb[3]))
    if wall < margin - 0.01:
        raise ObjectFileError(f"{spec.path} [socket]: field 'outer_mm' = {list(spec.socket.outer_mm)} "
                              f"leaves less than {margin} mm of wall around the hole "
                              f"(hole spans x {hb[0]:.1f}..{hb[2]:.1f}, y {hb[1]:.1f}..{hb[3]:.1f} mm)")
    if spec.socket.chamfer_mm > 0.8 * wall:
        raise ObjectFileError(f"{spec.path} [socket]: field 'chamfer_mm' = {spec.socket.chamfer_mm:g} is too wide "
                              f"for the block: the lead-in would cut through its thinnest wall ({wall:.2f} mm "
                              f"around the hole; at most 0.8 x that, {0.8 * wall:.2f} mm). Make outer_mm larger "
                              f"or the chamfer smaller")
    if max(maxx - minx, maxy - miny) > 75.0:
        raise ObjectFileError(f"{where}: the plug is wider than the 75 mm the gripper opens")
    n = spec.symmetry
    if n >= 2 or n == 0:
        angles = [360.0 / n] if n >= 2 else [7.0, 45.0, 90.0]
        for a in angles:
            r = affinity.rotate(g, a, origin=(0, 0))
            diff = r.symmetric_difference(g).area
            if diff > 0.01 * g.area:
                raise ObjectFileError(
                    f"{spec.path}: field 'symmetry' = {n} but the profile changes under a "
                    f"{a:g} deg rotation about the plug axis ({100 * diff / g.area:.1f} % of its area)")


# ------------------------------------------------------------- rotational symmetry
# A rotation is a symmetry of a profile when the rotated outline stays this close to it
# (IoU, and Hausdorff distance in mm); it is clearly not one below these. In between the
# shape is ambiguous (a 0.3 mm key on a 30 mm round) and the generator draws another.
_SYM_IOU, _SYM_HAUSDORFF_MM = 0.995, 0.1
_ASYM_IOU, _ASYM_HAUSDORFF_MM = 0.99, 0.5
#: Orders above this count as round (order 0): a 48-gon circle is invariant under 7.5 deg.
MAX_ORDER = 24


def iou(a: Polygon, b: Polygon) -> float:
    """Intersection over union of two polygons (no alignment)."""
    inter = a.intersection(b).area
    union = a.area + b.area - inter
    return float(inter / union) if union > 0 else 0.0


def rotated_about_axis(g: Polygon, deg: float) -> Polygon:
    """g (mm) turned by `deg` about the plug axis (0, 0)."""
    return affinity.rotate(g, deg, origin=(0, 0))


def rotation_is_symmetry(g: Polygon, deg: float) -> bool | None:
    """True if rotating g by `deg` about the plug axis (0, 0) maps it onto itself, False if
    clearly not, None if too close to tell (see the module's thresholds)."""
    r = rotated_about_axis(g, deg)
    v = iou(g, r)
    h = g.exterior.hausdorff_distance(r.exterior)
    if v >= _SYM_IOU and h <= _SYM_HAUSDORFF_MM:
        return True
    if v < _ASYM_IOU or h >= _ASYM_HAUSDORFF_MM:
        return False
    return None


def symmetry_order(g: Polygon, max_order: int = MAX_ORDER) -> int | None:
    """The rotational symmetry order of g about (0, 0): the largest n <= max_order with
    g invariant under 360/n deg, 0 (round) if invariant beyond max_order, 1 for none;
    None when some rotation is ambiguous (neither clearly a symmetry nor clearly not)."""
    order = 1
    for n in range(2, max_order + 1):
        s = rotation_is_symmetry(g, 360.0 / n)
        if s is None:
            return None
        if s:
            order = n
    if order > 1:
        # Round if also invariant at angles no finite order below MAX_ORDER explains.
        odd = [rotation_is_symmetry(g, a) for a in (7.0, 45.0 + 3.3, 100.1)]
        if all(odd):
            return 0
        if any(o is None for o in odd):
            return None
    elif all(rotation_is_symmetry(g, a) for a in (7.0, 48.3, 100.1)):
        return 0
    return order


def finer_symmetry(spec) -> int | None:
    """The profile's own rotational symmetry order when it is finer than the one the file
    declares (0 = round; a declared 3 on a hexagon: 6), else None. Declared orders that the
    profile does not have are refused by `validate_geometry`; a lower one is legal but
    wrong for insertion: the hole is the same outline grown by the clearance, so a plug
    turned by 360/order seats just as well, and the declared order would count it a failure."""
    found = symmetry_order(profile_polygon(spec.plug.profile))
    declared = spec.symmetry
    if found is None or found == declared or declared == 0:
        return None
    if found == 0 or (found > declared and found % max(declared, 1) == 0):
        return found
    return None


def plug_anchor_mm(spec) -> tuple[float, float]:
    """(2,) a point of the plug's material (mm, plug frame) that lies inside the hole when,
    and only when, the plug is over it: the plug axis (0, 0) when it lies inside the
    material (every library object), else the centre of the profile's largest inscribed
    circle. Success tests this point, carried by the plug's pose, against the hole."""
    g = profile_polygon(spec.plug.profile)
    if g.buffer(-0.05).contains(Point(0, 0)):
        return (0.0, 0.0)
    c = shapely.maximum_inscribed_circle(g, tolerance=0.01).coords[0]
    return (float(c[0]), float(c[1]))


def hole_polygon(spec) -> Polygon:
    """The socket hole (mm, socket frame): the plug profile grown by the clearance."""
    g = profile_polygon(spec.plug.profile)
    c = spec.socket.clearance_mm
    if c > 0:
        # Mitre joins keep sharp corners sharp, as a machined hole would be.
        g = g.buffer(c, join_style="mitre", mitre_limit=10.0)
    g = g.simplify(1e-4, preserve_topology=True)
    # A notch narrower than twice the clearance closes, leaving sub-micron slits the
    # convex wall builder cannot take; a hole convex within 1e-4 of its area is its hull.
    excess = g.convex_hull.area - g.area
    if 1e-9 * g.area < excess <= 1e-4 * max(1.0, g.area):
        g = g.convex_hull
    return _orient_ccw(g)


# ------------------------------------------------------------- convex decomposition
def _is_convex(poly: Polygon, tol: float = 1e-6) -> bool:
    return poly.convex_hull.area - poly.area <= tol * max(1.0, poly.area)


def _cross(o, a, b) -> float:
    return (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])


def _hertel_mehlhorn(tris: list[list[tuple[float, float]]]) -> list[list[tuple[float, float]]]:
    """Merge CCW triangles sharing edges into convex pieces (Hertel-Mehlhorn).

    A shared edge (a diagonal) is removed when the two pieces' union stays convex, which
    only needs the turn at its two ends checked. Diagonals are tried longest first, so
    the big pieces form first. Work is O(diagonals x piece size), not O(pieces^2) shapely
    operations: a 160-vertex outline decomposes in milliseconds, not seconds.
    """
    pieces: dict[int, list] = {i: list(t) for i, t in enumerate(tris)}
    edge_owner: dict[tuple, int] = {}          # directed edge (a, b) -> piece holding it
    for i, t in pieces.items():
        for k in range(3):
            edge_owner[(t[k], t[(k + 1) % 3])] = i
    diagonals = {}
    for (a, b) in edge_owner:
        if (b, a) in edge_owner and (b, a) not in diagonals:
            diagonals[(a, b)] = math.dist(a, b)
    tol = 1e-12
    for (a, b) in sorted(diagonals, key=lambda e: -diagonals[e]):
        i, j = edge_owner.get((a, b)), edge_owner.get((b, a))
        if i is None or j is None or i == j:
            continue
        P, Q = pieces[i], pieces[j]
        ia = P.index(a)
        Pr = P[ia + 1:] + P[:ia + 1]            # starts at b, ends at a
        jb = Q.index(b)
        Qr = Q[jb + 1:] + Q[:jb + 1]            # starts at a, ends at b
        if Pr[0] != b or Qr[0] != a:            # the edge is not consecutive: no merge
            continue
        merged = Pr + Qr[1:-1]
        # Turns at a (P's last-but-one -> a -> Q's first interior) and b.
        if _cross(Pr[-2], a, Qr[1]) < -tol * max(1.0, math.dist(Pr[-2], Qr[1]) ** 2):
            continue
        if _cross(Qr[-2], b, Pr[1]) < -tol * max(1.0, math.dist(Qr[-2], Pr[1]) ** 2):
            continue
        pieces[i] = merged
        del pieces[j]
        del edge_owner[(a, b)], edge_owner[(b, a)]
        for k in range(len(Q)):
            e = (Q[k], Q[(k + 1) % len(Q)])
            if edge_owner.get(e) == j:
                edge_owner[e] = i
    return list(pieces.values())


def convex_decompose(poly: Polygon | MultiPolygon) -> list[Polygon]:
    """Convex pieces whose union is `poly` (constrained Delaunay + Hertel-Mehlhorn merging)."""
    polys = list(poly.geoms) if isinstance(poly, MultiPolygon) else [poly]
    out: list[Polygon] = []
    for pg in polys:
        if pg.is_empty or pg.area < 1e-9:
            continue
        if len(pg.interiors) == 0 and _is_convex(pg):
            out.append(_orient_ccw(pg))
            continue
        tris = []
        for t in shapely.constrained_delaunay_triangles(pg).geoms:
            if t.area <= 1e-10:
                continue
            c = [tuple(xy) for xy in np.asarray(_orient_ccw(t).exterior.coords)[:-1]]
            tris.append(c)
        for piece in _hertel_mehlhorn(tris):
            q = Polygon(piece)
            if q.is_valid and q.area > 1e-10:
                out.append(_orient_ccw(q.simplify(1e-7)))
            else:  # a degenerate merge (should not happen): fall back to its hull
                out.append(_orient_ccw(q.convex_hull))
    return out


# ------------------------------------------------------------------------ the plug
def _prism(poly: Polygon, z0: float, z1: float, scale: float = MM) -> np.ndarray:
    xy = np.asarray(poly.exterior.coords)[:-1]
    n = len(xy)
    v = np.zeros((2 * n, 3))
    v[:n, :2] = xy
    v[n:, :2] = xy
    v[:n, 2] = z0
    v[n:, 2] = z1
    return v * scale


PLUG_TIP_CHAMFER_MM = 0.3


def plug_pieces(spec) -> list[np.ndarray]:
    """Convex pieces (m) of the plug in the TCP frame: z from 0 (tip) up to length.

    The tip carries a 0.3 mm 45-degree lead-in, as machined plugs do: a perfectly sharp
    tip edge can rest on the sharp lip between the hole's chamfer and its wall, where the
    contact normal turns vertical and friction holds the plug.
    """
    g = _orient_ccw(profile_polygon(spec.plug.profile))
    r = PLUG_TIP_CHAMFER_MM
    inner = g.buffer(-r, join_style="mitre")
    out = []
    for p in convex_decompose(g):
        tip = p.intersection(inner)
        body = _prism(p, r, spec.plug.length_mm)
        if tip.is_empty or tip.area < 1e-6:
            out.append(_prism(p, 0.0, spec.plug.length_mm))
            continue
        tip = tip.convex_hull
        tip_xy = np.asarray(tip.exterior.coords)[:-1] if isinstance(tip, Polygon) else np.asarray(tip.coords)
        tip_v = np.column_stack([tip_xy, np.zeros(len(tip_xy))]) * MM
        out.append(np.vstack([tip_v, body]))
    return out


# ---------------------------------------------------------------------- the socket
@dataclass
class SocketGeometry:
    """Socket solids in the socket frame (m). `walls` touch the hole; `fill` and `floor` do not."""

    walls: list[np.ndarray]
    fill: list[np.ndarray]
    floor: np.ndarray
    hole_mm: Polygon

    @property
    def pieces(self) -> list[np.ndarray]:
        return [self.floor, *self.walls, *self.fill]


def _edge_normals(xy: np.ndarray) -> np.ndarray:
    """Outward (away from a CCW polygon's interior) unit normals of edges i -> i+1."""
    d = np.roll(xy, -1, axis=0) - xy
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    return np.stack([d[:, 1], -d[:, 0]], axis=1)


def _ray_to_box(p: np.ndarray, d: np.ndarray, hx: float, hy: float) -> np.ndarray:
    """Point where the ray p + s d (s > 0) leaves the box |x| <= hx, |y| <= hy."""
    s = np.inf
    for k, h in ((0, hx), (1, hy)):
        if d[k] > 1e-12:
            s = min(s, (h - p[k]) / d[k])
        elif d[k] < -1e-12:
            s = min(s, (-h - p[k]) / d[k])
    return p + s * d


def _convex_hole_walls(xy, normals, hx, hy, depth, chamfer, top=0.0) -> list[np.ndarray]:
    n = len(xy)
    n_prev = np.roll(normals, 1, axis=0)
    mitre = normals + n_prev
    mitre /= (1.0 + np.sum(normals * n_prev, axis=1, keepdims=True))   # |m| = 1/cos(theta/2)
    far = [_ray_to_box(xy[i], mitre[i] / np.linalg.norm(mitre[i]), hx, hy) for i in range(n)]
    rect = Polygon([(-hx, -hy), (hx, -hy), (hx, hy), (-hx, hy)])
    walls = []
    for i in range(n):
        j = (i + 1) % n
        # The wall region of edge i: outside the edge, between the bisectors at its ends.
        wedge = Polygon([xy[i], far[i], *_box_corners_between(far[i], far[j], hx, hy), far[j], xy[j]])
        region = wedge.intersection(rect)
        if region.is_empty or region.area < 1e-9:
            continue
        region = _orient_ccw(region.convex_hull)
        pts = np.asarray(region.exterior.coords)[:-1]
        layers = []
        for q in pts:
            on_i = np.linalg.norm(q - xy[i]) < 1e-7
            on_j = np.linalg.norm(q - xy[j]) < 1e-7
            layers.append([q[0], q[1], top - depth])
            if (on_i or on_j) and chamfer > 0:
                layers.append([q[0], q[1], top - chamfer])
                m = mitre[i] if on_i else mitre[j]
                layers.append([q[0] + chamfer * m[0], q[1] + chamfer * m[1], top])
            else:
                layers.append([q[0], q[1], top])
        walls.append(np.asarray(layers) * MM)
    return walls


def _box_corners_between(a, b, hx, hy):
    """Box corners passed going counter-clockwise along the box boundary from a to b."""
    corners = [(hx, -hy), (hx, hy), (-hx, hy), (-hx, -hy)]

    def perim(p):  # position along the CCW perimeter starting at (hx, -hy)
        x, y = p
        if abs(x - hx) < 1e-9:
            return y + hy
        if abs(y - hy) < 1e-9:
            return 2 * hy + (hx - x)
        if abs(x + hx) < 1e-9:
            return 2 * hy + 2 * hx + (hy - y)
        return 4 * hy + 2 * hx + (x + hx)

    L = 4 * (hx + hy)
    sa, sb = perim(a), perim(b)
    if sb < sa:
        sb += L
    cps = [0.0, 2 * hy, 2 * hy + 2 * hx, 4 * hy + 2 * hx]
    out = []
    for k in range(2):
        for c, s in zip(corners, cps):
            s2 = s + k * L
            if sa < s2 < sb:
                out.append((s2, c))
    return [c for _, c in sorted(out)]


def _general_hole_walls(hole: Polygon, material: Polygon, depth, chamfer, top=0.0):
    xy = np.asarray(hole.exterior.coords)[:-1]
    n = len(xy)
    normals = _edge_normals(xy)
    thick = np.zeros(n)
    walls, covered = [], []
    shapely.prepare(material)   # fast exact containment first; the area test where it fails

    def near(pts, pad=0.5):
        # The material clipped to a box around a candidate piece: the same difference as
        # with the whole block, but against a few vertices instead of the whole outline
        # (a 400-vertex hole: 3 s -> a fraction of it).
        lo, hi = np.min(pts, axis=0) - pad, np.max(pts, axis=0) + pad
        return shapely.clip_by_rect(material, lo[0], lo[1], hi[0], hi[1])

    for i in range(n):
        j = (i + 1) % n
        local = near([xy[i], xy[j], xy[j] + 3.0 * normals[i], xy[i] + 3.0 * normals[i]])
        for t in (3.0, 2.0, 1.5, 1.0, 0.7, 0.5, 0.3, 0.15):
            strip = Polygon([xy[i], xy[j], xy[j] + t * normals[i], xy[i] + t * normals[i]])
            if (shapely.contains(material, strip)
                    or strip.difference(local).area < 1e-5 * max(strip.area, 1e-9) + 1e-9):
                thick[i] = t
                break
        t = thick[i]
        if t <= 0:
            continue
        covered.append(Polygon([xy[i], xy[j], xy[j] + t * normals[i], xy[i] + t * normals[i]]))
        c = min(chamfer, 0.8 * t)
        n_i = normals[i]
        pts = [[*xy[i], top - depth], [*xy[j], top - depth],
               [*(xy[i] + t * n_i), top - depth], [*(xy[j] + t * n_i), top - depth],
               [*(xy[i] + t * n_i), top], [*(xy[j] + t * n_i), top]]
        if c > 0:
            pts += [[*xy[i], top - c], [*xy[j], top - c],
                    [*(xy[i] + c * n_i), top], [*(xy[j] + c * n_i), top]]
        else:
            pts += [[*xy[i], top], [*xy[j], top]]
        walls.append(np.asarray(pts) * MM)
    # Fan pieces at convex hole corners (material angle > 180 deg), where strips part.
    for i in range(n):
        h = (i - 1) % n
        d_in = xy[i] - xy[h]
        d_out = xy[(i + 1) % n] - xy[i]
        if d_in[0] * d_out[1] - d_in[1] * d_out[0] <= 1e-12:   # right turn: strips overlap
            continue
        t = min(thick[h], thick[i])
        if t <= 0:
            continue
        bis = normals[h] + normals[i]
        bis /= np.linalg.norm(bis)
        local = near([xy[i], xy[i] + t * normals[h], xy[i] + t * bis, xy[i] + t * normals[i]])
        for tt in (t, 0.7 * t, 0.5 * t, 0.3 * t):
            fan = Polygon([xy[i], xy[i] + tt * normals[h], xy[i] + tt * bis, xy[i] + tt * normals[i]])
            if fan.is_valid and (shapely.contains(material, fan)
                                 or fan.difference(local).area < 1e-5 * fan.area + 1e-9):
                break
        else:
            continue
        covered.append(fan)
        c = min(chamfer, 0.8 * tt)
        outer = [xy[i] + tt * normals[h], xy[i] + tt * bis, xy[i] + tt * normals[i]]
        pts = [[*xy[i], top - depth]] + [[*q, top - depth] for q in outer] + [[*q, top] for q in outer]
        if c > 0:
            pts += [[*xy[i], top - c], [*(xy[i] + c * normals[h]), top], [*(xy[i] + c * normals[i]), top]]
        else:
            pts += [[*xy[i], top]]
        walls.append(np.asarray(pts) * MM)
    return walls, unary_union(covered)


def socket_geometry(spec) -> SocketGeometry:
    """Convex pieces of the socket block with its chamfered hole (socket frame, m)."""
    hole = hole_polygon(spec)
    ox, oy, oz = spec.socket.outer_mm
    depth, chamfer = spec.socket.depth_mm, spec.socket.chamfer_mm
    hx, hy = ox / 2, oy / 2
    rect = box(-hx, -hy, hx, hy)
    floor = _prism(rect, -oz, -depth)
    xy = np.asarray(hole.exterior.coords)[:-1]
    if _is_convex(hole, 1e-4):
        walls = _convex_hole_walls(xy, _edge_normals(xy), hx, hy, depth, chamfer)
        fill: list[np.ndarray] = []
    else:
        material = rect.difference(hole)
        walls, covered = _general_hole_walls(hole, material, depth, chamfer)
        # Overlap the fill slightly with the walls so no crack opens between them, but
        # keep it off the hole's edge: a sliver there would stand as a ridge in the mouth.
        # (Snapped to a 1 nm grid first: GEOS's mitred buffer divides by zero on the
        # near-collinear edges the union of strips and fans leaves.)
        keep_out = unary_union([shapely.set_precision(covered, 1e-6).buffer(-0.05, join_style="mitre"),
                                hole.buffer(0.1, join_style="mitre")])
        rest = material.difference(keep_out)
        # Arc-shaped boundaries make many slivers; the fill sits >= t away from the hole,
        # so a 0.03 mm simplification is invisible to the plug.
        rest = rest.buffer(0).simplify(0.03, preserve_topology=True)
        fill = [_prism(p, -depth, 0.0) for p in convex_decompose(rest) if p.area > 1e-4]
    return SocketGeometry(walls=walls, fill=fill, floor=floor, hole_mm=hole)


def point_in_hole(spec_or_hole, x_mm: float, y_mm: float) -> bool:
    hole = spec_or_hole if isinstance(spec_or_hole, Polygon) else hole_polygon(spec_or_hole)
    return bool(hole.contains(Point(x_mm, y_mm)))


def profile_radius_mm(spec) -> float:
    """Largest distance (mm) from the plug axis to the plug outline."""
    g = profile_polygon(spec.plug.profile)
    return float(max(math.hypot(x, y) for x, y in g.exterior.coords))
