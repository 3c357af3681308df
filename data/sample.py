"""In-memory records of the data layer: one captured `Sample` and the `EpisodeMeta`.

Units and frames follow SPEC §1: poses are ``(x, y, z, psi)`` of the TCP (plug tip) in the
world frame, metres / radians, z up. Images are ``(H, W, 3)`` uint8 **RGB**.
Labels (``delta_p``) are never stored as primary truth; they are derived when reading
from ``T_world_tcp``, the (possibly overridden) ``p_goal`` and ``symmetry``.
"""
from __future__ import annotations

import json
import time
import uuid
from dataclasses import asdict, dataclass, field, fields
from typing import Any

import numpy as np

KINDS = ("sweep", "wiggle", "rollout")
SPLITS = ("train", "heldout", "user")
FORMAT_VERSION = 2  # 2: /tf FrameTransforms + camera calibrations; outcome record (docs/DATA_FORMAT.md)


@dataclass
class Sample:
    """One capture: both wrist images, the measured TCP pose, the contact flag.

    Exactly the contract of docs/INTERFACES.md.
    """

    t_sim: float                 # simulated time of capture, s
    T_world_tcp: np.ndarray      # (4,) measured TCP pose (x, y, z, psi), m / rad
    images: tuple[np.ndarray, np.ndarray]   # (H, W, 3) uint8 RGB: cam 0 "wrist_a", cam 1 "wrist_b"
    contact: bool                # the plug touches anything
    jpegs: tuple[bytes, bytes] | None = None  # pre-encoded JPEG if the producer has them


def new_episode_id() -> str:
    """A fresh episode id: uuid4 as 32 lowercase hex digits."""
    return uuid.uuid4().hex


def _jsonable(o: Any):
    """json.dumps default: numpy scalars/arrays, tuples, sets -> plain JSON types."""
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, (set, frozenset)):
        return sorted(o)
    if hasattr(o, "__fspath__"):
        return str(o)
    raise TypeError(f"EpisodeMeta: value of type {type(o).__name__} is not JSON-serialisable")


def _floats(name: str, v, n: int) -> list[float]:
    try:
        out = [float(x) for x in np.asarray(v, dtype=np.float64).reshape(-1)]
    except (TypeError, ValueError) as e:
        raise ValueError(f"EpisodeMeta.{name}: expected {n} numbers, got {v!r}") from e
    if len(out) != n or not all(np.isfinite(out)):
        raise ValueError(f"EpisodeMeta.{name}: expected {n} finite numbers, got {v!r}")
    return out


@dataclass(kw_only=True)
class EpisodeMeta:
    """Metadata of one episode (one MCAP file), fixed when the episode starts (keyword-only).

    Attributes:
        episode_id: uuid4 hex (32 chars), unique across datasets.
        object_name: object id (the TOML ``name``), ``[a-z0-9-]``.
        object_toml: full text of the object's TOML file (so an episode is self-contained).
        symmetry: rotational symmetry order n of the plug/socket (0 = round, 1 = none).
        kind: "sweep" | "wiggle" | "rollout".
        split: "train" | "heldout" | "user".
        p_goal: (4,) registered goal TCP pose (x, y, z, psi), world, m / rad.
        T_world_socket: (4,) ground-truth socket pose (x, y, z_top, yaw), world, m / rad.
        seed: RNG seed of the episode.
        hz: nominal capture rate in simulated time, Hz.
        image_size: (H, W) of both wrist images, pixels.
        camera_names: names of cam 0 and cam 1 (default "wrist_a", "wrist_b").
        created_unix: wall-clock creation time, s since the Unix epoch.
        config: workcell configuration (JSON-serialisable dict).
        tags: free-form labels.
    """

    episode_id: str = field(default_factory=new_episode_id)
    object_name: str
    object_toml: str = ""
    symmetry: int
    kind: str
    split: str = "train"
    p_goal: list[float]
    T_world_socket: list[float]
    seed: int = 0
    hz: float
    image_size: tuple[int, int]
    camera_names: tuple[str, str] = ("wrist_a", "wrist_b")
    created_unix: float = field(default_factory=time.time)
    config: dict = field(default_factory=dict)
    tags: list[str] = field(default_factory=list)

    def __post_init__(self):
        self.validate()

    def validate(self) -> None:
        """Normalise types in place; raise ValueError naming the first bad field."""
        if not isinstance(self.episode_id, str) or len(self.episode_id) != 32 or any(
            c not in "0123456789abcdef" for c in self.episode_id
        ):
            raise ValueError(f"EpisodeMeta.episode_id: expected 32 lowercase hex digits, got {self.episode_id!r}")
        if not isinstance(self.object_name, str) or not self.object_name:
            raise ValueError(f"EpisodeMeta.object_name: expected a non-empty string, got {self.object_name!r}")
        try:
            sym = int(self.symmetry)
        except (TypeError, ValueError) as e:
            raise ValueError(f"EpisodeMeta.symmetry: expected an int >= 0, got {self.symmetry!r}") from e
        if sym < 0 or sym != self.symmetry:
            raise ValueError(f"EpisodeMeta.symmetry: expected an int >= 0, got {self.symmetry!r}")
        self.symmetry = sym
        if self.kind not in KINDS:
            raise ValueError(f"EpisodeMeta.kind: expected one of {KINDS}, got {self.kind!r}")
        if self.split not in SPLITS:
            raise ValueError(f"EpisodeMeta.split: expected one of {SPLITS}, got {self.split!r}")
        self.p_goal = _floats("p_goal", self.p_goal, 4)
        self.T_world_socket = _floats("T_world_socket", self.T_world_socket, 4)
        try:
            self.hz = float(self.hz)
        except (TypeError, ValueError) as e:
            raise ValueError(f"EpisodeMeta.hz: expected a positive number, got {self.hz!r}") from e
        if not (self.hz > 0 and np.isfinite(self.hz)):
            raise ValueError(f"EpisodeMeta.hz: expected a positive number, got {self.hz!r}")
        try:
            h, w = (int(x) for x in self.image_size)
        except (TypeError, ValueError) as e:
            raise ValueError(f"EpisodeMeta.image_size: expected (H, W), got {self.image_size!r}") from e
        if h <= 0 or w <= 0:
            raise ValueError(f"EpisodeMeta.image_size: expected positive (H, W), got {self.image_size!r}")
        self.image_size = (h, w)
        names = tuple(self.camera_names)
        if len(names) != 2 or not all(isinstance(n, str) and n for n in names) or names[0] == names[1]:
            raise ValueError(f"EpisodeMeta.camera_names: expected 2 distinct names, got {self.camera_names!r}")
        self.camera_names = names  # type: ignore[assignment]
        self.seed = int(self.seed)
        self.created_unix = float(self.created_unix)
        if not isinstance(self.object_toml, str):
            raise ValueError("EpisodeMeta.object_toml: expected the TOML text as a string")
        if not isinstance(self.config, dict):
            raise ValueError(f"EpisodeMeta.config: expected a dict, got {type(self.config).__name__}")
        if isinstance(self.tags, str) or not all(isinstance(t, str) for t in self.tags):
            raise ValueError(f"EpisodeMeta.tags: expected a list of strings, got {self.tags!r}")
        self.tags = list(self.tags)

    # -- JSON -----------------------------------------------------------------------------
    def to_dict(self) -> dict:
        """Plain-JSON dict (lists for tuples), with ``format_version``."""
        d = asdict(self)
        d["image_size"] = list(self.image_size)
        d["camera_names"] = list(self.camera_names)
        d["format_version"] = FORMAT_VERSION
        return json.loads(json.dumps(d, default=_jsonable))

    def to_json(self, indent: int | None = None) -> str:
        """JSON text of `to_dict()`."""
        return json.dumps(self.to_dict(), default=_jsonable, indent=indent, sort_keys=True)

    @classmethod
    def from_dict(cls, d: dict) -> "EpisodeMeta":
        """Inverse of `to_dict`; unknown keys (from newer writers) are ignored."""
        if not isinstance(d, dict):
            raise ValueError(f"EpisodeMeta: expected a JSON object, got {type(d).__name__}")
        names = {f.name for f in fields(cls)}
        required = {"object_name", "symmetry", "kind", "p_goal", "T_world_socket", "hz", "image_size"}
        missing = sorted(required - d.keys())
        if missing:
            raise ValueError(f"EpisodeMeta: missing field(s) {missing}")
        kw = {k: v for k, v in d.items() if k in names}
        if "image_size" in kw:
            kw["image_size"] = tuple(kw["image_size"])
        if "camera_names" in kw:
            kw["camera_names"] = tuple(kw["camera_names"])
        return cls(**kw)

    @classmethod
    def from_json(cls, text: str | bytes) -> "EpisodeMeta":
        """Parse `to_json` output. Raises ValueError on bad JSON or fields."""
        try:
            d = json.loads(text)
        except json.JSONDecodeError as e:
            raise ValueError(f"EpisodeMeta: invalid JSON ({e})") from e
        return cls.from_dict(d)
