"""`EpisodeWriter`: one episode to ``NAME.mcap.partial``, renamed atomically to ``NAME.mcap``
on `close()`. It finishes a chunk and hands it to the OS at least every ``flush_every_s``
of simulated time (default 1 s) or every ``flush_every_n`` samples, so a SIGKILL loses at
most that much."""
from __future__ import annotations

import fcntl
import json
import math
import os
import time
from pathlib import Path

import numpy as np
from foxglove_schemas_protobuf.CameraCalibration_pb2 import CameraCalibration
from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms
from foxglove_schemas_protobuf.PoseInFrame_pb2 import PoseInFrame
from mcap.writer import CompressionType, IndexType
from mcap.writer import Writer as McapWriter
from mcap_protobuf.schema import build_file_descriptor_set

from sim.pose import ominus

from ..sample import EpisodeMeta, Sample
from .frames import calibration_msg, camera_mounts, transforms_msg
from .format import (EPISODE_JSON_SCHEMA, LABEL_JSON_SCHEMA, LIBRARY, METADATA_NAME, OUTCOME_JSON_SCHEMA,
                     OUTCOME_METADATA_NAME, OUTCOMES, PARTIAL_SUFFIX, SIM_EPOCH_NS, TOPIC_CALIBRATIONS, TOPIC_EPISODE,
                     TOPIC_GOAL, TOPIC_IMAGES, TOPIC_LABEL, TOPIC_OUTCOME, TOPIC_TCP, TOPIC_TF, _final_path,
                     _fsync_dir, _metadata_record, _pose_msg, check_outcome, encode_jpeg, t_to_ns)


class EpisodeWriter:
    """Write one episode to ``path`` (must end in ``.mcap``), crash-safely.

    While open, the data lives in ``path + ".partial"`` (exclusively created, flock-ed so
    that `recover` leaves a live writer alone). `close()` writes the MCAP summary, fsyncs
    and renames it atomically to ``path``.

    Args:
        path: final file path ``.../NAME.mcap``; parent dirs are created.
        meta: the episode metadata; written as the MCAP metadata record "episode" and as
            the first message on ``/episode``.
        jpeg_quality: 1..100, used when a Sample has no pre-encoded ``jpegs``.
        flush_every_s: finish the chunk in progress and flush it to the OS once this much
            simulated time has passed since the last flush (bounds the loss on SIGKILL).
        flush_every_n: also flush after this many samples (None: only by time).
        fsync: also fsync at every flush (survives power loss, costs ~ms per flush).
        chunk_size: byte size at which mcap closes a chunk on its own.

    Use as a context manager; an exception inside the block still closes (keeps) the file.
    """

    def __init__(self, path, meta: EpisodeMeta, jpeg_quality: int = 90, *, flush_every_s: float = 1.0,
                 flush_every_n: int | None = None, fsync: bool = False, chunk_size: int = 4 << 20):
        if not isinstance(meta, EpisodeMeta):
            raise TypeError(f"meta must be an EpisodeMeta, got {type(meta).__name__}")
        meta.validate()
        if not 1 <= int(jpeg_quality) <= 100:
            raise ValueError(f"jpeg_quality must be in 1..100, got {jpeg_quality}")
        if not flush_every_s > 0:
            raise ValueError(f"flush_every_s must be > 0, got {flush_every_s}")
        if flush_every_n is not None and int(flush_every_n) < 1:
            raise ValueError(f"flush_every_n must be >= 1 or None, got {flush_every_n}")
        self.path = _final_path(path)
        self.partial_path = self.path.with_name(self.path.name + PARTIAL_SUFFIX)
        self.meta = meta
        self.jpeg_quality = int(jpeg_quality)
        self.flush_every_s = float(flush_every_s)
        self.flush_every_n = None if flush_every_n is None else int(flush_every_n)
        self._fsync = bool(fsync)
        if self.path.exists():
            raise FileExistsError(f"episode file already exists: {self.path}")
        self.path.parent.mkdir(parents=True, exist_ok=True)
        try:
            self._f = open(self.partial_path, "xb")
        except FileExistsError:
            raise FileExistsError(
                f"{self.partial_path} exists: another writer is live, or one crashed "
                f"(run data.episode.recover on {self.path.parent})") from None
        try:
            fcntl.flock(self._f.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            pass  # filesystems without flock: recover() then cannot tell a live writer
        try:
            self._start(meta, chunk_size)
        except BaseException:
            self._f.close()
            self.partial_path.unlink(missing_ok=True)
            raise

    def _start(self, meta: EpisodeMeta, chunk_size: int) -> None:
        self._closed = False
        self._goal = np.asarray(meta.p_goal, dtype=np.float64)
        self._goal_ns = SIM_EPOCH_NS
        self.n_samples = 0
        self.n_flushed = 0          # samples already handed to the OS (survive SIGKILL)
        self._last_t: float | None = None
        self._last_ns = -1
        self._t_flush: float | None = None
        self._w = McapWriter(self._f, chunk_size=chunk_size, compression=CompressionType.NONE,
                             index_types=IndexType.ALL, enable_crcs=True)
        self._w.start(profile="", library=LIBRARY)
        self._w.add_metadata(METADATA_NAME, _metadata_record(meta))
        def pb_schema(cls) -> int:
            return self._w.register_schema(cls.DESCRIPTOR.full_name, "protobuf",
                                           build_file_descriptor_set(cls).SerializeToString())

        img_sid = pb_schema(CompressedImage)
        pose_sid = pb_schema(PoseInFrame)
        label_sid = self._w.register_schema("easyinsert.Label", "jsonschema",
                                            json.dumps(LABEL_JSON_SCHEMA).encode())
        ep_sid = self._w.register_schema("easyinsert.EpisodeMeta", "jsonschema",
                                         json.dumps(EPISODE_JSON_SCHEMA).encode())
        tf_sid = pb_schema(FrameTransforms)
        cal_sid = pb_schema(CameraCalibration)
        self._ch_img = tuple(
            self._w.register_channel(t, "protobuf", img_sid, {"camera": name})
            for t, name in zip(TOPIC_IMAGES, meta.camera_names))
        self._ch_tcp = self._w.register_channel(TOPIC_TCP, "protobuf", pose_sid, {"frame": "world"})
        self._ch_goal = self._w.register_channel(TOPIC_GOAL, "protobuf", pose_sid, {"frame": "world"})
        self._ch_label = self._w.register_channel(TOPIC_LABEL, "json", label_sid)
        self._ch_ep = self._w.register_channel(TOPIC_EPISODE, "json", ep_sid)
        self._ch_tf = self._w.register_channel(TOPIC_TF, "protobuf", tf_sid)
        self._ch_outcome = self._w.register_channel(TOPIC_OUTCOME, "json", self._w.register_schema(
            "easyinsert.Outcome", "jsonschema", json.dumps(OUTCOME_JSON_SCHEMA).encode()))
        self._outcome_seq = 0
        self.outcome: str | None = None
        self._ch_cal = tuple(
            self._w.register_channel(t, "protobuf", cal_sid, {"camera": name})
            for t, name in zip(TOPIC_CALIBRATIONS, meta.camera_names))
        self._w.add_message(self._ch_ep, SIM_EPOCH_NS, meta.to_json().encode(), SIM_EPOCH_NS, 0)
        self._w.add_message(self._ch_goal, SIM_EPOCH_NS, _pose_msg(self._goal, SIM_EPOCH_NS), SIM_EPOCH_NS, 0)
        self._goal_seq = 1
        # viewer frames (format_version 2): fixed intrinsics once, the frame tree at start and per sample
        self._mounts = camera_mounts(meta)
        for cam in (0, 1):
            self._w.add_message(self._ch_cal[cam], SIM_EPOCH_NS, calibration_msg(meta, cam, SIM_EPOCH_NS),
                                SIM_EPOCH_NS, 0)
        self._w.add_message(self._ch_tf, SIM_EPOCH_NS, self._tf(SIM_EPOCH_NS), SIM_EPOCH_NS, 0)
        self._flush()

    # -- internals ------------------------------------------------------------------------
    def _tf(self, ns: int, T_world_tcp=None) -> bytes:
        return transforms_msg(ns, p_goal=self._goal, T_world_socket=self.meta.T_world_socket,
                                     mounts=self._mounts, T_world_tcp=T_world_tcp)

    def _flush(self) -> None:
        self._w.flush()  # finishes the chunk in progress and flushes the Python buffer
        if self._fsync:
            os.fsync(self._f.fileno())
        self.n_flushed = self.n_samples
        self._t_flush = self._last_t

    def _check_open(self) -> None:
        if self._closed:
            raise ValueError(f"EpisodeWriter for {self.path} is closed")

    # -- API ------------------------------------------------------------------------------
    def add(self, sample: Sample) -> None:
        """Append one sample. ``t_sim`` must strictly increase; images must be uint8
        (H, W, 3) RGB with (H, W) = meta.image_size, unless ``sample.jpegs`` is given."""
        self._check_open()
        t = float(sample.t_sim)
        if not math.isfinite(t) or t < 0:
            raise ValueError(f"Sample.t_sim must be finite and >= 0, got {sample.t_sim!r}")
        ns = t_to_ns(t)
        if self._last_t is not None and (t <= self._last_t or ns <= self._last_ns):
            raise ValueError(f"Sample.t_sim must strictly increase (by >= 1 ns): {t!r} after {self._last_t!r}")
        tcp = np.asarray(sample.T_world_tcp, dtype=np.float64).reshape(-1)
        if tcp.shape != (4,) or not np.all(np.isfinite(tcp)):
            raise ValueError(f"Sample.T_world_tcp must be 4 finite numbers (x, y, z, psi), got {sample.T_world_tcp!r}")
        if sample.jpegs is not None:
            jpegs = tuple(sample.jpegs)
            if len(jpegs) != 2 or not all(isinstance(j, (bytes, bytearray, memoryview)) and len(j) > 0 for j in jpegs):
                raise ValueError("Sample.jpegs must be a pair of non-empty JPEG byte strings")
            jpegs = tuple(bytes(j) for j in jpegs)
        else:
            if sample.images is None or len(sample.images) != 2:
                raise ValueError("Sample.images must be a pair (cam 0 'wrist_a', cam 1 'wrist_b')")
            h, w = self.meta.image_size
            for cam, img in enumerate(sample.images):
                img = np.asarray(img)
                if img.dtype != np.uint8 or img.shape != (h, w, 3):
                    raise ValueError(f"Sample.images[{cam}] must be uint8 ({h}, {w}, 3) RGB per "
                                     f"EpisodeMeta.image_size, got {img.dtype} {img.shape}")
            jpegs = tuple(encode_jpeg(np.asarray(img), self.jpeg_quality) for img in sample.images)
        seq = self.n_samples
        secs, nanos = divmod(ns, 10**9)
        for cam in (0, 1):
            m = CompressedImage(frame_id=self.meta.camera_names[cam], data=jpegs[cam], format="jpeg")
            m.timestamp.seconds, m.timestamp.nanos = secs, nanos
            self._w.add_message(self._ch_img[cam], ns, m.SerializeToString(), ns, seq)
        self._w.add_message(self._ch_tcp, ns, _pose_msg(tcp, ns), ns, seq)
        self._w.add_message(self._ch_tf, ns, self._tf(ns, tcp), ns, seq + 1)
        dp = ominus(self._goal, tcp, self.meta.symmetry)
        label = {"t_sim": t, "T_world_tcp": tcp.tolist(), "contact": bool(sample.contact), "delta_p": dp.tolist()}
        self._w.add_message(self._ch_label, ns, json.dumps(label).encode(), ns, seq)
        self.n_samples += 1
        self._last_t, self._last_ns = t, ns
        if self._t_flush is None:
            self._t_flush = t
        due_t = t - self._t_flush >= self.flush_every_s - 1e-9
        due_n = self.flush_every_n is not None and self.n_samples - self.n_flushed >= self.flush_every_n
        if due_t or due_n:
            self._flush()

    def set_goal(self, p_goal, t_sim: float | None = None) -> None:
        """Re-register the goal during the episode: writes a new ``/goal`` message (the
        last one wins for the whole episode when reading) and uses it for later /label
        ``delta_p``. p_goal: (4,) m / rad, world frame."""
        self._check_open()
        g = np.asarray(p_goal, dtype=np.float64).reshape(-1)
        if g.shape != (4,) or not np.all(np.isfinite(g)):
            raise ValueError(f"p_goal must be 4 finite numbers (x, y, z, psi), got {p_goal!r}")
        t = self._last_t if t_sim is None else float(t_sim)
        ns = max(self._goal_ns + 1, t_to_ns(t or 0.0))
        self._w.add_message(self._ch_goal, ns, _pose_msg(g, ns), ns, self._goal_seq)
        self._goal_seq += 1
        self._goal, self._goal_ns = g, ns
        self._flush()

    def set_outcome(self, outcome: str, note: str = "") -> None:
        """Label the episode "success" or "failure" (e.g. when a teleop episode ends): writes
        an ``/outcome`` message and an ``outcome`` metadata record, then flushes, so the
        label survives a crash. The last call wins."""
        self._check_open()
        outcome = check_outcome(outcome)
        if outcome is None:
            raise ValueError(f"outcome must be one of {OUTCOMES}, got None")
        ns = max(self._last_ns, SIM_EPOCH_NS) + 1
        t = (ns - SIM_EPOCH_NS) / 1e9
        body = {"outcome": outcome, "t_sim": t, "note": str(note)}
        self._w.add_message(self._ch_outcome, ns, json.dumps(body).encode(), ns, self._outcome_seq)
        self._outcome_seq += 1
        self._w.add_metadata(OUTCOME_METADATA_NAME, {"outcome": outcome, "note": str(note),
                                                     "set_unix": repr(time.time())})
        self.outcome = outcome
        self._flush()

    def close(self) -> Path:
        """Finish the MCAP (summary, footer), fsync, rename ``.partial`` -> ``.mcap``.
        Returns the final path. Idempotent."""
        if self._closed:
            return self.path
        self._closed = True
        try:
            self._w.finish()
            self._f.flush()
            os.fsync(self._f.fileno())
            if self.path.exists():
                raise FileExistsError(f"episode file appeared while writing: {self.path} "
                                      f"(data kept in {self.partial_path})")
            os.replace(self.partial_path, self.path)  # still holding the lock
            _fsync_dir(self.path.parent)
        finally:
            self._f.close()
        return self.path

    def discard(self) -> None:
        """Abandon the episode: close and delete the ``.partial`` file."""
        if self._closed:
            return
        self._closed = True
        self._f.close()
        try:
            self.partial_path.unlink()
        except FileNotFoundError:
            pass

    def __enter__(self) -> "EpisodeWriter":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        self.close()
