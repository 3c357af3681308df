"""The Panda's own visual meshes (Franka's DAE files, shipped by the `example-robot-data`
package) for the page's 3-D view, one GLB per MuJoCo body of `sim.panda`, simplified to a
triangle budget (`MeshBudget`) so the page stays light.

Only the page draws them: the physics and the wrist cameras keep `sim.panda`'s shapes
(the capsules are geom group 3, which the wrist cameras never render). `sim.panda`'s link
frames are Franka's (the URDF's `panda_link0` ... `panda_link7`), so each link mesh sits at
identity in its body; the hand is mounted at 0 deg in the sim (Franka: -45 deg), and the
sim's `hand` frame is the URDF's `panda_hand` frame, so the hand mesh is at identity too;
the right finger is the left one turned by pi about z (as in the URDF).

Simplification: each part (DAE geometry, one material) of a body is decimated with
`fast_simplification` (quadric edge collapse, the library trimesh's
`simplify_quadric_decimation` wraps) to its share of the body's budget; its material (the
PBR base colour the page shows) is kept, and normals are recomputed with a crease angle so
flat faces stay flat and round ones smooth. The simplified GLBs are cached on disk
(`cache_dir()`), keyed by the DAE's bytes, the budget and this code's version, so only the
first start pays for the decimation. Without `fast_simplification` the page gets the
unsimplified meshes; without `example-robot-data` (or pycollada) the capsules.

Units: metres; frames: each GLB is in its MuJoCo body's frame.
"""
from __future__ import annotations

import dataclasses
import functools
import hashlib
import importlib.metadata
import io
import json
import logging
import os
import struct
from pathlib import Path

import numpy as np

from sim.files import atomic_write_bytes

log = logging.getLogger(__name__)

#: MuJoCo body name → (DAE file stem, yaw about the body's z axis in rad).
ARM_MESHES = {
    "link0": ("link0", 0.0), "link1": ("link1", 0.0), "link2": ("link2", 0.0), "link3": ("link3", 0.0),
    "link4": ("link4", 0.0), "link5": ("link5", 0.0), "link6": ("link6", 0.0), "link7": ("link7", 0.0),
    "hand": ("hand", 0.0), "left_finger": ("finger", 0.0), "right_finger": ("finger", np.pi),
}
_REL = "cmeel.prefix/share/example-robot-data/robots/panda_description/meshes/visual"
#: Bump when the simplification or export below changes: old cache entries then miss.
_CACHE_VERSION = 1


@dataclasses.dataclass(frozen=True)
class MeshBudget:
    """How far the page's arm meshes are simplified.

    triangles_per_body: the most triangles one body's GLB may hold. 2,000 because a link
      spans only ~100-250 px of the page at 1440 x 900: at about 1/7 of the DAE files'
      triangles the decimated links keep their bounds within 3 mm (tests/test_arm_meshes.py)
      and look alike in the page's screenshots, while the GLBs sent to the page shrink
      about twelvefold; what that buys in frame rate and set-up time is in docs/RESULTS.md
      ("Studio page: the Panda's own meshes ...").
    keep_parts_below: parts with at most this many triangles are kept whole (screws, small
      faces: decimating them saves little and can erase them).
    crease_deg: normals are averaged only across faces closer than this angle, so the
      CAD parts' sharp edges stay sharp after decimation.
    """
    triangles_per_body: int = 2000
    keep_parts_below: int = 64
    crease_deg: float = 30.0

    def __post_init__(self):
        if self.triangles_per_body < 1 or self.keep_parts_below < 0 or not 0 < self.crease_deg <= 180:
            raise ValueError(f"bad mesh budget {self}: triangles_per_body >= 1, keep_parts_below >= 0, "
                             "0 < crease_deg <= 180")


#: The page's default (one place: `studio.web.WebView` gets it through `load_arm_glbs()`).
DEFAULT_BUDGET = MeshBudget()


def mesh_dir() -> Path | None:
    """The folder of the Panda's visual DAE files, or None when `example-robot-data` is
    not installed."""
    try:
        dist = importlib.metadata.distribution("example-robot-data")
    except importlib.metadata.PackageNotFoundError:
        return None
    d = Path(dist.locate_file(_REL))
    return d if (d / "link0.dae").is_file() else None


def cache_dir() -> Path:
    """Where the simplified GLBs are kept: `$XDG_CACHE_HOME/easyinsert/arm_meshes`
    (default `~/.cache/...`)."""
    base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(base) / "easyinsert" / "arm_meshes"


def glb_triangles(glb: bytes) -> int:
    """The number of triangles in a GLB (bytes), read with trimesh."""
    import trimesh

    scene = trimesh.load(io.BytesIO(glb), file_type="glb", force="scene")
    return int(sum(len(g.faces) for g in scene.geometry.values()))


def _creased_normals(vertices: np.ndarray, faces: np.ndarray, crease_deg: float):
    """Per-corner normals averaged (area-weighted) over the faces at the corner's vertex
    whose normals are within `crease_deg` of the corner's face.

    vertices (V, 3), faces (F, 3) int → (corner positions (3F, 3), faces (F, 3) into them,
    corner normals (3F, 3) unit). numpy only (trimesh's smooth shading wants scipy)."""
    tri = vertices[faces]                                           # (F, 3, 3)
    n_area = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])  # |n| = 2 area
    n_unit = n_area / np.maximum(np.linalg.norm(n_area, axis=1, keepdims=True), 1e-30)
    corner_v = faces.ravel()
    corner_f = np.repeat(np.arange(len(faces)), 3)
    order = np.argsort(corner_v, kind="stable")
    sv, sf = corner_v[order], corner_f[order]
    starts = np.flatnonzero(np.r_[True, sv[1:] != sv[:-1]])
    sizes = np.diff(np.r_[starts, len(sv)])
    k = np.repeat(sizes, sizes)                                     # group size per sorted corner
    i = np.repeat(np.arange(len(sv)), k)                            # all (corner, corner of same vertex) pairs
    j = np.repeat(np.repeat(starts, sizes), k) + (np.arange(len(i)) - np.repeat(np.cumsum(k) - k, k))
    ok = np.einsum("ij,ij->i", n_unit[sf[i]], n_unit[sf[j]]) >= np.cos(np.radians(crease_deg))
    acc = np.zeros((len(sv), 3))
    np.add.at(acc, i[ok], n_area[sf[j[ok]]])
    normals = np.empty_like(acc)
    normals[order] = acc
    norm = np.linalg.norm(normals, axis=1, keepdims=True)
    normals = np.where(norm > 1e-30, normals / np.maximum(norm, 1e-30), np.repeat(n_unit, 3, axis=0))
    return vertices[corner_v], np.arange(3 * len(faces)).reshape(-1, 3), normals


def _simplify_scene(scene, budget: MeshBudget) -> None:
    """Decimate each part of a body's scene in place to its share of the budget: parts
    above `keep_parts_below` share what the small parts leave, in proportion to their
    triangle counts. A part the decimation cannot bring down to its share (it stops at
    what quadric collapse can remove) makes the others' shares smaller in a next pass, so
    the body ends within the budget. Keeps each part's material and its node in the scene
    graph."""
    import trimesh
    from fast_simplification import simplify

    counts = {k: len(g.faces) for k, g in scene.geometry.items()}
    small = sum(n for n in counts.values() if n <= budget.keep_parts_below)
    large = {k: n for k, n in counts.items() if n > budget.keep_parts_below}
    room = budget.triangles_per_body - small
    if sum(counts.values()) <= budget.triangles_per_body or not large:
        return
    merged = {}
    for name in large:              # merge the DAE's per-corner vertices, so edges can collapse
        m = trimesh.Trimesh(scene.geometry[name].vertices, scene.geometry[name].faces, process=False)
        m.merge_vertices(merge_tex=True, merge_norm=True)
        merged[name] = (np.asarray(m.vertices, np.float64), np.asarray(m.faces, np.int32))
    ratio = max(room, 0) / sum(large.values())
    for _ in range(4):
        out = {}
        for name, n in large.items():
            v, f = merged[name]
            target = min(int(n * ratio), len(f))
            out[name] = simplify(v, f, target_count=target) if target >= 1 else None
        got = sum(len(o[1]) for o in out.values() if o is not None)
        if got <= room:
            break
        ratio *= max(room, 0) / got * 0.98
    for name, res in out.items():
        if res is None:             # its share rounds to no triangle: a speck, dropped
            scene.delete_geometry(name)
            continue
        cv, cf, cn = _creased_normals(res[0], res[1], budget.crease_deg)
        # share corners with equal position and normal (trimesh's merge drops the normals)
        _, first, inverse = np.unique(np.hstack([cv, cn]).round(9), axis=0, return_index=True,
                                      return_inverse=True)
        scene.geometry[name] = trimesh.Trimesh(
            cv[first], inverse.reshape(-1)[cf], vertex_normals=cn[first], process=False,
            visual=trimesh.visual.TextureVisuals(material=scene.geometry[name].visual.material))


def _cache_key(dae: Path, yaw: float, budget: MeshBudget) -> str:
    h = hashlib.sha256(dae.read_bytes())
    h.update(json.dumps([_CACHE_VERSION, yaw, dataclasses.asdict(budget)]).encode())
    return h.hexdigest()[:24]


def _valid_glb(b: bytes) -> bool:
    """A whole GLB: its header says glTF 2 and its own length, and its JSON chunk parses."""
    try:
        magic, version, length = struct.unpack_from("<4sII", b, 0)
        jlen, jtype = struct.unpack_from("<II", b, 12)
        if magic != b"glTF" or version != 2 or length != len(b) or jtype != 0x4E4F534A:
            return False
        json.loads(b[20:20 + jlen])
        return True
    except (struct.error, ValueError):
        return False


def _body_glb(d: Path, stem: str, yaw: float, budget: MeshBudget | None, cache: Path | None) -> bytes:
    import trimesh

    dae = d / f"{stem}.dae"
    path = None
    if budget is not None and cache is not None:
        path = cache / f"{stem}-{_cache_key(dae, yaw, budget)}.glb"
        try:
            b = path.read_bytes()
            if _valid_glb(b):
                return b
            log.warning("arm mesh cache %s is corrupt: rebuilding it", path)
        except OSError:            # absent (or unreadable): build it
            pass
    scene = trimesh.load(dae, force="scene")
    if budget is not None:
        _simplify_scene(scene, budget)
    if yaw:
        scene.apply_transform(trimesh.transformations.rotation_matrix(yaw, [0, 0, 1]))
    b = scene.export(file_type="glb", include_normals=True if budget is not None else None)
    if path is not None:
        try:
            atomic_write_bytes(path, b)
        except OSError as e:       # a read-only home: simplify at every start instead
            log.warning("could not cache the arm mesh at %s (%s)", path, e)
    return b


@functools.lru_cache(maxsize=4)
def load_arm_glbs(budget: MeshBudget | None = DEFAULT_BUDGET,
                  cache: Path | None = None) -> dict[str, bytes] | None:
    """body name → GLB bytes (the DAE's own materials, in the body frame), simplified to
    `budget` (None: the DAE files' full meshes), or None when the meshes (or pycollada,
    trimesh's DAE reader) are missing: the page then keeps the capsules. cache: the folder
    of simplified GLBs (None: `cache_dir()`). Loaded once per process per arguments: from
    the cache well under 0.1 s; decimating all bodies about 1 s; unsimplified about 1 s."""
    import trimesh  # noqa: F401  (the reader of both paths; missing → the capsules below)

    d = mesh_dir()
    if d is None:
        log.info("example-robot-data not installed: the page draws the arm as capsules")
        return None
    if budget is not None:
        try:
            import fast_simplification  # noqa: F401
        except ImportError:
            log.warning("fast-simplification is not installed: the page draws the Panda's "
                        "meshes unsimplified (134 k triangles, 10.6 MB sent to the page)")
            budget = None
    out: dict[str, bytes] = {}
    try:
        for body, (stem, yaw) in ARM_MESHES.items():
            out[body] = _body_glb(d, stem, yaw, budget, cache or cache_dir())
    except Exception as e:          # e.g. no pycollada: a plain page beats no page
        log.warning("could not load the Panda meshes (%s): the page draws the arm as capsules", e)
        return None
    return out
