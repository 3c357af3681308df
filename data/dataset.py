"""Torch dataset of (two wrist images, Δp) pairs over one or more dataset directories.

Each item (docs/INTERFACES.md)::

    {"images": uint8 tensor (2, 3, H, W)   # cam 0 "wrist_a", cam 1 "wrist_b", RGB
     "delta_p": float32 tensor (4,)        # p_goal ⊖ T_world_tcp, m / rad, TCP yaw frame
     "contact": bool, "kind": str,
     "yaw_observable": bool}               # False for round pairs (symmetry 0), whose Δψ
                                           # label is 0 by definition (SPEC §1)

Labels come from the index's cached sample tables and the effective goal (override if
one was set, see `DatasetIndex.set_goal`), computed once at construction with
`sim.pose.ominus` and the episode's symmetry. Images are JPEG bytes read from a
read-only mmap of each file (opened lazily, per worker process) and decoded with
``cv2.imdecode``. The dataset pickles without any open file handle, so it works with
``DataLoader(num_workers > 0)``.
"""
from __future__ import annotations

import os
from collections import OrderedDict
from pathlib import Path
from typing import Callable

import cv2
import numpy as np
import torch
from torch.utils.data import Dataset

from sim.pose import ominus

from .episode import _ByteSource, decode_jpeg
from .index import DatasetIndex, EpisodeRow
from .sample import EpisodeMeta

_MAX_OPEN = 64  # mapped files kept open per process
_FILTER_KEYS = {"object", "kind", "split", "tag"}


def camera_of(meta: EpisodeMeta) -> tuple[float, int]:
    """(vertical fov in degrees, MSAA samples) of the wrist cameras that recorded an episode;
    episodes from before these were configurable had 90 degrees and no anti-aliasing."""
    wc = meta.config.get("workcell", {}) if isinstance(meta.config, dict) else {}
    return float(wc.get("cam_fovy_deg", 90.0)), int(wc.get("cam_offsamples", 0))


def _norm_size(image_size) -> tuple[int, int] | None:
    if image_size is None:
        return None
    if isinstance(image_size, (int, np.integer)):
        image_size = (int(image_size), int(image_size))
    h, w = (int(v) for v in image_size)
    if h <= 0 or w <= 0:
        raise ValueError(f"image_size must be positive (H, W), got {image_size!r}")
    return h, w


class DeltaPoseDataset(Dataset):
    """Samples of all (filtered) episodes under ``dirs``.

    Args:
        dirs: a dataset directory or a list of them (each gets/uses its ``index.sqlite``).
        filter: None (all live episodes), a dict of `DatasetIndex.episodes` filters
            (``object``, ``kind``, ``split``, ``tag``), or a callable ``EpisodeRow -> bool``.
        image_size: None (stored size; all episodes must agree), an int, or (H, W): images
            are resized with cv2.INTER_AREA (downscale) / INTER_LINEAR (upscale).
        preload: decode every image into one uint8 array now (see `preload`).
        refresh: rescan the directories before building (default True).

    Attributes:
        episodes: list[EpisodeRow] in dataset order.
        episode_of: (N,) int32 episode index of each sample.
        sample_in_episode: (N,) int32 sample index within its episode.
    """

    def __init__(self, dirs, filter: dict | Callable[[EpisodeRow], bool] | None = None, image_size=None, *,
                 preload: bool = False, refresh: bool = True):
        if isinstance(dirs, (str, os.PathLike)):
            dirs = [dirs]
        dirs = [Path(d) for d in dirs]
        if not dirs:
            raise ValueError("DeltaPoseDataset: no dataset directory given")
        if filter is not None and not (isinstance(filter, dict) or callable(filter)):
            raise ValueError(f"filter must be None, a dict or a callable, got {type(filter).__name__}")
        if isinstance(filter, dict):
            bad = set(filter) - _FILTER_KEYS
            if bad:
                raise ValueError(f"unknown filter key(s) {sorted(bad)}; allowed: {sorted(_FILTER_KEYS)}")
        self.image_size = _norm_size(image_size)
        self.episodes: list[EpisodeRow] = []
        paths, chunks, locs, dps, contacts, eps, idx, yaw_obs = [], [], [], [], [], [], [], []
        sizes, cameras = set(), set()
        for d in dirs:
            with DatasetIndex(d, refresh=refresh) as ix:
                rows = ix.episodes(**filter) if isinstance(filter, dict) else ix.episodes()
                if callable(filter):
                    rows = [r for r in rows if filter(r)]
                for row in rows:
                    tab = ix.table(row.episode_id)
                    n = len(tab)
                    if n == 0:
                        continue
                    k = len(self.episodes)
                    self.episodes.append(row)
                    paths.append(row.path)
                    chunks.append(tab.chunks)
                    locs.append(tab.img)
                    dps.append(ominus(row.p_goal, tab.T_world_tcp, row.symmetry).astype(np.float32))
                    contacts.append(tab.contact)
                    yaw_obs.append(np.full(n, row.symmetry != 0))
                    eps.append(np.full(n, k, dtype=np.int32))
                    idx.append(np.arange(n, dtype=np.int32))
                    meta = EpisodeMeta.from_json(tab.meta_json)
                    sizes.add(tuple(meta.image_size))
                    cameras.add(camera_of(meta))
        if self.image_size is None and len(sizes) > 1:
            raise ValueError(f"episodes have different image sizes {sorted(sizes)}; pass image_size=(H, W)")
        self._native_size = next(iter(sizes)) if len(sizes) == 1 else None
        #: {(cam_fovy_deg, cam_offsamples)} of the episodes: a policy sees only one camera
        self.cameras = cameras
        self._paths = paths
        self._chunks = chunks
        self._kinds = [r.kind for r in self.episodes]
        cat = (lambda xs, shape, dt: np.concatenate(xs) if xs else np.zeros(shape, dtype=dt))
        self._locs = cat(locs, (0, 2, 3), np.int64)
        self._delta_p = cat(dps, (0, 4), np.float32)
        self._contact = cat(contacts, (0,), bool)
        self._yaw_observable = cat(yaw_obs, (0,), bool)
        self.episode_of = cat(eps, (0,), np.int32)
        self.sample_in_episode = cat(idx, (0,), np.int32)
        self._images: np.ndarray | None = None
        self._sources: OrderedDict = OrderedDict()
        if preload:
            self.preload()

    # -- sizes ----------------------------------------------------------------------------
    @property
    def out_size(self) -> tuple[int, int] | None:
        """(H, W) of the returned images (None for an empty dataset)."""
        return self.image_size or self._native_size

    def __len__(self) -> int:
        return int(self._delta_p.shape[0])

    # -- labels without images ------------------------------------------------------------
    def delta_p_array(self) -> np.ndarray:
        """(N, 4) float32 labels in m / rad (no image is read)."""
        return self._delta_p.copy()

    def all_delta_p(self) -> np.ndarray:
        """Alias of delta_p_array(), the name policy.train looks for."""
        return self._delta_p

    @property
    def recipe(self) -> dict:
        """What the data is, for the checkpoint's data recipe: counts by object and kind."""
        by_obj: dict[str, int] = {}
        by_kind: dict[str, int] = {}
        for row, n in zip(self.episodes, np.bincount(self.episode_of, minlength=len(self.episodes))):
            by_obj[row.object] = by_obj.get(row.object, 0) + int(n)
            by_kind[row.kind] = by_kind.get(row.kind, 0) + int(n)
        return {"samples": len(self), "episodes": len(self.episodes), "by_object": by_obj,
                "by_kind": by_kind, **getattr(self, "extra_recipe", {})}

    def contact_array(self) -> np.ndarray:
        """(N,) bool contact flags."""
        return self._contact.copy()

    def kind_array(self) -> np.ndarray:
        """(N,) str kind of each sample."""
        return np.asarray(self._kinds, dtype=object)[self.episode_of] if len(self) else np.zeros(0, dtype=object)

    # -- images ---------------------------------------------------------------------------
    def _source(self, k: int) -> _ByteSource:
        src = self._sources.get(k)
        if src is None:
            src = _ByteSource(self._paths[k])
            self._sources[k] = src
            while len(self._sources) > _MAX_OPEN:
                self._sources.popitem(last=False)[1].close()
        else:
            self._sources.move_to_end(k)
        return src

    def _decode(self, i: int) -> np.ndarray:
        """(2, H, W, 3) uint8 RGB of sample i."""
        k = int(self.episode_of[i])
        src = self._source(k)
        out = []
        for cam in (0, 1):
            try:
                img = decode_jpeg(src.read(self._chunks[k], self._locs[i, cam]))
            except ValueError as e:
                raise ValueError(f"{self._paths[k]} sample {int(self.sample_in_episode[i])} cam {cam}: {e}") from None
            if self.image_size is not None and img.shape[:2] != self.image_size:
                h, w = self.image_size
                interp = cv2.INTER_AREA if h < img.shape[0] else cv2.INTER_LINEAR
                img = cv2.resize(img, (w, h), interpolation=interp)
            out.append(img)
        return np.stack(out)

    def images_hwc(self, i: int) -> np.ndarray:
        """(2, H, W, 3) uint8 RGB of sample i (for display)."""
        if self._images is not None:
            return self._images[i].transpose(0, 2, 3, 1)
        return self._decode(i)

    def preload(self, progress: bool = False) -> "DeltaPoseDataset":
        """Decode every image once into a (N, 2, 3, H, W) uint8 array kept in memory
        (small fine-tuning sets: 128² ≈ 98 KB per sample). Returns self."""
        if self._images is not None:
            return self
        size = self.out_size
        n = len(self)
        arr = np.empty((n, 2, 3) + (size if size else (0, 0)), dtype=np.uint8)
        it = range(n)
        if progress:
            from tqdm import tqdm
            it = tqdm(it, desc="preload", unit="sample")
        for i in it:
            arr[i] = self._decode(i).transpose(0, 3, 1, 2)
        self._images = arr
        self.close()
        return self

    @property
    def preloaded(self) -> bool:
        return self._images is not None

    def __getitem__(self, i: int) -> dict:
        n = len(self)
        i = int(i)
        if i < 0:
            i += n
        if not 0 <= i < n:
            raise IndexError(f"sample index {i} out of range for {n} samples")
        if self._images is not None:
            imgs = torch.from_numpy(self._images[i])
        else:
            imgs = torch.from_numpy(np.ascontiguousarray(self._decode(i).transpose(0, 3, 1, 2)))
        return {"images": imgs, "delta_p": torch.from_numpy(self._delta_p[i].copy()),
                "contact": bool(self._contact[i]), "kind": self._kinds[int(self.episode_of[i])],
                "yaw_observable": bool(self._yaw_observable[i])}

    # -- lifecycle ------------------------------------------------------------------------
    def close(self) -> None:
        """Close mapped files (they reopen on demand)."""
        for src in self._sources.values():
            src.close()
        self._sources.clear()

    def __getstate__(self):
        st = self.__dict__.copy()
        st["_sources"] = OrderedDict()  # never pickle open files / mmaps
        return st

    def __repr__(self) -> str:
        return (f"DeltaPoseDataset({len(self.episodes)} episodes, {len(self)} samples, size={self.out_size}, "
                f"preloaded={self.preloaded})")


def training_dataset(dirs, kinds=None, fraction: float = 1.0, seed: int = 0):
    """The dataset a training run reads: the episodes of `dirs` (of `kinds` only, when
    given), a `fraction` of them chosen by whole episodes (a fraction means less
    collection, not thinner episodes). Returns (dataset, base): `base` is the full
    DeltaPoseDataset (preload it), `dataset` the subset trained on (the same object when
    fraction is 1). Raises ValueError naming the problem."""
    from torch.utils.data import Subset

    for d in dirs:
        if not Path(d).is_dir():
            raise ValueError(f"dataset path {d} is not a directory")
    if not 0.0 < fraction <= 1.0:
        raise ValueError(f"fraction must be within (0, 1], got {fraction}")
    flt = (lambda row: row.kind in kinds) if kinds else None
    ds = DeltaPoseDataset(dirs, filter=flt)
    if len(ds) == 0:
        raise ValueError(f"no samples in {', '.join(map(str, dirs))}" + (f" of kind {kinds}" if kinds else ""))
    if fraction >= 1.0:
        return ds, ds
    rng = np.random.default_rng(seed)
    keep, n = [], 0
    target = fraction * len(ds)
    for e in rng.permutation(len(ds.episodes)):
        if n >= target:
            break
        keep.append(e)
        n += int((ds.episode_of == e).sum())
    idx = np.nonzero(np.isin(ds.episode_of, keep))[0]
    sub = Subset(ds, idx.tolist())
    sub.all_delta_p = lambda: ds.all_delta_p()[idx]
    sub.recipe = {**ds.recipe, "fraction": fraction, "samples": int(len(idx))}
    return sub, ds
