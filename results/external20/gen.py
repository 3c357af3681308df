#!/usr/bin/env python3
"""Write 24 EasyInsert Studio object files (plug + socket) modelling real parts.

Plain python3, no extra packages.  Written from SPEC.md section 3 only.
Usage:  python3 gen.py            -> writes objects/NAME.toml next to this script
All dimensions in mm, taken from (or rounded from) datasheet / standard values noted
per part.  Polygons are written counter-clockwise.
"""
import math
from pathlib import Path

OUT = Path(__file__).resolve().parent / "objects"


# ----------------------------------------------------------------- geometry helpers
def r3(v):
    return round(v, 3)


def pts(points):
    return [[r3(x), r3(y)] for x, y in points]


def ccw_area(points):
    a = 0.0
    for i in range(len(points)):
        x1, y1 = points[i]
        x2, y2 = points[(i + 1) % len(points)]
        a += x1 * y2 - x2 * y1
    return a / 2


def chamfered_rect(w, h, c_bl=0.0, c_br=0.0, c_tr=0.0, c_tl=0.0):
    """Rectangle centred at 0, corners cut at 45 deg by the given leg lengths, CCW."""
    x, y = w / 2, h / 2
    p = []
    # bottom-left
    if c_bl:
        p += [(-x, -y + c_bl), (-x + c_bl, -y)]
    else:
        p += [(-x, -y)]
    if c_br:
        p += [(x - c_br, -y), (x, -y + c_br)]
    else:
        p += [(x, -y)]
    if c_tr:
        p += [(x, y - c_tr), (x - c_tr, y)]
    else:
        p += [(x, y)]
    if c_tl:
        p += [(-x + c_tl, y), (-x, y - c_tl)]
    else:
        p += [(-x, y)]
    # the bottom-left pair was written first; rotate so the list starts cleanly
    return p


def trapezoid(w_bottom, w_top, h, bevel=0.0):
    """Isosceles trapezoid centred at 0 with every corner bevelled, CCW."""
    corners = [(-w_bottom / 2, -h / 2), (w_bottom / 2, -h / 2),
               (w_top / 2, h / 2), (-w_top / 2, h / 2)]
    if not bevel:
        return corners
    out = []
    n = len(corners)
    for i in range(n):
        px, py = corners[i - 1]
        cx, cy = corners[i]
        nx, ny = corners[(i + 1) % n]
        def towards(ax, ay, bx, by):
            d = math.hypot(bx - ax, by - ay)
            return (ax + (bx - ax) * bevel / d, ay + (by - ay) * bevel / d)
        out.append(towards(cx, cy, px, py))
        out.append(towards(cx, cy, nx, ny))
    return out


def hexagon(af):
    """Regular hexagon, across-flats af, flats top and bottom, CCW."""
    r = af / math.sqrt(3)
    return [(r * math.cos(math.radians(60 * k)), r * math.sin(math.radians(60 * k)))
            for k in range(6)]


def d_cut(d, across_flat, n=28):
    """Round shaft of diameter d with one flat at across_flat from the far side."""
    r = d / 2
    f = across_flat - r            # distance from centre to the flat
    a = math.degrees(math.asin(f / r))
    start, end = 180 - a, 360 + a  # long way round, CCW, flat on top
    return [(r * math.cos(math.radians(start + (end - start) * i / n)),
             r * math.sin(math.radians(start + (end - start) * i / n))) for i in range(n + 1)]


def straight_spline(n_teeth, d_minor, d_major, b, gap_pts=3):
    """Straight-sided spline shaft (DIN ISO 14), teeth of width b, CCW, non-convex."""
    ri, ro, hb = d_minor / 2, d_major / 2, b / 2
    ui, uo = math.sqrt(ri ** 2 - hb ** 2), math.sqrt(ro ** 2 - hb ** 2)
    half_i = math.atan2(hb, ui)
    step = 2 * math.pi / n_teeth
    out = []
    for k in range(n_teeth):
        t = k * step
        c, s = math.cos(t), math.sin(t)
        rot = lambda u, v: (u * c - v * s, u * s + v * c)
        out += [rot(ui, -hb), rot(uo, -hb), rot(ro, 0.0), rot(uo, hb), rot(ui, hb)]
        a0, a1 = t + half_i, t + step - half_i
        for j in range(1, gap_pts + 1):
            a = a0 + (a1 - a0) * j / (gap_pts + 1)
            out.append((ri * math.cos(a), ri * math.sin(a)))
    return out


def hexalobular(a_pt, b_pt, n=60):
    """Approximate Torx recess profile: 6 lobes, point-to-point a_pt, inner b_pt."""
    ro, ri = a_pt / 2, b_pt / 2
    out = []
    for i in range(n):
        t = 2 * math.pi * i / n
        w = (1 + math.cos(6 * t)) / 2          # 1 at lobe tip, 0 between lobes
        r = ri + (ro - ri) * w ** 0.7
        out.append((r * math.cos(t), r * math.sin(t)))
    return out


def star(n, r_out, r_in):
    out = []
    for i in range(2 * n):
        r = r_out if i % 2 == 0 else r_in
        t = math.pi / 2 + math.pi * i / n
        out.append((r * math.cos(t), r * math.sin(t)))
    return out


def shift(points, dx, dy):
    return [(x + dx, y + dy) for x, y in points]


# ----------------------------------------------------------------- TOML writing
def fmt(v):
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(r3(v)) if isinstance(v, float) else str(v)
    if isinstance(v, str):
        return '"' + v + '"'
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(fmt(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{ " + ", ".join(f"{k} = {fmt(x)}" for k, x in v.items()) + " }"
    raise TypeError(v)


def write(obj):
    lines = [f"# {obj['note']}"]
    for k in ("name", "category", "symmetry"):
        lines.append(f"{k} = {fmt(obj[k])}")
    lines.append("[plug]")
    for k in ("profile", "length_mm", "rgba"):
        lines.append(f"{k} = {fmt(obj['plug'][k])}")
    lines.append("[socket]")
    for k in ("clearance_mm", "depth_mm", "chamfer_mm", "outer_mm", "rgba"):
        lines.append(f"{k} = {fmt(obj['socket'][k])}")
    (OUT / f"{obj['name']}.toml").write_text("\n".join(lines) + "\n")


def poly(points, **kw):
    p = pts(points)
    assert ccw_area(p) > 0, "polygon must be CCW"
    d = {"kind": "polygon", "points_mm": p}
    d.update(kw)
    return d


def obj(name, category, symmetry, note, profile, length, plug_rgba,
        clearance, depth, chamfer, outer, sock_rgba):
    assert outer[2] > depth
    return {"name": name, "category": category, "symmetry": symmetry, "note": note,
            "plug": {"profile": profile, "length_mm": length, "rgba": plug_rgba},
            "socket": {"clearance_mm": clearance, "depth_mm": depth, "chamfer_mm": chamfer,
                       "outer_mm": outer, "rgba": sock_rgba}}


# ----------------------------------------------------------------- the parts
PARTS = [
    # ---- power connectors
    obj("xt60-power", "connector-power", 1,
        "Amass XT60 male housing (15.5 x 8.1 mm, one end bevelled) into XT60 female; yellow on yellow",
        poly(chamfered_rect(15.5, 8.1, c_br=2.6, c_tr=2.6)), 22.0, [0.95, 0.80, 0.10, 1.0],
        0.2, 10.0, 0.5, [30, 22, 16], [0.90, 0.75, 0.15, 1.0]),
    obj("iec-c13-power", "connector-power", 1,
        "IEC 60320 C13 cord connector (24 x 15.5 mm, two 45-deg corners) into C14 inlet; black on dark grey",
        poly(chamfered_rect(24.0, 15.5, c_bl=4.0, c_br=4.0)), 40.0, [0.06, 0.06, 0.07, 1.0],
        0.3, 14.0, 1.0, [48, 36, 22], [0.16, 0.16, 0.18, 1.0]),
    obj("dc-barrel-5521", "connector-power", 0,
        "5.5/2.1 mm DC barrel plug sleeve (OD 5.5, 9.5 long) plus moulded grip, into panel DC jack",
        {"kind": "circle", "d_mm": 5.5}, 20.0, [0.75, 0.75, 0.78, 1.0],
        0.1, 9.5, 0.3, [14, 14, 14], [0.10, 0.10, 0.10, 1.0]),
    # ---- automotive / industrial
    obj("deutsch-dt06-2s", "connector-automotive", 1,
        "Deutsch DT06-2S plug body (about 18 x 9.8 mm, rounded) with latch ramp, into DT04-2P receptacle",
        {"kind": "union", "parts": [
            {"kind": "rect", "w_mm": 18.0, "h_mm": 9.8, "corner_mm": 2.5},
            {"kind": "rect", "w_mm": 5.0, "h_mm": 2.0, "center_mm": [0.0, 5.7]}]},
        30.0, [0.25, 0.25, 0.27, 1.0],
        0.3, 14.0, 0.8, [34, 26, 20], [0.55, 0.55, 0.57, 1.0]),
    obj("obd2-j1962", "connector-automotive", 1,
        "SAE J1962 OBD-II scan-tool plug, D-shaped trapezoid (38 / 31 x 15 mm) into vehicle DLC",
        poly(trapezoid(31.0, 38.0, 15.0, bevel=1.2)), 35.0, [0.08, 0.08, 0.08, 1.0],
        0.5, 12.0, 1.0, [56, 32, 18], [0.12, 0.12, 0.14, 1.0]),
    obj("m12-a-coded-sensor", "connector-industrial", 1,
        "M12 A-coded sensor connector insert (d 10.4) with coding key 2.0 x 1.4, into male sleeve",
        {"kind": "union", "parts": [
            {"kind": "circle", "d_mm": 10.4},
            {"kind": "rect", "w_mm": 2.0, "h_mm": 1.4, "center_mm": [0.0, 5.6]}]},
        45.0, [0.12, 0.12, 0.13, 1.0],
        0.15, 9.0, 0.4, [24, 24, 16], [0.70, 0.70, 0.72, 1.0]),
    # ---- computer connectors
    obj("de9-dsub", "connector-computer", 1,
        "DE-9 D-sub plug shell (16.3 top, 10-deg sides, 7.9 high) into DE-9 receptacle",
        poly(trapezoid(16.3 - 2 * 7.9 * math.tan(math.radians(10)), 16.3, 7.9, bevel=0.8)),
        18.0, [0.72, 0.72, 0.70, 1.0],
        0.1, 6.0, 0.3, [34, 16, 12], [0.60, 0.60, 0.58, 1.0]),
    obj("rj11-phone", "connector-computer", 1,
        "RJ11 6P4C modular plug, clear polycarbonate (9.65 x 6.6 mm) with latch root, into jack",
        {"kind": "union", "parts": [
            {"kind": "rect", "w_mm": 9.65, "h_mm": 6.6, "corner_mm": 0.4},
            {"kind": "rect", "w_mm": 3.2, "h_mm": 1.6, "center_mm": [0.0, 4.0]}]},
        22.0, [0.85, 0.90, 0.95, 0.45],
        0.15, 13.0, 0.5, [20, 18, 18], [0.92, 0.92, 0.88, 1.0]),
    # ---- shafts and hubs
    obj("keyed-shaft-12", "shaft-hub", 1,
        "12 mm shaft with DIN 6885 A 4x4 feather key (t1 2.5, key top 1.5 proud) into keyed hub",
        {"kind": "union", "parts": [
            {"kind": "circle", "d_mm": 12.0},
            {"kind": "rect", "w_mm": 4.0, "h_mm": 4.0, "center_mm": [0.0, 5.5]}]},
        60.0, [0.62, 0.63, 0.65, 1.0],
        0.05, 20.0, 0.5, [36, 36, 26], [0.55, 0.56, 0.58, 1.0]),
    obj("spline-shaft-6x23x26", "shaft-hub", 6,
        "DIN ISO 14 light-series spline shaft 6 x 23 x 26, tooth width 6, into splined hub",
        poly(straight_spline(6, 23.0, 26.0, 6.0)), 70.0, [0.50, 0.52, 0.55, 1.0],
        0.1, 20.0, 0.8, [50, 50, 28], [0.30, 0.32, 0.36, 1.0]),
    obj("d-cut-shaft-5", "shaft-hub", 1,
        "NEMA 17 stepper shaft, 5 mm with D-flat (4.5 across), into GT2 pulley bore",
        poly(d_cut(5.0, 4.5)), 24.0, [0.80, 0.80, 0.82, 1.0],
        0.08, 16.0, 0.3, [16, 16, 20], [0.20, 0.20, 0.22, 1.0]),
    obj("hex-shaft-half-inch", "shaft-hub", 6,
        "1/2 in (12.7 AF) hex shaft, as in robot gearboxes, through a stack of hex-bore gears",
        poly(hexagon(12.7)), 80.0, [0.78, 0.78, 0.80, 1.0],
        0.08, 35.0, 0.6, [36, 36, 42], [0.15, 0.35, 0.65, 1.0]),
    # ---- tool bits, drives and fasteners
    obj("allen-key-5-m6", "tool-fastener", 6,
        "5 mm hex key into an ISO 4762 M6 socket head cap screw (key engagement 3.0 mm)",
        poly(hexagon(5.0)), 30.0, [0.10, 0.10, 0.12, 1.0],
        0.05, 3.0, 0.3, [10, 10, 6], [0.20, 0.20, 0.22, 1.0]),
    obj("torx-t30-screw", "tool-fastener", 6,
        "Torx T30 bit (A 5.53, B 3.96 mm) into a T30 screw recess, 3 mm deep",
        poly(hexalobular(5.53, 3.96)), 25.0, [0.55, 0.55, 0.55, 1.0],
        0.08, 3.0, 0.0, [10, 10, 6], [0.75, 0.65, 0.30, 1.0]),
    obj("square-drive-3-8", "tool-fastener", 4,
        "3/8 in square drive anvil (9.53 mm, corner round 0.6) into a socket wrench drive hole",
        {"kind": "rect", "w_mm": 9.53, "h_mm": 9.53, "corner_mm": 0.6}, 25.0, [0.70, 0.70, 0.72, 1.0],
        0.1, 9.5, 0.5, [20, 20, 28], [0.85, 0.85, 0.88, 1.0]),
    obj("dowel-pin-3", "peg-pin", 0,
        "ISO 8734 dowel pin 3 m6 x 16 into a 3 H7 reamed fixture hole",
        {"kind": "circle", "d_mm": 3.0}, 16.0, [0.82, 0.82, 0.84, 1.0],
        0.05, 6.0, 0.2, [12, 12, 10], [0.35, 0.36, 0.40, 1.0]),
    obj("pvc-pipe-50", "peg-pin", 0,
        "PVC-U pipe d50 (DIN 8062) into a solvent-weld socket fitting, socket depth 31 mm",
        {"kind": "circle", "d_mm": 50.0}, 90.0, [0.55, 0.57, 0.60, 1.0],
        0.3, 31.0, 2.0, [64, 64, 38], [0.58, 0.60, 0.62, 1.0]),
    # ---- lab ware
    obj("falcon-tube-50ml", "labware", 0,
        "50 mL conical centrifuge tube, OD 29.1 mm, translucent PP, into a tube-rack hole",
        {"kind": "circle", "d_mm": 29.1}, 115.0, [0.90, 0.92, 0.95, 0.5],
        1.0, 30.0, 1.5, [50, 50, 36], [0.95, 0.95, 0.95, 1.0]),
    obj("cuvette-10mm", "labware", 4,
        "Standard 10 mm path cuvette, 12.5 x 12.5 mm (square, 4-fold; optically only 2-fold), "
        "into a spectrophotometer holder",
        {"kind": "rect", "w_mm": 12.5, "h_mm": 12.5, "corner_mm": 0.5}, 45.0, [0.85, 0.95, 1.00, 0.3],
        0.25, 20.0, 0.5, [30, 30, 26], [0.12, 0.12, 0.12, 1.0]),
    # ---- toys
    obj("lego-technic-axle", "toy", 4,
        "LEGO Technic cross axle (4.8 across, arms 1.8) into a cross hole, one beam deep",
        {"kind": "union", "parts": [
            {"kind": "rect", "w_mm": 4.8, "h_mm": 1.8},
            {"kind": "rect", "w_mm": 4.8, "h_mm": 1.8, "angle_deg": 90}]},
        32.0, [0.10, 0.10, 0.10, 1.0],
        0.1, 8.0, 0.2, [16, 16, 12], [0.62, 0.64, 0.66, 1.0]),
    obj("shape-sorter-star", "toy", 5,
        "Wooden shape-sorter star, 40 mm tip circle, through a sorter lid/board",
        poly(star(5, 20.0, 8.0)), 25.0, [0.90, 0.15, 0.15, 1.0],
        1.5, 15.0, 2.0, [70, 70, 20], [0.95, 0.85, 0.25, 1.0]),
    # ---- irregular brackets, plug axis deliberately off the shape's centre
    obj("l-bracket-40x30", "bracket", 1,
        "40 x 30 x 5 aluminium angle bracket held at its notch (axis 5 mm off both inner faces) "
        "into an L pocket of a fixture",
        poly(shift([(0, 0), (40, 0), (40, 5), (5, 5), (5, 30), (0, 30)], -10.0, -10.0)),
        50.0, [0.80, 0.82, 0.85, 1.0],
        0.3, 10.0, 0.5, [70, 60, 16], [0.25, 0.45, 0.30, 1.0]),
    obj("copper-busbar-30x10", "bracket", 1,
        "30 x 10 mm copper busbar gripped 4 mm from one end, into a busbar terminal slot",
        {"kind": "rect", "w_mm": 30.0, "h_mm": 10.0, "corner_mm": 1.0, "center_mm": [11.0, 0.0]},
        60.0, [0.85, 0.50, 0.25, 1.0],
        0.2, 12.0, 0.5, [70, 30, 18], [0.45, 0.40, 0.35, 1.0]),
    obj("u-clevis-bracket", "bracket", 1,
        "Steel U clevis bracket (30 wide, 25 tall, 5 wall) held between its arms, into a U pocket",
        poly(shift([(-15, 0), (15, 0), (15, 25), (10, 25), (10, 5), (-10, 5), (-10, 25),
                    (-15, 25)], 0.0, -15.0)),
        40.0, [0.30, 0.30, 0.32, 1.0],
        0.4, 8.0, 0.5, [50, 45, 14], [0.40, 0.40, 0.42, 1.0]),
]


def main():
    OUT.mkdir(parents=True, exist_ok=True)
    names = [p["name"] for p in PARTS]
    assert len(names) == len(set(names)) == 24, len(names)
    for p in PARTS:
        write(p)
    print("\n".join(names))


if __name__ == "__main__":
    main()
