"""Export a dataset directory to a LeRobot dataset, format v3.0 (``codebase_version "v3.0"``).

Layout written (the paths of LeRobot's ``datasets/utils.py``; one chunk, one file each):

    OUT/meta/info.json                     fps, features, totals, path templates
    OUT/meta/stats.json                    per feature: min, max, mean, std, count, q01 q10 q50 q90 q99
    OUT/meta/tasks.parquet                 task strings (pandas index) -> task_index
    OUT/meta/episodes/chunk-000/file-000.parquet   one row per episode: length, tasks, the data
                                           and video file/offsets, stats/<feature>/<stat>, and our
                                           per-episode fields (goal, socket, object, kind, success ...)
    OUT/data/chunk-000/file-000.parquet    one row per frame (below)
    OUT/videos/observation.images.wrist_a/chunk-000/file-000.mp4   all episodes back to back
    OUT/videos/observation.images.wrist_b/chunk-000/file-000.mp4
    OUT/README.md                          what the fields mean

Frame features (float32 unless said):
    observation.state (4,)   measured TCP pose (x, y, z, yaw), world frame, m / rad
    action (4,)              the Δp label p_goal ⊖ T_world_tcp (dx, dy, dz, dpsi), TCP yaw frame,
                             m / rad, from the effective goal (index override if set)
    observation.contact      1.0 when the plug touches anything
    observation.images.wrist_a / wrist_b   video, (H, W, 3) RGB
    timestamp = frame_index / fps (s), frame_index, episode_index, index, task_index (int64)

Videos: H.264 (libx264 through PyAV), yuv420p, no B-frames, GOP 2 (LeRobot's default GOP, so
random access decodes at most one extra frame), CRF 18; LeRobot decodes it with torchcodec.
Tags and deletions: deleted episodes are never exported; those tagged "bad" only with
``include_bad``. Everything is written to a temporary sibling directory that is renamed to
OUT at the end, so a failure leaves nothing half-written.
"""
from __future__ import annotations

import json
import math
import os
import shutil
from pathlib import Path

import numpy as np

from sim.pose import ominus

from .episode import decode_jpeg
from .index import DatasetIndex, check_dataset_dir

CODEBASE_VERSION = "v3.0"
BAD_TAG = "bad"
ROBOT_TYPE = "franka_panda_sim"
VIDEO_KEYS = ("observation.images.wrist_a", "observation.images.wrist_b")  # cam 0, cam 1
STATE_NAMES = ["x", "y", "z", "yaw"]
ACTION_NAMES = ["dx", "dy", "dz", "dpsi"]
QUANTILES = (0.01, 0.10, 0.50, 0.90, 0.99)
CHUNK_FILE = "chunk-000/file-000"
DATA_PATH = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
VIDEO_PATH = "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4"
VIDEO_CODEC, VIDEO_CRF, VIDEO_GOP = "libx264", 18, 2
#: Image statistics use at most this many frames per episode (LeRobot samples too).
IMAGE_STATS_FRAMES = 64


def task_for(object_name: str) -> str:
    """The LeRobot task string of an object's episodes."""
    return f"insert the {object_name} plug into its socket"


def _select(t_sim: np.ndarray, hz: float, fps: int, where: str) -> np.ndarray:
    """Indices of the samples that make frames at ``fps``: all of them at hz == fps, every
    k-th when hz = k * fps; otherwise ValueError (LeRobot needs a constant frame rate)."""
    if abs(hz - fps) < 1e-6 * fps:
        return np.arange(t_sim.shape[0])
    k = hz / fps
    if hz > fps and abs(k - round(k)) < 1e-6:
        return np.arange(0, t_sim.shape[0], int(round(k)))
    raise ValueError(f"{where}: captured at {hz:g} Hz, which is not --fps {fps} or an integer multiple of it")


def _stats(a: np.ndarray) -> dict:
    """LeRobot's per-feature statistics of (N, D) or (N,) values over axis 0."""
    a = np.asarray(a, dtype=np.float64)
    out = {"min": a.min(0), "max": a.max(0), "mean": a.mean(0), "std": a.std(0), "count": np.array([a.shape[0]])}
    for q in QUANTILES:
        out[f"q{int(q * 100):02d}"] = np.quantile(a, q, axis=0)
    if a.ndim == 1:  # LeRobot keeps dims for shape (1,) features
        out = {k: (v if k == "count" else np.atleast_1d(v)) for k, v in out.items()}
    return out


def _image_stats(frames: np.ndarray) -> dict:
    """(N, H, W, 3) uint8 -> per-channel stats in [0, 1], shape (3, 1, 1) like LeRobot's."""
    px = frames.reshape(-1, 3).astype(np.float64) / 255.0
    s = _stats(px)
    return {k: (v if k == "count" else v.reshape(3, 1, 1)) for k, v in s.items()} | {
        "count": np.array([frames.shape[0]])}


def _aggregate(stats_list: list[dict]) -> dict:
    """LeRobot's `aggregate_feature_stats`: count-weighted mean, pooled variance, min / max,
    count-weighted quantiles."""
    counts = np.array([s["count"][0] for s in stats_list], dtype=np.float64)
    total = counts.sum()

    def w(key):
        v = np.stack([np.asarray(s[key], dtype=np.float64) for s in stats_list])
        return v, counts.reshape((-1,) + (1,) * (v.ndim - 1))
    means, c = w("mean")
    mean = (means * c).sum(0) / total
    var = ((np.stack([s["std"] for s in stats_list]) ** 2 + (means - mean) ** 2) * c).sum(0) / total
    out = {"min": np.min(np.stack([s["min"] for s in stats_list]), 0),
           "max": np.max(np.stack([s["max"] for s in stats_list]), 0),
           "mean": mean, "std": np.sqrt(var), "count": np.array([int(total)])}
    for q in QUANTILES:
        k = f"q{int(q * 100):02d}"
        v, c = w(k)
        out[k] = (v * c).sum(0) / total
    return out


def _jsonable(stats: dict) -> dict:
    return {f: {k: np.asarray(v).tolist() for k, v in s.items()} for f, s in stats.items()}


class _VideoOut:
    """One camera's mp4: frames appended at pts = frame number, time base 1 / fps."""

    def __init__(self, path: Path, fps: int, h: int, w: int):
        import av

        if h % 2 or w % 2:
            raise ValueError(f"images are {w}x{h}: H.264 yuv420p needs even sizes")
        path.parent.mkdir(parents=True, exist_ok=True)
        self._c = av.open(str(path), mode="w")
        self._s = self._c.add_stream(VIDEO_CODEC, rate=fps, options={
            "crf": str(VIDEO_CRF), "g": str(VIDEO_GOP), "bf": "0", "preset": "medium"})
        self._s.width, self._s.height, self._s.pix_fmt = w, h, "yuv420p"
        self._av = av
        self.n = 0

    def add(self, rgb: np.ndarray) -> None:
        f = self._av.VideoFrame.from_ndarray(np.ascontiguousarray(rgb), format="rgb24")
        f.pts = self.n  # in the encoder's time base 1 / fps (the muxer rescales)
        for pkt in self._s.encode(f):
            self._c.mux(pkt)
        self.n += 1

    def close(self) -> None:
        for pkt in self._s.encode():
            self._c.mux(pkt)
        self._c.close()


def _hf_features(features: dict) -> str:
    """The `huggingface` schema metadata `datasets` writes (so HF tools see the features)."""
    out = {}
    for k, ft in features.items():
        if ft["dtype"] == "video":
            continue
        v = {"dtype": ft["dtype"], "_type": "Value"}
        out[k] = v if tuple(ft["shape"]) == (1,) else {"feature": v, "length": ft["shape"][0], "_type": "List"}
    return json.dumps({"info": {"features": out}})


def export_lerobot(dataset_dir, out_dir, fps: int = 15, include_bad: bool = False) -> dict:
    """Write the dataset under ``dataset_dir`` as a LeRobot v3.0 dataset at ``out_dir``.

    Args:
        dataset_dir: our dataset directory (indexed / refreshed on the way).
        out_dir: the LeRobot dataset root to create; must not exist.
        fps: LeRobot frame rate (int, Hz); episodes captured at fps or an integer multiple.
        include_bad: also export episodes tagged "bad" (deleted ones are never exported).

    Returns {"out", "episodes", "frames", "skipped_bad", "tasks"}. Raises ValueError
    (no dataset, nothing to export, bad fps or rate) or FileExistsError (OUT exists) before
    anything is written; on any failure the temporary directory is removed.
    """
    import pyarrow as pa
    import pyarrow.parquet as pq

    root = check_dataset_dir(dataset_dir)
    if isinstance(fps, bool) or not isinstance(fps, (int, np.integer)) or int(fps) < 1:
        raise ValueError(f"fps must be a positive integer (LeRobot stores it as int), got {fps!r}")
    fps = int(fps)
    out = Path(out_dir).expanduser()
    if out.exists():
        raise FileExistsError(f"output {out} already exists; choose a new path (nothing was written)")
    if not out.parent.is_dir():
        raise ValueError(f"output parent directory does not exist: {out.parent}")
    with DatasetIndex(root) as ix:
        rows = ix.episodes()
        bad = [r for r in rows if BAD_TAG in r.tags]
        if not include_bad:
            rows = [r for r in rows if BAD_TAG not in r.tags]
        rows = [r for r in rows if r.samples > 0]
        n_deleted = len(ix.episodes(deleted_only=True))
        if not rows:
            raise ValueError(f"nothing to export in {root}: no live episode with samples "
                             f"({n_deleted} deleted, {len(bad)} tagged {BAD_TAG!r}"
                             f"{'' if include_bad else ', use --include-bad to export those'})")
        readers = [(r, ix.reader(r.episode_id)) for r in rows]
        outcomes = {r.episode_id: ix.outcome(r.episode_id) for r in rows}
    for row, r in readers:  # validate everything before writing anything
        _select(r.t_sim, r.meta.hz, fps, row.relpath)
    sizes = {tuple(r.meta.image_size) for _, r in readers}
    if len(sizes) != 1:
        raise ValueError(f"episodes have different image sizes {sorted(sizes)}; LeRobot needs one per camera")
    (h, w), = sizes

    tmp = out.with_name(f".{out.name}.partial-{os.getpid()}")
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir()
    try:
        tasks = sorted({task_for(row.object) for row, _ in readers})
        task_index = {t: i for i, t in enumerate(tasks)}
        videos = [_VideoOut(tmp / VIDEO_PATH.format(video_key=k, chunk_index=0, file_index=0), fps, h, w)
                  for k in VIDEO_KEYS]
        cols = {k: [] for k in ("observation.state", "action", "observation.contact", "timestamp", "frame_index",
                                "episode_index", "index", "task_index")}
        ep_rows, ep_stats_all = [], []
        total = 0
        for e, (row, r) in enumerate(readers):
            with r:
                sel = _select(r.t_sim, r.meta.hz, fps, row.relpath)
                n = int(sel.shape[0])
                state = r.T_world_tcp[sel].astype(np.float32)
                action = ominus(r.p_goal, r.T_world_tcp[sel], r.symmetry).astype(np.float32)
                contact = r.contact[sel].astype(np.float32)
                ts = (np.arange(n) / fps).astype(np.float32)
                ti = task_index[task_for(row.object)]
                every = max(1, math.ceil(n / IMAGE_STATS_FRAMES))
                img_stats = []
                for cam, vid in enumerate(videos):
                    keep = []
                    for j, i in enumerate(sel):
                        img = decode_jpeg(r.jpeg(int(i), cam))
                        vid.add(img)
                        if j % every == 0:
                            keep.append(img)
                    img_stats.append(_image_stats(np.stack(keep)))
            cols["observation.state"].append(state)
            cols["action"].append(action)
            cols["observation.contact"].append(contact)
            cols["timestamp"].append(ts)
            cols["frame_index"].append(np.arange(n, dtype=np.int64))
            cols["episode_index"].append(np.full(n, e, dtype=np.int64))
            cols["index"].append(np.arange(total, total + n, dtype=np.int64))
            cols["task_index"].append(np.full(n, ti, dtype=np.int64))
            ep_stats = {"observation.state": _stats(state), "action": _stats(action),
                        "observation.contact": _stats(contact), "timestamp": _stats(ts),
                        "frame_index": _stats(np.arange(n)), "episode_index": _stats(np.full(n, e)),
                        "index": _stats(np.arange(total, total + n)), "task_index": _stats(np.full(n, ti)),
                        VIDEO_KEYS[0]: img_stats[0], VIDEO_KEYS[1]: img_stats[1]}
            ep_stats_all.append(ep_stats)
            outcome = outcomes[row.episode_id]
            ep = {
                "episode_index": e, "tasks": [task_for(row.object)], "length": n,
                "data/chunk_index": 0, "data/file_index": 0,
                "dataset_from_index": total, "dataset_to_index": total + n,
                **{f"videos/{k}/{f}": v for k in VIDEO_KEYS for f, v in (
                    ("chunk_index", 0), ("file_index", 0), ("from_timestamp", total / fps),
                    ("to_timestamp", (total + n) / fps))},
                "meta/episodes/chunk_index": 0, "meta/episodes/file_index": 0,
                # our per-episode fields
                "object": row.object, "goal": [float(v) for v in r.p_goal],
                "socket": [float(v) for v in r.meta.T_world_socket], "kind": row.kind, "split": row.split,
                "symmetry": int(row.symmetry), "success": None if outcome is None else outcome == "success",
                "outcome": outcome or "", "tags": list(row.tags), "source_episode_id": row.episode_id,
                "source_relpath": row.relpath, "capture_hz": float(r.meta.hz),
            }
            for f, s in ep_stats.items():
                for k, v in s.items():
                    ep[f"stats/{f}/{k}"] = np.asarray(v).tolist()
            ep_rows.append(ep)
            total += n
        for v in videos:
            v.close()

        video_info = {"video.height": h, "video.width": w, "video.codec": "h264", "video.pix_fmt": "yuv420p",
                      "video.is_depth_map": False, "video.fps": fps, "video.channels": 3, "has_audio": False}
        features = {
            "observation.state": {"dtype": "float32", "shape": [4], "names": STATE_NAMES},
            "action": {"dtype": "float32", "shape": [4], "names": ACTION_NAMES},
            "observation.contact": {"dtype": "float32", "shape": [1], "names": None},
            **{k: {"dtype": "video", "shape": [h, w, 3], "names": ["height", "width", "channels"],
                   "info": dict(video_info)} for k in VIDEO_KEYS},
            "timestamp": {"dtype": "float32", "shape": [1], "names": None},
            "frame_index": {"dtype": "int64", "shape": [1], "names": None},
            "episode_index": {"dtype": "int64", "shape": [1], "names": None},
            "index": {"dtype": "int64", "shape": [1], "names": None},
            "task_index": {"dtype": "int64", "shape": [1], "names": None},
        }
        # data
        arrays, fields = [], []
        for k, parts in cols.items():
            a = np.concatenate(parts)
            if a.ndim == 2:
                arr = pa.FixedSizeListArray.from_arrays(pa.array(a.reshape(-1)), a.shape[1])
            else:
                arr = pa.array(a)
            arrays.append(arr)
            fields.append(pa.field(k, arr.type))
        schema = pa.schema(fields, metadata={"huggingface": _hf_features(features)})
        (tmp / "data" / "chunk-000").mkdir(parents=True)
        pq.write_table(pa.Table.from_arrays(arrays, schema=schema), tmp / DATA_PATH.format(chunk_index=0, file_index=0),
                       compression="snappy")
        # meta
        (tmp / "meta" / "episodes" / "chunk-000").mkdir(parents=True)
        pq.write_table(pa.Table.from_pylist(ep_rows), tmp / "meta" / "episodes" / f"{CHUNK_FILE}.parquet",
                       compression="snappy")
        pandas_md = {"index_columns": ["__index_level_0__"],
                     "column_indexes": [{"name": None, "field_name": None, "pandas_type": "unicode",
                                         "numpy_type": "object", "metadata": {"encoding": "UTF-8"}}],
                     "columns": [{"name": "task_index", "field_name": "task_index", "pandas_type": "int64",
                                  "numpy_type": "int64", "metadata": None},
                                 {"name": None, "field_name": "__index_level_0__", "pandas_type": "unicode",
                                  "numpy_type": "object", "metadata": None}],
                     "attributes": {}, "creator": {"library": "pyarrow", "version": pa.__version__},
                     "pandas_version": "2.2.0"}
        tasks_tbl = pa.table({"task_index": pa.array(range(len(tasks)), pa.int64()),
                              "__index_level_0__": pa.array(tasks, pa.string())})
        pq.write_table(tasks_tbl.replace_schema_metadata({"pandas": json.dumps(pandas_md)}),
                       tmp / "meta" / "tasks.parquet")
        stats = {f: _aggregate([s[f] for s in ep_stats_all]) for f in ep_stats_all[0]}
        (tmp / "meta" / "stats.json").write_text(json.dumps(_jsonable(stats), indent=4))
        info = {
            "codebase_version": CODEBASE_VERSION, "robot_type": ROBOT_TYPE,
            "total_episodes": len(ep_rows), "total_frames": total, "total_tasks": len(tasks),
            "chunks_size": 1000, "data_files_size_in_mb": 100, "video_files_size_in_mb": 200,
            "fps": fps, "splits": {"train": f"0:{len(ep_rows)}"},
            "data_path": DATA_PATH, "video_path": VIDEO_PATH, "features": features,
        }
        (tmp / "meta" / "info.json").write_text(json.dumps(info, indent=4))
        (tmp / "README.md").write_text(_card(root, info, tasks))
        os.rename(tmp, out)  # fails if OUT appeared meanwhile: then nothing of ours is there
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return {"out": str(out), "episodes": len(ep_rows), "frames": total,
            "skipped_bad": 0 if include_bad else len(bad), "tasks": tasks}


def _card(root: Path, info: dict, tasks: list[str]) -> str:
    return f"""# EasyInsert Studio dataset (LeRobot {CODEBASE_VERSION})

Exported from `{root.name}` by `studio dataset export-lerobot`: {info['total_episodes']} episodes,
{info['total_frames']} frames at {info['fps']} fps. Tasks: {', '.join(tasks)}.

- `observation.state`: the measured TCP (plug tip) pose (x, y, z, yaw) in the world frame, m / rad.
- `action`: the Δp label p_goal ⊖ T_world_tcp (dx, dy, dz, dpsi) in the TCP yaw frame, m / rad:
  the correction that would bring the plug to its goal, not a commanded motion.
- `observation.contact`: 1.0 while the plug touches anything.
- `observation.images.wrist_a` / `wrist_b`: the two wrist cameras, RGB.
- Per episode (meta/episodes): `goal` (registered goal TCP pose), `socket` (ground-truth socket
  pose), `object`, `kind` (sweep | wiggle | rollout), `split`, `symmetry`, `success` (true,
  false, or null when unlabelled), `outcome`, `tags`, `source_episode_id`, `source_relpath`.
"""
