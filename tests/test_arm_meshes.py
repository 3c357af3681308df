"""The page's Panda meshes (`studio.arm_meshes`): the simplified GLBs hold at most the
budget's triangles per body, keep each link's size and place (bounds within 3 mm of the
DAE files' full meshes) and its colours; the on-disk cache is used, and rebuilt when
corrupt; without `fast-simplification` the page gets the full meshes. Real DAE files,
real decimation (about 1 s each way)."""
from __future__ import annotations

import io
import logging
import sys

import numpy as np
import pytest

from studio import arm_meshes as am

pytestmark = pytest.mark.skipif(am.mesh_dir() is None, reason="example-robot-data is not installed")

#: How far a simplified link's axis-aligned bounds may lie from the full mesh's (mm).
BOUNDS_TOL_MM = 3.0


def _scene(glb: bytes):
    import trimesh

    return trimesh.load(io.BytesIO(glb), file_type="glb", force="scene")


def _bounds_gap_mm(a, b) -> float:
    """The largest difference between two scenes' bounds corners, in mm."""
    return float(np.abs(np.asarray(a.bounds) - np.asarray(b.bounds)).max() * 1000.0)


def _colours(scene) -> list:
    return sorted({tuple(int(c) for c in g.visual.material.baseColorFactor) for g in scene.geometry.values()})


@pytest.fixture(scope="module")
def full():
    glbs = am.load_arm_glbs(budget=None)
    assert glbs is not None and set(glbs) == set(am.ARM_MESHES)
    return glbs


@pytest.fixture(scope="module")
def simplified(tmp_path_factory):
    cache = tmp_path_factory.mktemp("arm-cache")
    glbs = am.load_arm_glbs(am.DEFAULT_BUDGET, cache)
    assert glbs is not None and set(glbs) == set(am.ARM_MESHES)
    return glbs, cache


def test_simplified_within_budget_same_bounds_and_colours(full, simplified):
    glbs, _ = simplified
    budget = am.DEFAULT_BUDGET.triangles_per_body
    total_full = total_simple = 0
    for body in am.ARM_MESHES:
        f, s = _scene(full[body]), _scene(glbs[body])
        n_full = sum(len(g.faces) for g in f.geometry.values())
        n_simple = sum(len(g.faces) for g in s.geometry.values())
        total_full, total_simple = total_full + n_full, total_simple + n_simple
        assert n_simple <= budget, (body, n_simple, budget)
        assert n_simple >= min(n_full, budget) // 2, (body, n_simple)     # decimated, not erased
        gap = _bounds_gap_mm(f, s)
        assert gap < BOUNDS_TOL_MM, (body, gap)
        assert _colours(s) == _colours(f), body
        # every primitive has normals (the page shades them), one per vertex
        assert all(g.vertex_normals.shape == g.vertices.shape for g in s.geometry.values())
    assert total_simple < total_full / 4, (total_simple, total_full)
    assert sum(map(len, glbs.values())) < sum(map(len, full.values())) / 4


def test_the_bounds_check_catches_a_shrunk_or_moved_link(full, simplified):
    """The check above can fail: the hand 5 % smaller (5 mm at its ±10 cm width) or 4 mm
    off is out of tolerance."""
    import trimesh

    f, s = _scene(full["hand"]), _scene(simplified[0]["hand"])
    shrunk = s.copy()
    shrunk.apply_transform(np.diag([0.95, 0.95, 0.95, 1.0]))
    moved = s.copy()
    moved.apply_transform(trimesh.transformations.translation_matrix([0.0, 0.0, 0.004]))
    assert _bounds_gap_mm(f, shrunk) > BOUNDS_TOL_MM
    assert _bounds_gap_mm(f, moved) > BOUNDS_TOL_MM


def test_cache_is_used_and_a_corrupt_entry_rebuilt(simplified, caplog):
    glbs, cache = simplified
    files = sorted(cache.glob("*.glb"))
    assert len(files) == len(am.ARM_MESHES), files          # one per body (the fingers: two yaws)
    am.load_arm_glbs.cache_clear()
    again = am.load_arm_glbs(am.DEFAULT_BUDGET, cache)
    assert again == glbs
    victim = next(p for p in files if p.name.startswith("link4-"))
    victim.write_bytes(victim.read_bytes()[:1000])          # a truncated file
    am.load_arm_glbs.cache_clear()
    with caplog.at_level(logging.WARNING, logger=am.__name__):
        rebuilt = am.load_arm_glbs(am.DEFAULT_BUDGET, cache)
    assert "corrupt" in caplog.text
    assert rebuilt["link4"] == glbs["link4"] and victim.read_bytes() == glbs["link4"]


def test_without_fast_simplification_the_full_meshes(full, tmp_path, monkeypatch, caplog):
    monkeypatch.setitem(sys.modules, "fast_simplification", None)     # import → ImportError
    with caplog.at_level(logging.WARNING, logger=am.__name__):
        glbs = am.load_arm_glbs(am.DEFAULT_BUDGET, tmp_path)
    assert "fast-simplification is not installed" in caplog.text
    assert glbs == full and not list(tmp_path.iterdir())


def test_bad_budget_is_refused():
    with pytest.raises(ValueError, match="triangles_per_body"):
        am.MeshBudget(triangles_per_body=0)
