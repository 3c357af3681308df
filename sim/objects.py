"""Plug/socket object files (SPEC §3): TOML schema, validation and the built-in library.

An object file describes one plug/socket pair. Lengths in files are millimetres and
angles degrees (the units people measure parts in); everything past this module uses
metres and radians. Validation is strict and names the offending field, and loading is
all-or-nothing: a `ObjectSpec` exists only if every field is valid.
"""
from __future__ import annotations

import math
import re
import tomllib
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

# Re-exported: callers catch sim.objects.ObjectFileError. It lives below sim.geometry and
# this module so that neither imports the other for it.
from sim.errors import MIN_FEATURE_MM, ObjectFileError  # noqa: F401

LIBRARY_DIR = Path(__file__).parent / "library"
SPLITS = ("train", "heldout")
#: Object names; matched with fullmatch (a `$` anchor would let "evil\n" through).
NAME_RE = re.compile(r"[a-z0-9][a-z0-9-]*")
PROFILE_KINDS = ("rect", "circle", "polygon", "union")
#: How much of the plug the fingers hold (mm); the rest protrudes below the fingertips.
#: A plug too short for that is held by less (`grip_mm`), down to MIN_GRIP_MM.
GRIP_MM = 10.0
MIN_GRIP_MM = 3.0
#: Minimum free plug length below the fingertips beyond the socket depth (mm), so the
#: fingers never touch the socket top when the plug is fully inserted.
FINGER_CLEARANCE_MM = 4.0
#: Bounds on the work one file can cause (each outline vertex becomes collision geometry;
#: the socket walls and the convex decomposition grow with it). More points than this in
#: one `points_mm` are refused before any geometry is built; the outline's limit after
#: simplification is `sim.geometry.MAX_OUTLINE_VERTICES`.
MAX_POLYGON_POINTS = 2000
MAX_UNION_PARTS = 16
MAX_FILE_BYTES = 1_000_000


@dataclass(frozen=True)
class Profile:
    """A 2-D cross-section in the plug frame (mm, degrees). `params` holds the kind's fields."""

    kind: str
    params: dict[str, Any]
    center_mm: tuple[float, float] = (0.0, 0.0)
    angle_deg: float = 0.0
    parts: tuple["Profile", ...] = ()


@dataclass(frozen=True)
class PlugSpec:
    profile: Profile
    length_mm: float
    rgba: tuple[float, float, float, float]


@dataclass(frozen=True)
class SocketSpec:
    clearance_mm: float
    depth_mm: float
    chamfer_mm: float
    outer_mm: tuple[float, float, float]
    rgba: tuple[float, float, float, float]


@dataclass(frozen=True)
class ObjectSpec:
    """A validated plug/socket pair. `source` is the file text, stored with every episode."""

    name: str
    category: str
    symmetry: int
    plug: PlugSpec
    socket: SocketSpec
    split: str = "user"
    path: str = ""
    source: str = field(default="", repr=False)
    #: what the loader changed in a valid file and why (shown by the CLI and the API)
    notes: tuple[str, ...] = ()

    def summary(self) -> dict[str, Any]:
        return {"name": self.name, "category": self.category, "split": self.split,
                "symmetry": self.symmetry}


# ----------------------------------------------------------------------------- parsing
def _err(where: str, msg: str) -> ObjectFileError:
    return ObjectFileError(f"{where}: {msg}")


def _num(tbl: dict, key: str, where: str, *, required=True, default=None, lo=None, hi=None,
         lo_open=False) -> float:
    if key not in tbl:
        if required:
            raise _err(where, f"missing required field '{key}'")
        return default
    v = tbl[key]
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise _err(where, f"field '{key}' must be a number, got {type(v).__name__} {v!r}")
    v = float(v)
    if not math.isfinite(v):
        raise _err(where, f"field '{key}' must be finite, got {v}")
    if lo is not None and (v < lo or (lo_open and v == lo)):
        raise _err(where, f"field '{key}' = {v} must be {'>' if lo_open else '>='} {lo}")
    if hi is not None and v > hi:
        raise _err(where, f"field '{key}' = {v} must be <= {hi}")
    return v


def _vec(tbl: dict, key: str, where: str, n: int, *, required=True, default=None, lo=None,
         hi=None) -> tuple[float, ...]:
    if key not in tbl:
        if required:
            raise _err(where, f"missing required field '{key}'")
        return default
    v = tbl[key]
    if not isinstance(v, list) or len(v) != n:
        raise _err(where, f"field '{key}' must be a list of {n} numbers, got {v!r}")
    out = []
    for i, x in enumerate(v):
        if isinstance(x, bool) or not isinstance(x, (int, float)) or not math.isfinite(x):
            raise _err(where, f"field '{key}[{i}]' must be a finite number, got {x!r}")
        if (lo is not None and x < lo) or (hi is not None and x > hi):
            raise _err(where, f"field '{key}[{i}]' = {x} must be in [{lo}, {hi}]")
        out.append(float(x))
    return tuple(out)


def _profile(tbl: Any, where: str, depth: int = 0) -> Profile:
    if not isinstance(tbl, dict):
        raise _err(where, f"must be a table like {{ kind = \"rect\", ... }}, got {tbl!r}")
    if depth > 4:
        raise _err(where, "unions nested more than 4 deep")
    kind = tbl.get("kind")
    if kind is None:
        raise _err(where, "missing required field 'kind'")
    if kind not in PROFILE_KINDS:
        raise _err(where, f"field 'kind' = {kind!r} is not one of {list(PROFILE_KINDS)}")
    center = _vec(tbl, "center_mm", where, 2, required=False, default=(0.0, 0.0))
    angle = _num(tbl, "angle_deg", where, required=False, default=0.0)
    known = {"kind", "center_mm", "angle_deg"}
    params: dict[str, Any] = {}
    parts: tuple[Profile, ...] = ()
    if kind == "rect":
        params["w_mm"] = _num(tbl, "w_mm", where, lo=MIN_FEATURE_MM, hi=200, lo_open=True)
        params["h_mm"] = _num(tbl, "h_mm", where, lo=MIN_FEATURE_MM, hi=200, lo_open=True)
        params["corner_mm"] = _num(tbl, "corner_mm", where, required=False, default=0.0, lo=0.0)
        if params["corner_mm"] * 2 > min(params["w_mm"], params["h_mm"]):
            raise _err(where, "field 'corner_mm' exceeds half the smaller side")
        known |= {"w_mm", "h_mm", "corner_mm"}
    elif kind == "circle":
        params["d_mm"] = _num(tbl, "d_mm", where, lo=MIN_FEATURE_MM, hi=200, lo_open=True)
        known |= {"d_mm"}
    elif kind == "polygon":
        pts = tbl.get("points_mm")
        if pts is None:
            raise _err(where, "missing required field 'points_mm'")
        if not isinstance(pts, list) or len(pts) < 3:
            raise _err(where, "field 'points_mm' must be a list of at least 3 [x, y] points")
        if len(pts) > MAX_POLYGON_POINTS:
            raise _err(where, f"field 'points_mm' has {len(pts)} points; at most "
                              f"{MAX_POLYGON_POINTS} are read (each becomes collision geometry: "
                              f"simplify the outline)")
        clean = []
        for i, pt in enumerate(pts):
            if (not isinstance(pt, list) or len(pt) != 2
                    or any(isinstance(c, bool) or not isinstance(c, (int, float))
                           or not math.isfinite(c) for c in pt)):
                raise _err(where, f"field 'points_mm[{i}]' must be [x, y] numbers, got {pt!r}")
            clean.append((float(pt[0]), float(pt[1])))
        params["points_mm"] = tuple(clean)
        known |= {"points_mm"}
    else:  # union
        raw = tbl.get("parts")
        if raw is None:
            raise _err(where, "missing required field 'parts'")
        if not isinstance(raw, list) or not raw:
            raise _err(where, "field 'parts' must be a non-empty list of profiles")
        if len(raw) > MAX_UNION_PARTS:
            raise _err(where, f"field 'parts' has {len(raw)} profiles; at most {MAX_UNION_PARTS}")
        parts = tuple(_profile(p, f"{where}.parts[{i}]", depth + 1) for i, p in enumerate(raw))
        known |= {"parts"}
    extra = set(tbl) - known
    if extra:
        raise _err(where, f"unknown field(s) {sorted(extra)} for kind '{kind}'")
    return Profile(kind=kind, params=params, center_mm=center, angle_deg=angle, parts=parts)


def parse_profile(tbl: Any, where: str = "profile") -> Profile:
    """One profile table (a TOML inline table as a dict) validated into a Profile."""
    return _profile(tbl, where)


def parse_object(text: str, *, path: str = "<string>", split: str = "user") -> ObjectSpec:
    """Parse and validate object-file text. Raises ObjectFileError naming the bad field."""
    if not isinstance(text, str):
        raise ObjectFileError(f"{path}: object file text must be a string, got {type(text).__name__}")
    if len(text) > MAX_FILE_BYTES:
        raise ObjectFileError(f"{path}: {len(text)} characters; an object file may hold at most "
                              f"{MAX_FILE_BYTES}")
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise ObjectFileError(f"{path}: not valid TOML: {e}") from None
    except RecursionError:
        # tomllib parses nested arrays and inline tables recursively.
        raise ObjectFileError(f"{path}: not valid TOML: arrays or tables nested too deeply") from None
    top = path
    for key in ("name", "category", "symmetry", "plug", "socket"):
        if key not in doc:
            raise _err(top, f"missing required field '{key}'")
    name = doc["name"]
    if not isinstance(name, str) or not NAME_RE.fullmatch(name) or len(name) > 64:
        raise _err(top, f"field 'name' must match [a-z0-9-] (max 64 chars), got {name!r}")
    category = doc["category"]
    if not isinstance(category, str) or not category.strip():
        raise _err(top, f"field 'category' must be a non-empty string, got {category!r}")
    sym = doc["symmetry"]
    if isinstance(sym, bool) or not isinstance(sym, int) or sym < 0 or sym > 64:
        raise _err(top, f"field 'symmetry' must be an integer 0..64 (0 = round), got {sym!r}")
    extra = set(doc) - {"name", "category", "symmetry", "plug", "socket", "description"}
    if extra:
        raise _err(top, f"unknown top-level field(s) {sorted(extra)}")

    plug_t = doc["plug"]
    if not isinstance(plug_t, dict):
        raise _err(top, "field 'plug' must be a table [plug]")
    pw = f"{top} [plug]"
    if "profile" not in plug_t:
        raise _err(pw, "missing required field 'profile'")
    profile = _profile(plug_t["profile"], f"{pw} profile")
    length = _num(plug_t, "length_mm", pw, lo=5, hi=150)
    prgba = _vec(plug_t, "rgba", pw, 4, lo=0.0, hi=1.0)
    extra = set(plug_t) - {"profile", "length_mm", "rgba"}
    if extra:
        raise _err(pw, f"unknown field(s) {sorted(extra)}")

    sock_t = doc["socket"]
    if not isinstance(sock_t, dict):
        raise _err(top, "field 'socket' must be a table [socket]")
    sw = f"{top} [socket]"
    clearance = _num(sock_t, "clearance_mm", sw, lo=0.0, hi=5.0)
    if clearance == 0.0:
        # a plug of the hole's exact size cannot enter a rigid hole (guided insertion stalls at
        # the mouth); 0.02 mm still inserts, and the paper's tightest socket is 0.1 mm
        raise _err(sw, "field 'clearance_mm' = 0 must be > 0: the plug would be the hole's exact size "
                       "and cannot enter it; use the real gap, e.g. 0.1 for a tight fit")
    depth = _num(sock_t, "depth_mm", sw, lo=2.0, hi=100.0)
    chamfer = _num(sock_t, "chamfer_mm", sw, lo=0.0, hi=50.0)      # and < depth, < the walls (geometry)
    outer = _vec(sock_t, "outer_mm", sw, 3, lo=1.0, hi=300.0)
    srgba = _vec(sock_t, "rgba", sw, 4, lo=0.0, hi=1.0)
    extra = set(sock_t) - {"clearance_mm", "depth_mm", "chamfer_mm", "outer_mm", "rgba"}
    if extra:
        raise _err(sw, f"unknown field(s) {sorted(extra)}")
    if chamfer >= depth:
        raise _err(sw, f"field 'chamfer_mm' = {chamfer} must be smaller than depth_mm = {depth}")
    if outer[2] < depth + 2.0:
        raise _err(sw, f"field 'outer_mm[2]' = {outer[2]} must be at least depth_mm + 2 "
                       f"= {depth + 2.0} (the hole needs a floor)")
    if length - MIN_GRIP_MM < depth + FINGER_CLEARANCE_MM:
        raise _err(pw, f"field 'length_mm' = {length} is too short: it must be at least depth_mm + "
                       f"{FINGER_CLEARANCE_MM + MIN_GRIP_MM:g} = {depth + FINGER_CLEARANCE_MM + MIN_GRIP_MM:g} "
                       f"(the plug protrudes depth_mm + {FINGER_CLEARANCE_MM:g} mm below the fingers, so they "
                       f"stay clear of the socket when it is seated, and the fingers hold at least "
                       f"{MIN_GRIP_MM:g} mm of it)")

    spec = ObjectSpec(
        name=name, category=category.strip(), symmetry=sym,
        plug=PlugSpec(profile=profile, length_mm=length, rgba=prgba),
        socket=SocketSpec(clearance_mm=clearance, depth_mm=depth, chamfer_mm=chamfer,
                          outer_mm=outer, rgba=srgba),
        split=split, path=path, source=text)
    # Geometric checks need shapely; import late to keep parsing cheap.
    from sim.geometry import finer_symmetry, validate_geometry
    validate_geometry(spec)
    found = finer_symmetry(spec)
    if found is not None:
        what = "round" if found == 0 else f"of order {found}, unchanged under a {360 / found:g} deg turn"
        spec = replace(spec, symmetry=found, notes=(
            f"{top}: field 'symmetry' = {sym}, but the profile is {what}; symmetry {found} is used, since the "
            f"plug seats turned so (with {sym}, such an insertion would count as a failure). "
            f"Write symmetry = {found} to silence this note",))
    return spec


def grip_mm(spec: ObjectSpec) -> float:
    """How much of the plug the fingers hold (mm): GRIP_MM, or less for a plug too short to
    protrude depth_mm + FINGER_CLEARANCE_MM below that (never below MIN_GRIP_MM, which the
    loader enforces). The plug is part of the hand body, so this only places it."""
    free = spec.plug.length_mm - spec.socket.depth_mm - FINGER_CLEARANCE_MM
    return max(MIN_GRIP_MM, min(GRIP_MM, free))


def load_object_file(path: str | Path, split: str = "user") -> ObjectSpec:
    p = Path(path)
    if not p.exists():
        raise ObjectFileError(f"{p}: object file not found")
    if not p.is_file():
        raise ObjectFileError(f"{p}: not a file")
    try:
        text = p.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as e:
        raise ObjectFileError(f"{p}: cannot read: {e}") from None
    return parse_object(text, path=str(p), split=split)


def library_files() -> dict[str, tuple[Path, str]]:
    """name -> (path, split) of the built-in library (file stem is the object name)."""
    out: dict[str, tuple[Path, str]] = {}
    for split in SPLITS:
        for f in sorted((LIBRARY_DIR / split).glob("*.toml")):
            out[f.stem] = (f, split)
    return out


def library() -> list[ObjectSpec]:
    """All built-in objects, train first, in name order."""
    return [load_object_file(p, split) for p, split in library_files().values()]


def is_path_like(name_or_path: str) -> bool:
    return name_or_path.endswith(".toml") or "/" in name_or_path or "\\" in name_or_path


def resolve_object(name_or_path: str) -> ObjectSpec:
    """A library name (e.g. "type-c") or a path to a user's TOML file."""
    if not isinstance(name_or_path, str) or not name_or_path:
        raise ObjectFileError("object must be a library name or a path to a .toml file")
    lib = library_files()
    if name_or_path in lib:
        p, split = lib[name_or_path]
        return load_object_file(p, split)
    if is_path_like(name_or_path):
        return load_object_file(name_or_path, "user")
    raise ObjectFileError(f"unknown object {name_or_path!r}: not in the library "
                          f"({len(lib)} objects, see `studio objects`) and not a .toml path")
