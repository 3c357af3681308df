"""Procedural objects: every family draws files that load, with the symmetry they really
have; held-out shapes are refused; generated objects insert (real MuJoCo); one seed, one
universe."""
import json
import math
import os
import subprocess
import sys
from pathlib import Path

import pytest
from shapely import affinity
from shapely.geometry import Point, box

from sim.geometry import profile_polygon
from sim.objects import library, load_object_file, parse_object
from sim.procedural import FAMILIES, RANGES, draw_object, generate
from sim.shape_distance import aligned_iou, heldout_clash, iou, nearest_heldout, symmetry_order

ROOT = Path(__file__).resolve().parents[1]


def _valid_draws(family: str, k: int, seed: int = 3):
    out, i = [], 0
    while len(out) < k:
        d = draw_object(seed, i, 0, [family])
        if d.text is not None:
            out.append(d)
        i += 1
        assert i < 60, f"{family}: fewer than {k} valid draws in 60"
    return out


def _invariant(g, deg: float) -> bool:
    r = affinity.rotate(g, deg, origin=(0, 0))
    return iou(g, r) >= 0.995 and g.exterior.hausdorff_distance(r.exterior) <= 0.1


@pytest.mark.parametrize("family", sorted(FAMILIES))
def test_every_family_draws_loadable_files_with_the_right_symmetry(family):
    """Each draw parses back through the object loader; its symmetry n is right: the
    profile maps onto itself under 360/n deg about the plug axis and under no smaller
    angle 360/(n k) (n = 1: under no 360/k), and round ones under any angle."""
    for d in _valid_draws(family, 4):
        spec = parse_object(d.text, path=f"{d.name}.toml")
        assert spec.name == d.name and spec.category == FAMILIES[family].category
        g = profile_polygon(spec.plug.profile)
        n = spec.symmetry
        if n == 0:
            assert all(_invariant(g, a) for a in (7.0, 33.0, 90.0, 181.0)), d.name
            continue
        assert _invariant(g, 360.0 / n), f"{d.name}: not invariant at 360/{n}"
        for k in range(2, 13):
            assert not _invariant(g, 360.0 / (n * k)), f"{d.name}: also invariant at 360/{n * k}"
        # housing and parameters within the documented ranges
        s = spec.socket
        assert 0.2 <= s.clearance_mm <= 1.0
        assert 30 <= s.outer_mm[0] <= 60 and 30 <= s.outer_mm[1] <= 60 and 12 <= s.outer_mm[2] <= 30
        assert s.depth_mm + 2 <= s.outer_mm[2]


def test_families_cover_the_issue_list():
    want = {"round", "rect", "rounded-rect", "d-shape", "keyed-round", "doughnut", "cross", "tee", "ell",
            "star", "trapezoid", "regular-polygon", "ellipse", "convex", "nonconvex", "union", "offset-axis"}
    assert want <= set(FAMILIES)
    stars = {d.params["shape"]["points"] for d in _valid_draws("star", 12)}
    assert stars <= set(range(4, 9)) and len(stars) >= 3
    # some generated axes lie off the centroid, some outside the material
    outside = 0
    for fam in ("offset-axis", "ell", "doughnut"):
        for d in _valid_draws(fam, 10):
            g = profile_polygon(parse_object(d.text).plug.profile)
            outside += not g.contains(Point(0, 0))
    assert outside >= 3


def test_symmetry_order_of_the_library_matches_the_files():
    for o in library():
        assert symmetry_order(profile_polygon(o.plug.profile)) == o.symmetry, o.name


def test_aligned_iou_finds_the_alignment():
    r16 = box(-8, -4, 8, 4)
    moved = affinity.translate(affinity.rotate(box(-7.5, -4, 7.5, 4), 37.0, origin=(0, 0)), 3.0, -2.0)
    assert abs(aligned_iou(r16, moved, 2, 2).iou - 15 / 16) < 2e-3
    key = next(o for o in library() if o.name == "key")
    k = profile_polygon(key.plug.profile)
    assert aligned_iou(k, affinity.translate(affinity.rotate(k, 123.0), 4, 1), 1, 1).iou > 0.99
    assert iou(k, affinity.translate(affinity.rotate(k, 123.0), 4, 1)) < 0.5


def test_heldout_profiles_are_refused_and_distant_ones_are_not():
    for o in library():
        if o.split != "heldout":
            continue
        g = profile_polygon(o.plug.profile)
        # the object itself, turned and shifted, and 2 % bigger
        g2 = affinity.translate(affinity.rotate(affinity.scale(g, 1.02, 1.02), 71.0), 2.0, -1.0)
        clash = heldout_clash(g2, o.symmetry)
        assert clash is not None and clash[0] == o.name and clash[1] >= 0.9, o.name
    assert heldout_clash(Point(0, 0).buffer(4.5, quad_segs=12), 0) is None      # a 9 mm round
    assert heldout_clash(box(-14, -1.5, 14, 1.5), 2) is None


def test_generated_rounds_near_a_heldout_diameter_are_refused():
    """Round pegs: a diameter within ~5 % of round-1 (13), round-2 (17), stick (7) or
    doughnut (22) gives IoU >= 0.9 and is refused with the reason; every accepted one is
    farther (IoU of centred circles = (d_small / d_big)^2)."""
    held = {o.name: o.plug.profile.params["d_mm"] for o in library()
            if o.split == "heldout" and o.plug.profile.kind == "circle"}
    refused = accepted = 0
    for i in range(80):
        d = draw_object(9, i, 0, ["round"])
        dmm = d.params["shape"]["d_mm"]
        near = max((min(dmm, h) / max(dmm, h)) ** 2 for h in held.values())
        if d.text is None:
            assert "too close to held-out" in d.reason and near >= 0.89, (dmm, d.reason)
            refused += 1
        else:
            accepted += 1
            assert parse_object(d.text).plug.profile.params["d_mm"] == dmm
            assert near < 0.9, dmm
    assert refused >= 3 and accepted >= 40


def test_every_accepted_draw_is_far_from_the_heldout_set():
    for fam in FAMILIES:
        for d in _valid_draws(fam, 2, seed=21):
            g = profile_polygon(parse_object(d.text).plug.profile)
            name, v = nearest_heldout(g, parse_object(d.text).symmetry)
            assert v < 0.9 and abs(v - d.heldout_iou) < 1e-3, (d.name, name, v)


def test_deterministic_for_a_seed(tmp_path):
    a = generate(8, 77, tmp_path / "a", check=False)
    b = generate(8, 77, tmp_path / "b", check=False)
    c = generate(8, 78, tmp_path / "c", check=False)
    fa = {Path(r["file"]).name: Path(r["file"]).read_text() for r in a if r["status"] == "written"}
    fb = {Path(r["file"]).name: Path(r["file"]).read_text() for r in b if r["status"] == "written"}
    fc = {Path(r["file"]).name: Path(r["file"]).read_text() for r in c if r["status"] == "written"}
    assert len(fa) == 8 and fa == fb
    assert set(fa.values()).isdisjoint(fc.values())
    assert draw_object(77, 5, 0).text == draw_object(77, 5, 0).text
    # files on disk load; the report lists every draw
    for f in (tmp_path / "a").glob("*.toml"):
        load_object_file(f)
    rep = json.loads((tmp_path / "a" / "generate.json").read_text())
    assert rep["written"] == 8 and len(rep["rows"]) == 8 + rep["rejected"]
    # a rerun keeps what is there; other content is never overwritten
    again = generate(8, 77, tmp_path / "a", check=False)
    assert all(r["status"] in ("exists", "rejected") for r in again)
    victim = tmp_path / "a" / next(iter(fa))
    victim.write_text(victim.read_text().replace("depth_mm", "depth_mm ", 1))
    with pytest.raises(FileExistsError):
        generate(8, 77, tmp_path / "a", check=False)


def test_refused_draws_are_replaced_and_reported(tmp_path):
    """Rounds often hit a held-out diameter: n files are still written, the refusals are
    rows with their reason."""
    rows = generate(20, 9, tmp_path, families=["round"], check=False)
    assert len(list(tmp_path.glob("*.toml"))) == 20
    rej = [r for r in rows if r["status"] == "rejected"]
    assert rej and all("held-out" in r["reason"] for r in rej)
    with pytest.raises(ValueError, match="unknown famil"):
        generate(1, 0, tmp_path / "x", families=["blob"])


def test_generated_objects_pass_the_guided_insertion(tmp_path):
    """The real check (`studio sim check`: MuJoCo, the Panda, the scripted insertion) on
    three generated objects, one of them an L held at its notch or a C-ring (axis
    outside the material)."""
    rows = generate(2, 5, tmp_path, families=["star", "nonconvex"], check=True)
    outside = next(d for i in range(40) for d in [draw_object(4, i, 0, ["ell"])]
                   if d.text and d.params["shape"]["axis"] == "notch")
    spec = parse_object(outside.text)
    assert not profile_polygon(spec.plug.profile).contains(Point(0, 0))
    from sim.procedural import guided_check
    res = guided_check(spec, 0)
    assert res["inserted"] and res["depth_mm"] >= 0.8 * spec.socket.depth_mm, res
    done = [r for r in rows if r["status"] == "written"]
    assert len(done) == 2
    for r in done:
        assert r["checks"][0]["inserted"] is True
        assert r["checks"][0]["depth_mm"] >= 0.8 * load_object_file(r["file"]).socket.depth_mm


def test_failed_guided_check_is_rejected_with_the_reason(tmp_path, monkeypatch):
    """A draw whose insertion fails is not written; the next attempt replaces it."""
    import sim.procedural as proc

    calls = []

    def failing_first(spec, seed=0):
        calls.append(spec.name)
        return {"inserted": len(calls) > 1, "depth_mm": 1.0, "axis_error_mm": 3.0, "divergences": 0, "seed": seed}

    monkeypatch.setattr(proc, "guided_check", failing_first)
    rows = proc.generate(1, 12, tmp_path, check=True)
    assert rows[0]["status"] == "rejected" and "guided insertion failed" in rows[0]["reason"]
    assert rows[-1]["status"] == "written" and rows[-1]["attempt"] > rows[0]["attempt"]
    assert len(list(tmp_path.glob("*.toml"))) == 1


def test_cli_objects_generate(tmp_path):
    env = dict(os.environ, MUJOCO_GL="egl")
    p = subprocess.run([sys.executable, "-m", "studio.cli", "objects", "generate", "--n", "3", "--seed", "4",
                        "--out", str(tmp_path), "--no-check", "--json"],
                       capture_output=True, text=True, cwd=ROOT, env=env, timeout=120)
    assert p.returncode == 0, p.stderr
    out = json.loads(p.stdout.strip().splitlines()[-1])
    assert out["written"] == 3 and len(list(tmp_path.glob("*.toml"))) == 3
    p = subprocess.run([sys.executable, "-m", "studio.cli", "objects", "generate", "--n", "1", "--seed", "4",
                        "--out", str(tmp_path / "y"), "--families", "blob"],
                       capture_output=True, text=True, cwd=ROOT, env=env, timeout=120)
    assert p.returncode == 2 and "unknown" in p.stderr


def test_standard_draws_are_the_ones_every_earlier_universe_holds():
    """A golden of the standard universe's first draws (validation seed 2000): adding the
    wide ranges and the wide-only gear family must not change any earlier universe, or a
    rerun of an old recipe would refuse its own files (FileExistsError) or train on others."""
    import hashlib

    h = hashlib.sha256()
    for i in range(6):
        d = draw_object(2000, i, 0)
        h.update((d.text or d.reason).encode())
    assert h.hexdigest() == "970f577c0ae8f494dc946be7a38ab2b553223e43f321016001f003ced51256e2"
    from sim.procedural import default_families
    assert "gear" not in default_families(RANGES["standard"]) and "gear" in default_families(RANGES["wide"])


def test_wide_universe_spans_what_the_standard_one_never_draws():
    """120 wide draws (no simulation): every file loads, and together they reach pins under
    4 mm and plugs over 40 mm across, fits under 0.1 mm and over 1.5 mm, sockets under 5 mm
    and over 25 mm deep, symmetry orders above 10, and 2-3 mm walls; none beyond the ranges."""
    rg = RANGES["wide"]
    specs = [parse_object(d.text) for i in range(120) for d in [draw_object(7, i, 0, None, "wide")] if d.text]
    assert len(specs) >= 100
    span = [max(b[2] - b[0], b[3] - b[1]) for s in specs for b in [profile_polygon(s.plug.profile).bounds]]
    clear = [s.socket.clearance_mm for s in specs]
    depth = [s.socket.depth_mm for s in specs]
    assert min(span) < 4 and max(span) > 40
    assert min(clear) < 0.1 and max(clear) > 1.5 and all(rg.clearance_mm[0] <= c <= rg.clearance_mm[1] for c in clear)
    assert min(depth) < 5 and max(depth) > 25 and all(rg.depth_mm[0] <= d <= rg.depth_mm[1] for d in depth)
    assert max(s.symmetry for s in specs) > 10
    assert all(max(s.socket.outer_mm[:2]) <= rg.housing_mm[1] for s in specs)
    # the thinnest wall of each housing (mm): per axis, half the block minus the hole's reach
    walls = []
    for s in specs:
        minx, miny, maxx, maxy = profile_polygon(s.plug.profile).bounds
        reach_x, reach_y = max(-minx, maxx) + s.socket.clearance_mm, max(-miny, maxy) + s.socket.clearance_mm
        walls.append(min(s.socket.outer_mm[0] / 2 - reach_x, s.socket.outer_mm[1] / 2 - reach_y))
    assert min(walls) < 3.5 and min(walls) >= rg.min_wall_mm - 0.01


def test_wide_gear_inserts_and_bad_ranges_are_refused(tmp_path):
    """A wide-universe gear passes the real guided insertion; an unknown --ranges is an
    error naming the known ones, in the library and on the CLI, and writes nothing."""
    rows = generate(1, 3, tmp_path, families=["gear"], check=True, ranges="wide")
    done = [r for r in rows if r["status"] == "written"]
    assert len(done) == 1 and done[0]["checks"][0]["inserted"] is True
    assert load_object_file(done[0]["file"]).symmetry >= 11
    with pytest.raises(ValueError, match="unknown ranges 'huge'.*standard.*wide"):
        generate(1, 0, tmp_path / "x", ranges="huge")
    p = subprocess.run([sys.executable, "-m", "studio.cli", "objects", "generate", "--n", "1", "--seed", "4",
                        "--out", str(tmp_path / "y"), "--ranges", "huge"],
                       capture_output=True, text=True, cwd=ROOT, env=dict(os.environ, MUJOCO_GL="egl"), timeout=120)
    assert p.returncode == 2 and "--ranges" in p.stderr and "wide" in p.stderr
    assert not (tmp_path / "x").exists() and not (tmp_path / "y").exists()


def test_held_far_parts_are_held_off_their_centroid_and_only_when_named(tmp_path):
    """held-far (no simulation for the draws): the axis 8-25 mm from the profile's
    centroid, sometimes outside the material, the part 20-50 mm long; no default universe
    draws it (so no earlier universe changed). One held-far file passes the real guided
    insertion. The wide-tight universe draws fits within 0.04-0.2 mm only."""
    from sim.procedural import default_families

    assert all("held-far" not in default_families(RANGES[r]) for r in RANGES)
    specs = [parse_object(d.text) for i in range(40) for d in [draw_object(11, i, 0, ["held-far"], "wide")] if d.text]
    assert len(specs) >= 30
    off, outside = [], 0
    for s in specs:
        g = profile_polygon(s.plug.profile)
        off.append(math.hypot(g.centroid.x, g.centroid.y))
        outside += not g.contains(Point(0, 0))
        xy = list(g.exterior.coords)   # the longest span, whatever the draw's rotation
        span = max(math.dist(p, q) for p in xy for q in xy)
        assert 19.9 <= span <= 50.1 * math.sqrt(2) and s.symmetry == 1
    assert min(off) >= 7.9 and max(off) <= 25.1 and max(off) > 15
    assert 0 < outside < len(specs)
    rows = generate(1, 5, tmp_path, families=["held-far"], check=True, ranges="wide")
    done = [r for r in rows if r["status"] == "written"]
    assert len(done) == 1 and done[0]["checks"][0]["inserted"] is True
    tight = [parse_object(d.text).socket.clearance_mm for i in range(30)
             for d in [draw_object(12, i, 0, None, "wide-tight")] if d.text]
    assert len(tight) >= 20 and all(0.04 <= c <= 0.2 for c in tight) and min(tight) < 0.07


def test_the_scale_ends_draw_small_parts_in_snug_housings_and_large_plugs():
    """wide-small: parts within 20 mm across (a 24 mm housing less two 2 mm walls) in housings of at most 24 mm; wide-large: plugs
    reaching past the wide universe's 28 mm, housings within 100 mm. A universe whose housing
    is too low for its socket is refused by name when defined."""
    from dataclasses import replace

    small = [parse_object(d.text) for i in range(30) for d in [draw_object(13, i, 0, None, "wide-small")] if d.text]
    assert len(small) >= 20
    for s in small:
        g = profile_polygon(s.plug.profile)
        assert max(abs(c) for c in g.bounds) <= 10.0 and max(s.socket.outer_mm[:2]) <= 24.0
        assert s.socket.depth_mm <= s.socket.outer_mm[2] - 3.0 + 1e-6
    large = [parse_object(d.text) for i in range(30) for d in [draw_object(14, i, 0, None, "wide-large")] if d.text]
    assert len(large) >= 15
    reach = [max(abs(c) for c in profile_polygon(s.plug.profile).bounds) for s in large]
    assert max(reach) > 28.0 and max(reach) <= 36.0 and all(max(s.socket.outer_mm[:2]) <= 100.0 for s in large)
    with pytest.raises(ValueError, match="cannot hold a 3 mm deep socket"):
        replace(RANGES["wide"], name="bad", housing_height_mm=(5.0, 20.0))
