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
    (lambda t: t.replace("symmetry = 6", "symmetry = 4"), "symmetry"),
    (lambda t: t.replace('name = "hex-12"', 'name = "Hex 12!"'), "name"),
    (lambda t: t.replace("outer_mm = [40, 40, 20]", "outer_mm = [14, 40, 20]"), "outer_mm"),
    (lambda t: t.replace("[[6,0],[3,5.196]", "[[6,0],[-3,-5.196],[3,5.196]"), "points_mm"),
    (lambda t: t.replace("length_mm = 30", "length_mm = 20"), "length_mm"),
    (lambda t: t + "\nbogus = 1\n", "bogus"),
    (lambda t: t.replace("rgba = [0.85, 0.2, 0.2, 1.0]", "rgba = [0.85, 0.2]"), "rgba"),
    (lambda t: "name = [", "TOML"),
])
def test_bad_files_name_the_field(edit, field):
    with pytest.raises(ObjectFileError) as e:
        parse_object(edit(BASE), path="x.toml")
    assert field in str(e.value)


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
