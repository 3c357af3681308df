"""`EpisodeReader`: random access to the samples of one episode file. The offset table is
built once by scanning the record headers (image payloads skipped); JPEGs are decoded with
``cv2.imdecode`` only when an image is asked for."""
from __future__ import annotations

from pathlib import Path
from typing import Iterator

import numpy as np

from sim.pose import ominus

from ..sample import EpisodeMeta, Sample
from .format import METADATA_NAME, decode_jpeg
from .scan import SampleTable, _build_table, _ByteSource, _meta_from_scan, _scan


class EpisodeSample:
    """One sample of an `EpisodeReader`; images are decoded on first access.

    Attributes: index, t_sim (s), T_world_tcp (4,) m/rad world, contact (bool),
    delta_p (4,) m/rad in the TCP yaw frame (from the reader's effective goal).
    """

    __slots__ = ("_r", "index", "t_sim", "T_world_tcp", "contact", "delta_p", "_images")

    def __init__(self, reader: "EpisodeReader", i: int):
        self._r = reader
        self.index = i
        self.t_sim = float(reader.t_sim[i])
        self.T_world_tcp = reader.T_world_tcp[i].copy()
        self.contact = bool(reader.contact[i])
        self.delta_p = ominus(reader.p_goal, self.T_world_tcp, reader.symmetry)
        self._images = None

    @property
    def jpegs(self) -> tuple[bytes, bytes]:
        return self._r.jpeg(self.index, 0), self._r.jpeg(self.index, 1)

    @property
    def images(self) -> tuple[np.ndarray, np.ndarray]:
        """((H, W, 3) uint8 RGB cam 0, cam 1), decoded once."""
        if self._images is None:
            self._images = (self._r.image(self.index, 0), self._r.image(self.index, 1))
        return self._images

    def to_sample(self) -> Sample:
        return Sample(t_sim=self.t_sim, T_world_tcp=self.T_world_tcp, images=self.images,
                      contact=self.contact, jpegs=self.jpegs)

    def __repr__(self) -> str:
        return (f"EpisodeSample(i={self.index}, t_sim={self.t_sim:.3f}, T_world_tcp={self.T_world_tcp.round(4)}, "
                f"contact={self.contact})")


class EpisodeReader:
    """Random access to one episode file (``.mcap``, or a ``.partial`` being/been written).

    Args:
        path: the episode file.
        p_goal: optional goal override (4,) m / rad (re-registration from the index);
            default is the goal recorded in the file.

    Attributes:
        meta: EpisodeMeta.   symmetry: int.   p_goal: (4,) effective goal.
        p_goal_file: (4,) goal recorded in the file.
        t_sim (N,), T_world_tcp (N, 4), contact (N,): label arrays (no image decoding).
        complete: the file has its summary/footer (False for partial/truncated files).
        recovered: the file was rewritten by `recover`.
        metadata: {name: {key: value}} of the MCAP metadata records.
        topic_log_times: {topic: (M,) int64 log times in file order} (integrity checks).
        topic_counts: {topic: message count}.
    """

    def __init__(self, path, p_goal=None, *, table: SampleTable | None = None):
        self.path = Path(path)
        if not self.path.is_file():
            raise FileNotFoundError(f"episode file not found: {self.path}")
        self._src = _ByteSource(self.path)
        self.metadata: dict = {}
        self.topic_log_times: dict = {}
        self.complete = True
        self.stop_reason = ""
        self.label_errors = 0
        if table is None:
            buf = self._src.buffer()
            try:
                s = _scan(buf)
            except ValueError as e:
                self._src.close()
                raise ValueError(f"{self.path}: {e}") from None
            try:
                meta = _meta_from_scan(s, self.path)
            except ValueError:
                self._src.close()
                raise
            table = _build_table(s, meta)
            self.metadata = s.metadata
            self.topic_log_times = {t: np.fromiter((r[0] for r in v), dtype=np.int64, count=len(v))
                                    for t, v in s.topics.items()}
            self.complete = s.complete
            self.stop_reason = s.stop_reason
            self.label_errors = s.label_errors
        self.table = table
        self.meta = EpisodeMeta.from_json(table.meta_json)
        self.symmetry = self.meta.symmetry
        self.p_goal_file = np.asarray(table.p_goal_file, dtype=np.float64)
        self.p_goal = self.p_goal_file.copy() if p_goal is None else self._goal(p_goal)
        self.t_sim = table.t_sim
        self.T_world_tcp = table.T_world_tcp
        self.contact = table.contact

    @staticmethod
    def _goal(p_goal) -> np.ndarray:
        g = np.asarray(p_goal, dtype=np.float64).reshape(-1)
        if g.shape != (4,) or not np.all(np.isfinite(g)):
            raise ValueError(f"p_goal override must be 4 finite numbers (x, y, z, psi), got {p_goal!r}")
        return g

    @property
    def recovered(self) -> bool:
        return self.metadata.get(METADATA_NAME, {}).get("recovered") == "true"

    @property
    def outcome(self) -> str | None:
        """The file's success / failure label ("success" | "failure"), None when unlabelled.
        The index may override it (`DatasetIndex.set_outcome`)."""
        return self.table.outcome or None

    @property
    def topic_counts(self) -> dict:
        return {t: int(v.shape[0]) for t, v in self.topic_log_times.items()}

    def delta_p(self) -> np.ndarray:
        """(N, 4) float64 labels p_goal ⊖ T_world_tcp (m / rad, TCP yaw frame)."""
        return ominus(self.p_goal, self.T_world_tcp, self.symmetry)

    def __len__(self) -> int:
        return len(self.table)

    def _index(self, i: int) -> int:
        n = len(self)
        i = int(i)
        if i < 0:
            i += n
        if not 0 <= i < n:
            raise IndexError(f"sample index {i} out of range for {n} samples in {self.path.name}")
        return i

    def jpeg(self, i: int, cam: int) -> bytes:
        """Raw JPEG bytes of sample i, camera cam (0 'wrist_a', 1 'wrist_b')."""
        i = self._index(i)
        if cam not in (0, 1):
            raise IndexError(f"camera index must be 0 or 1, got {cam}")
        return self._src.read(self.table.chunks, self.table.img[i, cam])

    def image(self, i: int, cam: int) -> np.ndarray:
        """Decoded (H, W, 3) uint8 RGB image of sample i, camera cam."""
        return decode_jpeg(self.jpeg(i, cam))

    def __getitem__(self, i: int) -> EpisodeSample:
        return EpisodeSample(self, self._index(i))

    def __iter__(self) -> Iterator[EpisodeSample]:
        for i in range(len(self)):
            yield EpisodeSample(self, i)

    def close(self) -> None:
        self._src.close()

    def __enter__(self) -> "EpisodeReader":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __repr__(self) -> str:
        return (f"EpisodeReader({self.path.name!r}, object={self.meta.object_name!r}, kind={self.meta.kind!r}, "
                f"samples={len(self)}, complete={self.complete})")
