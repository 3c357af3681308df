#!/usr/bin/env python3
"""Generate the 20 object TOML files (SPEC section 3 schema)."""
import math, os

OUT = os.path.join(os.path.dirname(os.path.abspath(__file__)), "objects")
os.makedirs(OUT, exist_ok=True)


def f(x):
    s = f"{x:.3f}".rstrip("0").rstrip(".")
    return "0" if s in ("-0", "") else s


def pts(points):
    return "[" + ",".join(f"[{f(x)},{f(y)}]" for x, y in points) + "]"


def area(points):
    a = 0.0
    for i in range(len(points)):
        x1, y1 = points[i]
        x2, y2 = points[(i + 1) % len(points)]
        a += x1 * y2 - x2 * y1
    return a / 2


def poly(points, **extra):
    assert area(points) > 0, "polygon must be CCW"
    s = f'{{ kind = "polygon", points_mm = {pts(points)}'
    for k, v in extra.items():
        s += f", {k} = {v}"
    return s + " }"


def rgba(c):
    return "[" + ", ".join(f(x) for x in c) + "]"


def write(name, category, symmetry, profile, length, plug_rgba, clearance, depth,
          chamfer, outer, sock_rgba, comment):
    text = f"""# {comment}
name = "{name}"
category = "{category}"
symmetry = {symmetry}
[plug]
profile = {profile}
length_mm = {f(length)}
rgba = {rgba(plug_rgba)}
[socket]
clearance_mm = {f(clearance)}
depth_mm = {f(depth)}
chamfer_mm = {f(chamfer)}
outer_mm = [{", ".join(f(x) for x in outer)}]
rgba = {rgba(sock_rgba)}
"""
    with open(os.path.join(OUT, name + ".toml"), "w") as fh:
        fh.write(text)


def polar(r, deg):
    return (r * math.cos(math.radians(deg)), r * math.sin(math.radians(deg)))


# 1 USB-A plug shell 12.0 x 4.5 mm
write("usb-a", "connector", 2,
      '{ kind = "rect", w_mm = 12.0, h_mm = 4.5, corner_mm = 0.4 }',
      25, [0.78, 0.78, 0.8, 1.0], 0.15, 12, 0.5, [24, 16, 18], [0.1, 0.1, 0.12, 1.0],
      "USB-A plug metal shell (12.0 x 4.5 mm) into a receptacle; outer shell is 2-fold symmetric")

# 2 RJ45 with latch tab, translucent plug
write("rj45-latch", "connector", 1,
      '{ kind = "union", parts = [ { kind = "rect", w_mm = 11.7, h_mm = 8.0 }, '
      '{ kind = "rect", w_mm = 4.0, h_mm = 2.0, center_mm = [0, 4.8] } ] }',
      30, [0.9, 0.95, 1.0, 0.35], 0.2, 15, 0.5, [30, 26, 24], [0.92, 0.9, 0.85, 1.0],
      "RJ45 8P8C plug body 11.7 x 8.0 mm with latch tab on top, clear polycarbonate")

# 3 M12 circular connector, A-coded key
write("m12-a-coded", "connector", 1,
      '{ kind = "union", parts = [ { kind = "circle", d_mm = 12.0 }, '
      '{ kind = "rect", w_mm = 2.0, h_mm = 1.6, center_mm = [0, 6.5] } ] }',
      35, [0.1, 0.1, 0.1, 1.0], 0.2, 10, 0.8, [30, 30, 20], [0.15, 0.15, 0.17, 1.0],
      "M12 sensor connector insert (12 mm) with A-coding key; black plug in dark grey socket")

# 4 IEC C13 (cable-side connector into a C14 inlet)
write("iec-c13", "connector", 1,
      poly([(-12, 8), (-12, -4), (-8, -8), (8, -8), (12, -4), (12, 8)]),
      35, [0.08, 0.08, 0.08, 1.0], 0.3, 16, 1.0, [40, 32, 26], [0.85, 0.85, 0.82, 1.0],
      "IEC 60320 C13 connector face 24 x 16 mm with two chamfered corners (polarised)")

# 5 3.5 mm audio jack
write("jack-3-5mm", "connector", 0,
      '{ kind = "circle", d_mm = 3.5 }',
      24, [0.85, 0.85, 0.88, 1.0], 0.05, 14, 0.3, [10, 10, 20], [0.05, 0.05, 0.05, 1.0],
      "3.5 mm TRS audio plug into a panel jack, tight fit")

# 6 DE-15 (VGA) shell, trapezoid with rounded (cut) corners
top, bot, hh, c = 16.3 / 2, 13.4 / 2, 8.3 / 2, 0.8
de = [(-bot + c * 0.3, -hh), (bot - c * 0.3, -hh), (bot + c * 0.5, -hh + c),
      (top, hh - c), (top - c, hh), (-top + c, hh), (-top, hh - c), (-bot - c * 0.5, -hh + c)]
write("de-15-shell", "connector", 1, poly(de),
      25, [0.7, 0.72, 0.75, 1.0], 0.25, 6, 0.4, [30, 20, 14], [0.2, 0.3, 0.6, 1.0],
      "D-sub DE-15 (VGA) male shell, 16.3 x 8.3 mm trapezoid, 10 deg sides")

# 7 BNC with two bayonet lugs
write("bnc-bayonet", "connector", 2,
      '{ kind = "union", parts = [ { kind = "circle", d_mm = 9.6 }, '
      '{ kind = "rect", w_mm = 1.6, h_mm = 1.6, center_mm = [5.2, 0] }, '
      '{ kind = "rect", w_mm = 1.6, h_mm = 1.6, center_mm = [-5.2, 0] } ] }',
      30, [0.8, 0.75, 0.55, 1.0], 0.15, 8, 0.5, [24, 24, 16], [0.6, 0.6, 0.62, 1.0],
      "BNC coupling body 9.6 mm with two opposite bayonet lugs (inserted straight, slots in socket)")

# 8 D-shaft 8 mm, flat 0.5 mm deep
r, yf = 4.0, 3.5
a0 = math.degrees(math.asin(yf / r))
ds = [polar(r, 180 - a0 + (360 - 2 * (90 - a0) - 0) * 0)]
span = 360 - (180 - 2 * a0)  # arc angle covered by material (excluding flat)
n = 40
ds = [polar(r, 180 - a0 + span * i / n) for i in range(n + 1)]
write("d-shaft-8", "shaft", 1, poly(ds),
      40, [0.6, 0.62, 0.65, 1.0], 0.1, 20, 0.5, [24, 24, 30], [0.75, 0.55, 0.25, 1.0],
      "8 mm D-shaft (flat at 7.5 mm) into a hub bore, e.g. stepper-motor shaft into a pulley")

# 9 Hex key 5 mm across flats
R = 2.5 / math.cos(math.radians(30))
write("hex-key-5", "tool", 6, poly([polar(R, 60 * k) for k in range(6)]),
      30, [0.12, 0.12, 0.14, 1.0], 0.1, 8, 0.3, [14, 14, 14], [0.55, 0.55, 0.58, 1.0],
      "5 mm hex (Allen) key tip into a socket-head cap screw M6")

# 10 Triple square XZN M10, 12-point star
ts = []
for k in range(12):
    ts.append(polar(5.15, 30 * k))
    ts.append(polar(4.65, 30 * k + 15))
write("triple-square-m10", "tool", 12, poly(ts),
      30, [0.7, 0.7, 0.72, 1.0], 0.08, 10, 0.4, [20, 20, 16], [0.3, 0.3, 0.32, 1.0],
      "XZN triple-square M10 bit (12-point star, ~10.3 mm over points) into its screw head")

# 11 Serrated shaft, 20 teeth, OD 20 mm, root 18 mm
sp = []
for k in range(20):
    base = 18 * k
    for da, rr in ((-6, 9.0), (-3, 10.0), (3, 10.0), (6, 9.0)):
        sp.append(polar(rr, base + da))
write("spline-20t", "shaft", 20, poly(sp),
      45, [0.5, 0.52, 0.55, 1.0], 0.1, 25, 1.0, [36, 36, 34], [0.35, 0.4, 0.3, 1.0],
      "Serrated shaft, 20 trapezoidal teeth, 20 mm OD / 18 mm root, into a splined hub")

# 12 ISO 14 light-series spline 8 x 32 x 36
iso = []
rmin, rmaj, b = 16.0, 18.0, 6.0
xi, xo = math.sqrt(rmin ** 2 - (b / 2) ** 2), math.sqrt(rmaj ** 2 - (b / 2) ** 2)
ai = math.degrees(math.atan2(b / 2, xi))
ao = math.degrees(math.atan2(b / 2, xo))
for k in range(8):
    rot = 45 * k
    def R2(p):
        c_, s_ = math.cos(math.radians(rot)), math.sin(math.radians(rot))
        return (p[0] * c_ - p[1] * s_, p[0] * s_ + p[1] * c_)
    iso.append(R2((xi, -b / 2)))
    iso.append(R2((xo, -b / 2)))
    for t in (-ao / 2, 0, ao / 2):
        iso.append(R2(polar(rmaj, t)))
    iso.append(R2((xo, b / 2)))
    iso.append(R2((xi, b / 2)))
    for j in range(1, 4):  # root arc between teeth
        iso.append(R2(polar(rmin, ai + (45 - 2 * ai) * j / 4)))
write("iso14-spline-8x32x36", "shaft", 8, poly(iso),
      40, [0.45, 0.47, 0.5, 1.0], 0.15, 30, 1.5, [60, 60, 40], [0.25, 0.27, 0.3, 1.0],
      "ISO 14 straight-sided spline 8x32x36 (8 teeth, 6 mm wide) into a gear hub")

# 13 Square drive 1/2"
write("square-drive-12-7", "tool", 4,
      '{ kind = "rect", w_mm = 12.7, h_mm = 12.7, corner_mm = 1.2 }',
      35, [0.8, 0.8, 0.82, 1.0], 0.2, 15, 1.0, [28, 28, 22], [0.1, 0.1, 0.1, 1.0],
      "1/2 inch square drive of a ratchet into an impact socket")

# 14 Fire hydrant pentagon operating nut (1.5 in point to flat)
Rp = 38.1 / (1 + math.cos(math.radians(36)))
write("hydrant-pentagon", "mechanical", 5, poly([polar(Rp, 90 + 72 * k) for k in range(5)]),
      40, [0.75, 0.1, 0.08, 1.0], 1.5, 25, 3.0, [70, 70, 35], [0.3, 0.3, 0.3, 1.0],
      "Pentagonal hydrant operating nut (38.1 mm point-to-flat) into a hydrant wrench, loose fit")

# 15 LEGO-like 2x2 stud pattern; first version had four separate pins (refused:
# union parts must touch), so the studs are now joined by a 1.6 mm square web.
studs = ", ".join(f'{{ kind = "circle", d_mm = 4.8, center_mm = [{sx}, {sy}] }}'
                  for sx, sy in ((4, 4), (-4, 4), (-4, -4), (4, -4)))
# second version (square web) was refused too: "the profile must have no holes",
# so the studs are joined by an X-shaped web through the centre instead.
studs += ', { kind = "rect", w_mm = 11.4, h_mm = 1.6, angle_deg = 45 }'
studs += ', { kind = "rect", w_mm = 11.4, h_mm = 1.6, angle_deg = -45 }'
write("lego-2x2-studs", "household", 4, f'{{ kind = "union", parts = [ {studs} ] }}',
      20, [0.8, 0.05, 0.05, 1.0], 0.1, 3, 0, [24, 24, 10], [0.95, 0.8, 0.1, 1.0],
      "2x2 LEGO-like stud footprint: four 4.8 mm studs on 8 mm pitch, joined by an X-shaped 1.6 mm web")

# 16 Test tube 16 mm in a rack
write("test-tube-16", "lab", 0, '{ kind = "circle", d_mm = 16.0 }',
      50, [0.85, 0.92, 1.0, 0.3], 1.0, 35, 2.0, [30, 30, 40], [0.2, 0.45, 0.85, 1.0],
      "16 mm glass test tube into a rack hole, loose fit, translucent glass")

# 17 Triangle cabinet key (truncated triangle)
Rt, cut = 9 / math.sqrt(3), 0.6
tri = []
for k in range(3):
    a = 90 + 120 * k
    tip = polar(Rt, a)
    # two points cut back from each tip along the adjacent edges
    for side in (-1, 1):
        nb = polar(Rt, a + side * 120)
        L = math.dist(tip, nb)
        t = cut / L
        tri.append((tip[0] + (nb[0] - tip[0]) * t, tip[1] + (nb[1] - tip[1]) * t))
write("triangle-cabinet-key", "tool", 3, poly(tri),
      25, [0.78, 0.7, 0.35, 1.0], 0.2, 10, 0.5, [20, 20, 16], [0.5, 0.5, 0.5, 1.0],
      "Triangular cabinet/control-box key (9 mm side, blunted tips) into the lock insert")

# 18 Crescent
cr = []
xi_, yi_ = 6.5, math.sqrt(100 - 6.5 ** 2)
ao_ = math.degrees(math.atan2(yi_, xi_))
for i in range(33):
    cr.append(polar(10, ao_ + (360 - 2 * ao_) * i / 32))
ain = math.degrees(math.atan2(yi_, xi_ - 4))
for i in range(1, 24):
    a = (360 - ain) - (360 - 2 * ain) * i / 24
    p = polar(8, a)
    cr.append((p[0] + 4, p[1]))
write("crescent", "odd", 1, poly(cr, center_mm="[4, 0]"),
      30, [0.95, 0.85, 0.2, 1.0], 0.3, 12, 0.8, [40, 40, 20], [0.1, 0.15, 0.35, 1.0],
      "Crescent (20 mm outer disk minus an offset 16 mm disk), shape-sorter toy piece")

# 19 Heart (dark plug on dark socket)
hp = []
N = 64
for i in range(N):
    t = -2 * math.pi * i / N  # negative: counter-clockwise
    x = 16 * math.sin(t) ** 3
    y = 13 * math.cos(t) - 5 * math.cos(2 * t) - 2 * math.cos(3 * t) - math.cos(4 * t)
    hp.append((0.75 * x, 0.75 * y + 2.0))
write("heart", "odd", 1, poly(hp),
      30, [0.25, 0.04, 0.07, 1.0], 0.4, 10, 1.0, [44, 44, 20], [0.12, 0.1, 0.1, 1.0],
      "Heart-shaped shape-sorter piece, 24 mm wide; dark red plug in a near-black socket")

# 20 L-bracket held at its outer corner (origin on the corner of the material)
write("l-bracket-corner", "mechanical", 1,
      '{ kind = "union", parts = [ { kind = "rect", w_mm = 40, h_mm = 5, center_mm = [20, 2.5] }, '
      '{ kind = "rect", w_mm = 40, h_mm = 5, center_mm = [2.5, 20], angle_deg = 90 } ] }',
      30, [0.2, 0.6, 0.3, 1.0], 0.5, 10, 1.0, [96, 96, 20], [0.7, 0.7, 0.7, 1.0],
      "40 x 40 x 5 mm L-bracket (angle bracket) held at its outer corner, into a fixture pocket")

print(len(os.listdir(OUT)), "files")
