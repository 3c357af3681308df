"""Object files: the library, validation errors naming the field, user files by path."""
from pathlib import Path

import numpy as np
import pytest
from shapely.geometry import MultiPoint
from shapely.ops import unary_union

from sim.geometry import hole_polygon, plug_pieces, profile_polygon, socket_geometry
from sim.objects import ObjectFileError, library, parse_object, resolve_object

EXAMPLE = Path(__file__).resolve().parents[1] / "tests" / "data" / "hex-12.toml"
BASE = EXAMPLE.read_text()


def test_library_counts_and_names():
    objs = library()
    train = [o for o in objs if o.split == "train"]
    held = [o for o in objs if o.split == "heldout"]
    assert len(train) == 20 and len(held) == 15
    cats = {}
    for o in train:
        cats[o.category] = cats.get(o.category, 0) + 1
    assert cats == {"usb-rect": 8, "power-plug": 4, "round": 6, "micro-usb": 1, "charger": 1}
    names = {o.name for o in held}
    for n in ["key", "hdmi", "type-c", "ethernet", "doughnut", "trapezoid", "rectangle", "stick",
              "round-1", "round-2"]:
        assert n in names
    assert len({o.name for o in objs}) == 35
    eth = resolve_object("ethernet")
    assert eth.plug.rgba[3] < 1.0, "ethernet is translucent"
    assert len(profile_polygon(eth.plug.profile).exterior.coords) > 5, "ethernet has a latch tab"


def test_user_file_by_path():
    o = resolve_object(str(EXAMPLE))
    assert o.name == "hex-12" and o.split == "user" and o.symmetry == 6


@pytest.mark.parametrize("edit, field", [
    (lambda t: t.replace("depth_mm = 12\n", ""), "depth_mm"),
    (lambda t: t.replace('kind = "polygon"', 'kind = "blob"'), "kind"),
    (lambda t: t.replace("length_mm = 30", "length_mm = \"long\""), "length_mm"),
    (lambda t: t.replace("clearance_mm = 0.5", "clearance_mm = -1"), "clearance_mm"),
    (lambda t: t.replace("clearance_mm = 0.5", "clearance_mm = 0"), "clearance_mm"),
    (lambda t: t.replace("symmetry = 6", "symmetry = 4"), "symmetry"),
    (lambda t: t.replace('name = "hex-12"', 'name = "Hex 12!"'), "name"),
    (lambda t: t.replace("outer_mm = [40, 40, 20]", "outer_mm = [14, 40, 20]"), "outer_mm"),
    (lambda t: t.replace("[[6,0],[3,5.196]", "[[6,0],[-3,-5.196],[3,5.196]"), "points_mm"),
    (lambda t: t.replace("length_mm = 30", "length_mm = 18"),                   # 12 deep + 4 + a 3 mm grip: 19
     "'length_mm' = 18.0 is too short: it must be at least depth_mm + 7 = 19"),   # the fix first (an author's ask)
    (lambda t: t.replace(t[t.index("profile = {"):t.index("\n", t.index("profile = {"))],
                         'profile = { kind = "union", parts = [{ kind = "rect", w_mm = 12, h_mm = 2, center_mm = [0, 5] }, '
                         '{ kind = "rect", w_mm = 12, h_mm = 2, center_mm = [0, -5] }, '
                         '{ kind = "rect", w_mm = 2, h_mm = 12, center_mm = [5, 0] }, '
                         '{ kind = "rect", w_mm = 2, h_mm = 12, center_mm = [-5, 0] }] }').replace("symmetry = 6", "symmetry = 4"),
     "no holes (1 found): a plug with a hole through it would need a post"),     # a square frame
    (lambda t: t.replace("outer_mm = [40, 40, 20]", "outer_mm = [20, 40, 20]").replace("chamfer_mm = 1.0", "chamfer_mm = 3"),
     "chamfer_mm"),                                               # the lead-in would cut through a 3.5 mm wall
    (lambda t: t + "\nbogus = 1\n", "bogus"),
    (lambda t: t.replace("rgba = [0.85, 0.2, 0.2, 1.0]", "rgba = [0.85, 0.2]"), "rgba"),
    (lambda t: "name = [", "TOML"),
])
def test_bad_files_name_the_field(edit, field):
    with pytest.raises(ObjectFileError) as e:
        parse_object(edit(BASE), path="x.toml")
    assert field in str(e.value)


@pytest.mark.parametrize("declared, profile, found", [
    (3, None, 6),                                                          # the hexagon of BASE
    (2, None, 6),
    (1, '{ kind = "rect", w_mm = 3, h_mm = 24 }', 2),                     # a stick, declared asymmetric
    (4, '{ kind = "circle", d_mm = 5 }', 0),                              # a round plug, declared square
    (2, '{ kind = "rect", w_mm = 10, h_mm = 10, angle_deg = 30 }', 4),
])
def test_a_symmetry_lower_than_the_profiles_own_is_raised_to_it_with_a_note(declared, profile, found):
    """A declared order the profile does not have is refused (above); a lower one the
    profile does have is legal but counts a plug seated at one of the other turns as a
    failure, so the loader uses the profile's own order and says so."""
    t = BASE.replace("symmetry = 6", f"symmetry = {declared}")
    if profile is not None:
        t = t.replace(t[t.index("profile = "):t.index("\n", t.index("profile = "))], f"profile = {profile}")
    o = parse_object(t, path="x.toml")
    assert o.symmetry == found
    assert len(o.notes) == 1 and f"'symmetry' = {declared}" in o.notes[0] and f"symmetry = {found}" in o.notes[0]


def test_declared_symmetries_that_are_the_profiles_own_get_no_note():
    assert parse_object(BASE).notes == ()
    assert parse_object(ELL_NOTCH).notes == () and parse_object(ELL_NOTCH).symmetry == 1
    assert all(o.notes == () for o in library())


SHORT_PIN = """name = "short-pin"
category = "round"
symmetry = 0
[plug]
profile = { kind = "circle", d_mm = 3 }
length_mm = 15
rgba = [0.8, 0.3, 0.1, 1.0]
[socket]
clearance_mm = 0.1
depth_mm = 6
chamfer_mm = 0.5
outer_mm = [30, 30, 14]
rgba = [0.2, 0.2, 0.25, 1.0]
"""


def test_a_plug_too_short_for_the_usual_grip_is_held_by_less_and_inserts():
    """A 15 mm pin in a 6 mm hole cannot protrude 6 + 4 mm below a 10 mm grip (refused
    before); the fingers hold 5 mm of it instead, the TCP stays on its tip, and the guided
    insertion seats it."""
    from sim.guided import check_object
    from sim.objects import GRIP_MM, grip_mm

    o = parse_object(SHORT_PIN, path="pin.toml")
    assert grip_mm(o) == 5.0 and grip_mm(parse_object(BASE)) == GRIP_MM
    out = check_object(o, 7)
    assert out["inserted"] and out["depth_mm"] > 5.9, out


def test_walls_and_chamfers_at_their_limits():
    """A block of exactly the hole + 2 x 2 mm of wall loads (a stadium, whose grown round
    ends overshoot by µm); a chamfer above the old fixed 5 mm loads where the walls take it."""
    stadium = BASE.replace(BASE[BASE.index("profile = "):BASE.index("\n", BASE.index("profile = "))],
                           'profile = { kind = "rect", w_mm = 16, h_mm = 8, corner_mm = 4 }').replace(
        "symmetry = 6", "symmetry = 2").replace("outer_mm = [40, 40, 20]", "outer_mm = [21, 13, 20]")
    assert parse_object(stadium).socket.outer_mm[:2] == (21.0, 13.0)
    wide = BASE.replace("chamfer_mm = 1.0", "chamfer_mm = 8").replace("outer_mm = [40, 40, 20]", "outer_mm = [60, 60, 20]")
    assert parse_object(wide).socket.chamfer_mm == 8.0


def test_missing_and_unknown():
    with pytest.raises(ObjectFileError, match="not found"):
        resolve_object("/nonexistent/obj.toml")
    with pytest.raises(ObjectFileError, match="unknown object"):
        resolve_object("no-such-object")


def test_union_and_offsets():
    t = BASE.replace(
        'profile = { kind = "polygon", points_mm = [[6,0],[3,5.196],[-3,5.196],[-6,0],[-3,-5.196],[3,-5.196]] }',
        'profile = { kind = "union", parts = [{ kind = "rect", w_mm = 16, h_mm = 5 }, '
        '{ kind = "rect", w_mm = 5, h_mm = 16, angle_deg = 0, center_mm = [0, 0] }] }').replace(
        "symmetry = 6", "symmetry = 4")
    o = parse_object(t)
    assert abs(profile_polygon(o.plug.profile).area - (16 * 5 * 2 - 25)) < 1e-6


@pytest.mark.parametrize("name", ["key", "automate-00417", "power-round", "ethernet", "rectangle", "round-1"])
def test_decomposition_is_exact(name):
    """Plug pieces are convex and tile the profile; socket walls never enter the hole."""
    o = resolve_object(name)
    prof = profile_polygon(o.plug.profile)
    hulls = [MultiPoint((v[:, :2] * 1000).tolist()).convex_hull for v in plug_pieces(o)]
    union = unary_union(hulls)
    assert abs(union.area - prof.area) < 1e-3 * prof.area
    hole = hole_polygon(o)
    g = socket_geometry(o)
    for v in g.walls + g.fill:
        h = MultiPoint((v[:, :2] * 1000).tolist()).convex_hull
        assert h.intersection(hole.buffer(-0.01)).area < 1e-2
    # the walls and fill cover the block minus the hole (no cracks in the top face)
    cover = unary_union([MultiPoint((v[:, :2] * 1000).tolist()).convex_hull for v in g.walls + g.fill])
    ox, oy, _ = o.socket.outer_mm
    assert abs(cover.union(hole).area - ox * oy) < 0.01 * ox * oy


# ------------------------------------------------------ origin outside the material
ELL_NOTCH = """name = "ell-notch"
category = "example"
symmetry = 1
[plug]
# An L held at its inner corner: the origin (plug axis) lies in the notch, outside the material.
profile = { kind = "polygon", points_mm = [[-4.5,-4.5],[7.5,-4.5],[7.5,-1.5],[-1.5,-1.5],[-1.5,7.5],[-4.5,7.5]] }
length_mm = 30
rgba = [0.9, 0.55, 0.1, 1.0]
[socket]
clearance_mm = 0.5
depth_mm = 12
chamfer_mm = 1.0
outer_mm = [40, 40, 20]
rgba = [0.25, 0.25, 0.3, 1.0]
"""


def test_origin_outside_the_material_loads_and_inserts():
    """SPEC §3: the plug axis need not lie in the material. Refused before ("the plug axis
    (0, 0) must lie inside the profile"); now it loads, its socket walls stay out of the
    hole, and the guided insertion seats it (success judged at the plug's material)."""
    from shapely.geometry import Point

    from sim.geometry import plug_anchor_mm
    from sim.guided import guided_insertion
    from sim.scene import WorkcellConfig
    from sim.workcell import Workcell

    o = parse_object(ELL_NOTCH, path="ell.toml")
    prof = profile_polygon(o.plug.profile)
    assert not prof.contains(Point(0, 0))
    ax, ay = plug_anchor_mm(o)
    assert prof.buffer(-1.0).contains(Point(ax, ay)), "the anchor is well inside the material"
    g = socket_geometry(o)
    hole = hole_polygon(o)
    for v in g.walls + g.fill:
        assert MultiPoint((v[:, :2] * 1000).tolist()).convex_hull.intersection(hole.buffer(-0.01)).area < 1e-2
    wc = Workcell(o, WorkcellConfig(), seed=7)
    try:
        rng = np.random.default_rng(7)
        wc.randomize(rng)
        res = guided_insertion(wc, rng)
        assert res.inserted and res.depth_mm > 0.8 * o.socket.depth_mm
        assert res.axis_error_mm < 1.0
        # Lifted out above the socket, the same plug is not inserted.
        wc.teleport(wc.goal_true() + np.array([0.0, 0.0, 0.03, 0.0]))
        assert not wc.success()
    finally:
        wc.close()


# -------------------------------------------- hostile input (issue 17 items 1, 6, 9)
def _star_toml(n: int, r_in=5.0, r_out=6.0) -> str:
    import math
    pts = ",".join(f"[{round((r_in if i % 2 else r_out) * math.cos(2 * math.pi * i / n), 3)},"
                   f"{round((r_in if i % 2 else r_out) * math.sin(2 * math.pi * i / n), 3)}]" for i in range(n))
    return BASE.replace(
        'profile = { kind = "polygon", points_mm = [[6,0],[3,5.196],[-3,5.196],[-6,0],[-3,-5.196],[3,-5.196]] }',
        f'profile = {{ kind = "polygon", points_mm = [{pts}] }}').replace("symmetry = 6", "symmetry = 1")


def test_star_500_is_refused_quickly_with_the_limit_named():
    """A 500-vertex star (1 mm spikes, nothing to simplify) used to be accepted and then
    spend minutes building socket walls; now it is refused at load, naming the limit."""
    import time

    assert "symmetry = 1" in _star_toml(500)
    t0 = time.monotonic()
    with pytest.raises(ObjectFileError, match=r"outline has 500 vertices.*at most 400"):
        parse_object(_star_toml(500), path="star.toml")
    assert time.monotonic() - t0 < 2.0


def test_outline_at_the_vertex_limit_builds_in_seconds():
    """400 vertices, sharp spikes: loading, geometry and the compiled MuJoCo model stay in
    seconds (the old pairwise convex merging took > 7 s at 160 vertices and minutes at 500)."""
    import time

    import mujoco

    from sim.scene import WorkcellConfig, build_mjcf

    t0 = time.monotonic()
    o = parse_object(_star_toml(400), path="star400.toml")
    mujoco.MjModel.from_xml_string(build_mjcf(o, WorkcellConfig()))
    assert time.monotonic() - t0 < 8.0


def test_fine_sampled_outline_is_simplified_not_refused():
    """A CAD-style circle of 1500 points loads: simplified at 0.01 mm to far fewer vertices,
    area unchanged."""
    import math

    from sim.geometry import MAX_OUTLINE_VERTICES

    pts = ",".join(f"[{8 * math.cos(2 * math.pi * i / 1500):.5f},{8 * math.sin(2 * math.pi * i / 1500):.5f}]"
                   for i in range(1500))
    t = BASE.replace(
        'profile = { kind = "polygon", points_mm = [[6,0],[3,5.196],[-3,5.196],[-6,0],[-3,-5.196],[3,-5.196]] }',
        f'profile = {{ kind = "polygon", points_mm = [{pts}] }}').replace("symmetry = 6", "symmetry = 0")
    o = parse_object(t)
    g = profile_polygon(o.plug.profile)
    assert len(g.exterior.coords) - 1 < MAX_OUTLINE_VERTICES
    assert abs(g.area - math.pi * 64) < 0.01 * math.pi * 64


def test_too_many_points_and_parts_are_refused():
    pts = ",".join(f"[{i * 0.001},{(i % 2) * 0.001}]" for i in range(2500))
    t = BASE.replace('points_mm = [[6,0],[3,5.196],[-3,5.196],[-6,0],[-3,-5.196],[3,-5.196]]',
                     f'points_mm = [{pts}]')
    with pytest.raises(ObjectFileError, match=r"'points_mm' has 2500 points; at most 2000"):
        parse_object(t)
    parts = ", ".join('{ kind = "circle", d_mm = 4 }' for _ in range(17))
    t = BASE.replace('profile = { kind = "polygon", points_mm = [[6,0],[3,5.196],[-3,5.196],[-6,0],[-3,-5.196],[3,-5.196]] }',
                     f'profile = {{ kind = "union", parts = [{parts}] }}')
    with pytest.raises(ObjectFileError, match=r"'parts' has 17 profiles"):
        parse_object(t)


@pytest.mark.parametrize("name", ["evil\n", "evil\n\n", "ok-name\nx"])
def test_name_with_newline_is_refused(name):
    """`^...$` let "evil\\n" through ($ matches before a final newline)."""
    import json
    t = BASE.replace('name = "hex-12"', f"name = {json.dumps(name)}")
    with pytest.raises(ObjectFileError, match="field 'name'"):
        parse_object(t)


def test_deeply_nested_toml_is_a_clear_error():
    """tomllib recurses on nested arrays: a RecursionError traceback before."""
    t = BASE.replace("length_mm = 30", "length_mm = " + "[" * 5000 + "]" * 5000)
    with pytest.raises(ObjectFileError, match="nested too deeply"):
        parse_object(t)


@pytest.mark.parametrize("profile", [
    '{ kind = "polygon", points_mm = [[0,0],[0.002,0],[0.002,0.002],[0,0.002]] }',
    '{ kind = "polygon", points_mm = [[-5,-0.1],[5,-0.1],[5,0.1],[-5,0.1]] }',     # a 0.2 mm blade
    '{ kind = "union", parts = [{ kind = "polygon", points_mm = [[-5,-0.2],[5,-0.2],[5,0.2],[-5,0.2]] }, '
    '{ kind = "polygon", points_mm = [[-0.2,-5],[0.2,-5],[0.2,5],[-0.2,5]] }] }',
])
def test_polygon_plugs_below_the_feature_minimum_are_refused(profile):
    """rect/circle need sides > 0.5 mm; a 0.002 mm polygon plug was accepted."""
    t = BASE.replace('profile = { kind = "polygon", points_mm = [[6,0],[3,5.196],[-3,5.196],[-6,0],[-3,-5.196],[3,-5.196]] }',
                     f"profile = {profile}").replace("symmetry = 6", "symmetry = 1")
    with pytest.raises(ObjectFileError, match=r"too thin.*narrower than 0.5 mm.*must exceed 0.5 mm"):
        parse_object(t)


def test_notches_closed_by_the_clearance_still_build():
    """A gear whose 1.6 mm notches close under 0.81 mm of clearance: the grown hole keeps
    sub-micron slits, and the convex wall builder raised a GEOS TopologyException."""
    import math

    from shapely import affinity
    from shapely.geometry import Point, box

    g = Point(0, 0).buffer(13.18, quad_segs=24)
    for k in range(5):
        a = 72.0 * k
        n = affinity.rotate(box(11.58, -0.8, 14.0, 0.8), a, origin=(0, 0))
        g = g.difference(n)
    pts = ", ".join(f"[{x:.3f}, {y:.3f}]" for x, y in list(g.exterior.coords)[:-1])
    t = BASE.replace(
        'profile = { kind = "polygon", points_mm = [[6,0],[3,5.196],[-3,5.196],[-6,0],[-3,-5.196],[3,-5.196]] }',
        f'profile = {{ kind = "polygon", points_mm = [{pts}] }}').replace(
        "symmetry = 6", "symmetry = 1").replace("clearance_mm = 0.5", "clearance_mm = 0.81").replace(
        "outer_mm = [40, 40, 20]", "outer_mm = [60, 58, 20]")
    o = parse_object(t)
    sg = socket_geometry(o)
    hole = hole_polygon(o)
    assert hole.is_valid and abs(hole.area - math.pi * (13.18 + 0.81) ** 2) < 0.02 * hole.area
    for v in sg.walls + sg.fill:
        assert MultiPoint((v[:, :2] * 1000).tolist()).convex_hull.intersection(hole.buffer(-0.01)).area < 1e-2
