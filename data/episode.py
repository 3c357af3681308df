"""Episode files: one MCAP file per episode (format in docs/DATA_FORMAT.md).

- `EpisodeWriter` writes ``NAME.mcap.partial`` and, on `close()`, finishes the MCAP summary
  and renames it atomically to ``NAME.mcap``. While writing it finishes a chunk and hands it
  to the OS at least every ``flush_every_s`` of simulated time (default 1 s) or every
  ``flush_every_n`` samples, so a SIGKILL loses at most that much.
- `recover(dir)` turns crashed ``*.mcap.partial`` files into valid ``.mcap`` files (or
  quarantines them).
- `EpisodeReader` gives random access to samples: an offset table is built once by scanning
  the record headers (image payloads are skipped, never decoded); JPEGs are decoded with
  ``cv2.imdecode`` only when an image is asked for.

Frames / units: poses ``(x, y, z, psi)`` of the TCP in the world frame, m / rad; images
``(H, W, 3)`` uint8 RGB; ``t_sim`` in seconds of simulated time; MCAP log time is
``SIM_EPOCH_NS + round(t_sim * 1e9)`` ns.
"""
from __future__ import annotations

import fcntl
import json
import math
import mmap
import os
import struct
import time
from collections import OrderedDict
from dataclasses import dataclass, field
from io import BytesIO
from pathlib import Path
from typing import Iterator

import cv2
import numpy as np
from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
from foxglove_schemas_protobuf.PoseInFrame_pb2 import PoseInFrame
from mcap.records import Channel, Message, Metadata, Schema
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, IndexType
from mcap.writer import Writer as McapWriter
from mcap_protobuf.schema import build_file_descriptor_set

from sim.pose import ominus, wrap_angle

from .sample import EpisodeMeta, Sample

# --------------------------------------------------------------------------------------
# Constants of the format
# --------------------------------------------------------------------------------------
SIM_EPOCH_NS = 1_577_836_800 * 10**9  # 2020-01-01T00:00:00Z; log_time = epoch + t_sim
TOPIC_IMAGES = ("/wrist_a/image", "/wrist_b/image")  # cam 0, cam 1
TOPIC_TCP = "/tcp"
TOPIC_GOAL = "/goal"
TOPIC_LABEL = "/label"
TOPIC_EPISODE = "/episode"
SAMPLE_TOPICS = (TOPIC_IMAGES[0], TOPIC_IMAGES[1], TOPIC_TCP, TOPIC_LABEL)
METADATA_NAME = "episode"
LIBRARY = "easyinsert-studio data/episode.py"
PARTIAL_SUFFIX = ".partial"
RECOVERING_SUFFIX = ".recovering"
QUARANTINE_DIR = "quarantine"

LABEL_JSON_SCHEMA = {
    "title": "easyinsert.Label",
    "description": "Per-sample label data. Poses in the world frame, m / rad.",
    "type": "object",
    "properties": {
        "t_sim": {"type": "number", "description": "simulated time of capture, s"},
        "T_world_tcp": {"type": "array", "items": {"type": "number"}, "minItems": 4, "maxItems": 4,
                        "description": "measured TCP pose (x, y, z, psi), m / rad"},
        "contact": {"type": "boolean", "description": "the plug touches anything"},
        "delta_p": {"type": "array", "items": {"type": "number"}, "minItems": 4, "maxItems": 4,
                    "description": "p_goal ⊖ T_world_tcp with the goal at capture time, in the TCP yaw "
                                   "frame, m / rad (convenience; readers recompute it)"},
    },
    "required": ["t_sim", "T_world_tcp", "contact"],
}
EPISODE_JSON_SCHEMA = {
    "title": "easyinsert.EpisodeMeta",
    "description": "Episode metadata (data/sample.py EpisodeMeta.to_dict()).",
    "type": "object",
    "required": ["episode_id", "object_name", "symmetry", "kind", "p_goal", "hz", "image_size"],
}

_CODEC = {"": 0, "zstd": 1, "lz4": 2}

_OP_HEADER, _OP_FOOTER, _OP_SCHEMA, _OP_CHANNEL, _OP_MESSAGE, _OP_CHUNK = 1, 2, 3, 4, 5, 6
_OP_METADATA, _OP_DATA_END = 0x0C, 0x0F
_MAGIC = b"\x89MCAP0\r\n"


# --------------------------------------------------------------------------------------
# Small helpers
# --------------------------------------------------------------------------------------
def t_to_ns(t_sim: float) -> int:
    """Simulated time (s) -> MCAP log time (ns since the fixed SIM_EPOCH_NS)."""
    return SIM_EPOCH_NS + int(round(float(t_sim) * 1e9))


def ns_to_t(log_time: int) -> float:
    """MCAP log time (ns) -> simulated time (s)."""
    return (int(log_time) - SIM_EPOCH_NS) / 1e9


def encode_jpeg(rgb: np.ndarray, quality: int = 90) -> bytes:
    """(H, W, 3) uint8 RGB -> JPEG bytes (cv2, BGR order inside the codec)."""
    ok, buf = cv2.imencode(".jpg", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    if not ok:
        raise ValueError("JPEG encoding failed")
    return buf.tobytes()


def decode_jpeg(data: bytes) -> np.ndarray:
    """JPEG bytes -> (H, W, 3) uint8 RGB. Raises ValueError if the bytes do not decode."""
    img = cv2.imdecode(np.frombuffer(data, dtype=np.uint8), cv2.IMREAD_COLOR)
    if img is None:
        raise ValueError(f"image data ({len(data)} bytes) does not decode as JPEG")
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)


def _pose_msg(pose4, log_time: int) -> bytes:
    """(x, y, z, psi) -> serialized foxglove.PoseInFrame in frame "world"."""
    x, y, z, psi = (float(v) for v in pose4)
    m = PoseInFrame()
    m.timestamp.seconds, m.timestamp.nanos = divmod(int(log_time), 10**9)
    m.frame_id = "world"
    m.pose.position.x, m.pose.position.y, m.pose.position.z = x, y, z
    m.pose.orientation.z = math.sin(psi / 2.0)
    m.pose.orientation.w = math.cos(psi / 2.0)
    return m.SerializeToString()


def pose_from_msg(data: bytes) -> np.ndarray:
    """Serialized foxglove.PoseInFrame -> (4,) (x, y, z, psi), psi in (-pi, pi]."""
    m = PoseInFrame.FromString(data)
    q = m.pose.orientation
    psi = 2.0 * math.atan2(q.z, q.w) if (q.z or q.w) else 0.0
    return np.array([m.pose.position.x, m.pose.position.y, m.pose.position.z,
                     float(wrap_angle(psi, 1))])


def _pb_len_field(buf, pos: int, end: int, fieldno: int) -> tuple[int, int]:
    """Locate the first length-delimited protobuf field `fieldno` in buf[pos:end].

    Returns (absolute start, length) of its bytes; (-1, 0) if absent. Used to find the
    JPEG bytes inside a foxglove.CompressedImage without parsing or copying it.
    """
    while pos < end:
        tag = 0
        shift = 0
        while True:
            b = buf[pos]
            pos += 1
            tag |= (b & 0x7F) << shift
            shift += 7
            if b < 0x80:
                break
        wt = tag & 7
        if wt == 0:
            while buf[pos] & 0x80:
                pos += 1
            pos += 1
        elif wt == 1:
            pos += 8
        elif wt == 5:
            pos += 4
        elif wt == 2:
            ln = 0
            shift = 0
            while True:
                b = buf[pos]
                pos += 1
                ln |= (b & 0x7F) << shift
                shift += 7
                if b < 0x80:
                    break
            if tag >> 3 == fieldno:
                return pos, ln
            pos += ln
        else:
            return -1, 0
    return -1, 0


def _fsync_dir(path: Path) -> None:
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def _final_path(path) -> Path:
    p = Path(path)
    if p.name.endswith(PARTIAL_SUFFIX):
        p = p.with_name(p.name[: -len(PARTIAL_SUFFIX)])
    if not p.name.endswith(".mcap"):
        raise ValueError(f"episode path must end with .mcap, got {str(path)!r}")
    return p


def _metadata_record(meta: EpisodeMeta, **extra: str) -> dict[str, str]:
    """MCAP metadata record 'episode': the full meta JSON plus a few flat keys for tools."""
    d = {
        "meta": meta.to_json(),
        "episode_id": meta.episode_id,
        "object_name": meta.object_name,
        "kind": meta.kind,
        "split": meta.split,
        "symmetry": str(meta.symmetry),
        "hz": repr(meta.hz),
        "format_version": str(meta.to_dict()["format_version"]),
    }
    d.update({k: str(v) for k, v in extra.items()})
    return d


# --------------------------------------------------------------------------------------
# Writer
# --------------------------------------------------------------------------------------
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
        img_sid = self._w.register_schema(
            CompressedImage.DESCRIPTOR.full_name, "protobuf",
            build_file_descriptor_set(CompressedImage).SerializeToString())
        pose_sid = self._w.register_schema(
            PoseInFrame.DESCRIPTOR.full_name, "protobuf",
            build_file_descriptor_set(PoseInFrame).SerializeToString())
        label_sid = self._w.register_schema("easyinsert.Label", "jsonschema",
                                            json.dumps(LABEL_JSON_SCHEMA).encode())
        ep_sid = self._w.register_schema("easyinsert.EpisodeMeta", "jsonschema",
                                         json.dumps(EPISODE_JSON_SCHEMA).encode())
        self._ch_img = tuple(
            self._w.register_channel(t, "protobuf", img_sid, {"camera": name})
            for t, name in zip(TOPIC_IMAGES, meta.camera_names))
        self._ch_tcp = self._w.register_channel(TOPIC_TCP, "protobuf", pose_sid, {"frame": "world"})
        self._ch_goal = self._w.register_channel(TOPIC_GOAL, "protobuf", pose_sid, {"frame": "world"})
        self._ch_label = self._w.register_channel(TOPIC_LABEL, "json", label_sid)
        self._ch_ep = self._w.register_channel(TOPIC_EPISODE, "json", ep_sid)
        self._w.add_message(self._ch_ep, SIM_EPOCH_NS, meta.to_json().encode(), SIM_EPOCH_NS, 0)
        self._w.add_message(self._ch_goal, SIM_EPOCH_NS, _pose_msg(self._goal, SIM_EPOCH_NS), SIM_EPOCH_NS, 0)
        self._goal_seq = 1
        self._flush()

    # -- internals ------------------------------------------------------------------------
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


# --------------------------------------------------------------------------------------
# Scanning (shared by the reader, stats and the dataset)
# --------------------------------------------------------------------------------------
@dataclass
class _Scan:
    schemas: dict = field(default_factory=dict)     # id -> (name, encoding, data)
    channels: dict = field(default_factory=dict)    # id -> (topic, schema_id, encoding, metadata)
    metadata: dict = field(default_factory=dict)    # name -> dict (last wins)
    topics: dict = field(default_factory=dict)      # topic -> list[(log_time, chunk_id, off, len)]
    labels: list = field(default_factory=list)      # parsed /label JSON, in file order
    label_errors: int = 0
    episode_json: bytes | None = None
    goal_msgs: list = field(default_factory=list)   # [(log_time, bytes)]
    chunks: list = field(default_factory=list)      # compressed chunks: (abs records start, len, codec, usize)
    complete: bool = False                          # DataEnd/Footer reached
    stopped_at: int | None = None                   # offset where a truncated/garbled tail begins
    stop_reason: str = ""


def _rd_str(buf, pos: int) -> tuple[str, int]:
    (n,) = struct.unpack_from("<I", buf, pos)
    return bytes(buf[pos + 4: pos + 4 + n]).decode("utf-8"), pos + 4 + n


def _rd_map(buf, pos: int) -> tuple[dict, int]:
    (n,) = struct.unpack_from("<I", buf, pos)
    end = pos + 4 + n
    pos += 4
    out = {}
    while pos < end:
        k, pos = _rd_str(buf, pos)
        v, pos = _rd_str(buf, pos)
        out[k] = v
    return out, end


def _decompress(data: bytes, codec: int, usize: int) -> bytes:
    if codec == 1:
        import zstandard
        return zstandard.ZstdDecompressor().decompress(data, max_output_size=usize)
    if codec == 2:
        import lz4.frame
        return lz4.frame.decompress(data)
    return data


def _scan(buf) -> _Scan:
    """Walk MCAP records in ``buf`` (bytes or mmap) without decoding image payloads.

    Tolerates a truncated tail (a ``.partial`` file): parsing stops at the first record
    that does not fit, recording where in ``stopped_at``.
    """
    s = _Scan()
    n = len(buf)
    if n < 8 or bytes(buf[:8]) != _MAGIC:
        raise ValueError("not an MCAP file (bad magic)")
    ch_topic: dict[int, str] = {}
    unpack = struct.unpack_from

    def records(b, pos, end, chunk_id, base):
        # yields messages of one record region; base = absolute offset of b[0] (or -1)
        while pos + 9 <= end:
            op = b[pos]
            (ln,) = unpack("<Q", b, pos + 1)
            body = pos + 9
            rend = body + ln
            if rend > end:
                return pos
            if op == _OP_MESSAGE:
                cid, _seq, lt = unpack("<HIQ", b, body)
                topic = ch_topic.get(cid)
                if topic is not None:
                    p0 = body + 22
                    if topic in TOPIC_IMAGES:
                        d0, dl = _pb_len_field(b, p0, rend, 2)
                        if d0 < 0:
                            d0, dl = p0, 0
                        off = d0 + base if chunk_id < 0 else d0
                        s.topics.setdefault(topic, []).append((lt, chunk_id, off, dl))
                    else:
                        s.topics.setdefault(topic, []).append((lt, chunk_id, -1, 0))
                        if topic == TOPIC_LABEL:
                            try:
                                s.labels.append(json.loads(bytes(b[p0:rend])))
                            except ValueError:
                                s.labels.append(None)
                                s.label_errors += 1
                        elif topic == TOPIC_GOAL:
                            s.goal_msgs.append((lt, bytes(b[p0:rend])))
                        elif topic == TOPIC_EPISODE and s.episode_json is None:
                            s.episode_json = bytes(b[p0:rend])
            elif op == _OP_SCHEMA:
                (sid,) = unpack("<H", b, body)
                name, p = _rd_str(b, body + 2)
                enc, p = _rd_str(b, p)
                (dl,) = unpack("<I", b, p)
                s.schemas[sid] = (name, enc, bytes(b[p + 4: p + 4 + dl]))
            elif op == _OP_CHANNEL:
                cid, sid = unpack("<HH", b, body)
                topic, p = _rd_str(b, body + 4)
                enc, p = _rd_str(b, p)
                md, p = _rd_map(b, p)
                s.channels[cid] = (topic, sid, enc, md)
                ch_topic[cid] = topic
            pos = rend
        return pos

    pos = 8
    while True:
        if pos + 9 > n:
            if pos < n or not s.complete:
                s.stopped_at, s.stop_reason = pos, "no DataEnd/Footer (file not finished)"
            break
        op = buf[pos]
        (ln,) = unpack("<Q", buf, pos + 1)
        body = pos + 9
        end = body + ln
        if end > n or op == 0:
            s.stopped_at, s.stop_reason = pos, f"truncated or garbled record (opcode 0x{op:02x}) at byte {pos}"
            break
        try:
            if op == _OP_CHUNK:
                _st, _et, usize, _crc = unpack("<QQQI", buf, body)
                comp, p = _rd_str(buf, body + 28)
                (rl,) = unpack("<Q", buf, p)
                rs = p + 8
                if rs + rl > end:
                    raise ValueError("chunk records overflow the chunk")
                codec = _CODEC.get(comp)
                if codec is None:
                    raise ValueError(f"unsupported chunk compression {comp!r}")
                if codec == 0:
                    records(buf, rs, rs + rl, -1, 0)
                else:
                    data = _decompress(bytes(buf[rs: rs + rl]), codec, usize)
                    cid = len(s.chunks)
                    s.chunks.append((rs, rl, codec, usize))
                    records(data, 0, len(data), cid, 0)
            elif op in (_OP_MESSAGE, _OP_SCHEMA, _OP_CHANNEL):
                records(buf, pos, end, -1, 0)
            elif op == _OP_METADATA:
                name, p = _rd_str(buf, body)
                md, _ = _rd_map(buf, p)
                s.metadata[name] = md
            elif op == _OP_DATA_END:
                s.complete = True
                break
            elif op == _OP_FOOTER:
                s.complete = True
                break
        except (struct.error, ValueError, UnicodeDecodeError, IndexError) as e:
            s.stopped_at, s.stop_reason = pos, f"bad record at byte {pos}: {e}"
            break
        pos = end
    return s


# --------------------------------------------------------------------------------------
# The sample table (offsets + labels), cached by the index
# --------------------------------------------------------------------------------------
@dataclass
class SampleTable:
    """Everything needed to serve samples of one episode without rescanning it.

    Attributes (N samples, C compressed chunks):
        meta_json: EpisodeMeta JSON text.
        p_goal_file: (4,) goal in the file (last /goal message, else meta.p_goal), m / rad.
        t_sim: (N,) float64 s.   T_world_tcp: (N, 4) float64 m / rad.   contact: (N,) bool.
        log_time: (N,) int64 ns.
        img: (N, 2, 3) int64 per camera (chunk_id, offset, length) of the JPEG bytes:
            chunk_id -1 -> absolute file offset, else offset into decompressed chunk.
        chunks: (C, 4) int64 (records start, records length, codec 1=zstd 2=lz4, usize).
    """

    meta_json: str
    p_goal_file: np.ndarray
    t_sim: np.ndarray
    T_world_tcp: np.ndarray
    contact: np.ndarray
    log_time: np.ndarray
    img: np.ndarray
    chunks: np.ndarray

    def __len__(self) -> int:
        return int(self.t_sim.shape[0])

    def to_bytes(self) -> bytes:
        bio = BytesIO()
        np.savez(bio, meta_json=np.array(self.meta_json), p_goal_file=self.p_goal_file, t_sim=self.t_sim,
                 T_world_tcp=self.T_world_tcp, contact=self.contact, log_time=self.log_time,
                 img=self.img, chunks=self.chunks)
        return bio.getvalue()

    @classmethod
    def from_bytes(cls, b: bytes) -> "SampleTable":
        z = np.load(BytesIO(b), allow_pickle=False)
        return cls(meta_json=str(z["meta_json"]), **{k: z[k] for k in
                   ("p_goal_file", "t_sim", "T_world_tcp", "contact", "log_time", "img", "chunks")})


def _build_table(s: _Scan, meta: EpisodeMeta) -> SampleTable:
    idx = {t: {lt: i for i, (lt, *_rest) in enumerate(s.topics.get(t, []))} for t in SAMPLE_TOPICS[:3]}
    la = s.topics.get(TOPIC_LABEL, [])
    rows_t, rows_p, rows_c, rows_lt, rows_img = [], [], [], [], []
    ia_l, ib_l = s.topics.get(TOPIC_IMAGES[0], []), s.topics.get(TOPIC_IMAGES[1], [])
    for (lt, *_), lab in zip(la, s.labels):
        if lab is None:
            continue
        ia, ib = idx[TOPIC_IMAGES[0]].get(lt), idx[TOPIC_IMAGES[1]].get(lt)
        if ia is None or ib is None or lt not in idx[TOPIC_TCP]:
            continue
        try:
            tcp = [float(v) for v in lab["T_world_tcp"]]
            if len(tcp) != 4:
                continue
            rows_t.append(float(lab["t_sim"]))
            rows_p.append(tcp)
            rows_c.append(bool(lab["contact"]))
        except (KeyError, TypeError, ValueError):
            continue
        rows_lt.append(lt)
        rows_img.append((ia_l[ia][1:], ib_l[ib][1:]))
    goal = pose_from_msg(s.goal_msgs[-1][1]) if s.goal_msgs else np.asarray(meta.p_goal, dtype=np.float64)
    # prefer the exact meta goal when the last /goal is the initial one (quaternion round trip)
    if len(s.goal_msgs) <= 1:
        goal = np.asarray(meta.p_goal, dtype=np.float64)
    return SampleTable(
        meta_json=meta.to_json(),
        p_goal_file=np.asarray(goal, dtype=np.float64),
        t_sim=np.asarray(rows_t, dtype=np.float64).reshape(-1),
        T_world_tcp=np.asarray(rows_p, dtype=np.float64).reshape(-1, 4),
        contact=np.asarray(rows_c, dtype=bool).reshape(-1),
        log_time=np.asarray(rows_lt, dtype=np.int64).reshape(-1),
        img=np.asarray(rows_img, dtype=np.int64).reshape(-1, 2, 3),
        chunks=np.asarray(s.chunks, dtype=np.int64).reshape(-1, 4),
    )


def _meta_from_scan(s: _Scan, path) -> EpisodeMeta:
    err = None
    if s.episode_json is not None:
        try:
            return EpisodeMeta.from_json(s.episode_json)
        except ValueError as e:
            err = e
    md = s.metadata.get(METADATA_NAME)
    if md and "meta" in md:
        return EpisodeMeta.from_json(md["meta"])
    raise ValueError(f"{path}: no episode metadata (no /episode message and no 'episode' metadata record)"
                     + (f"; /episode was invalid: {err}" if err else ""))


class _ByteSource:
    """Lazily-opened read-only mmap of one file; serves JPEG byte ranges. Picklable
    (the mapping is dropped and reopened in the new process)."""

    def __init__(self, path: Path):
        self.path = Path(path)
        self._mm = None
        self._f = None
        self._pid = None
        self._cache: OrderedDict = OrderedDict()

    def _open(self):
        if self._mm is None or self._pid != os.getpid():
            self._f = open(self.path, "rb")
            try:
                self._mm = mmap.mmap(self._f.fileno(), 0, access=mmap.ACCESS_READ)
            except ValueError:  # empty file
                self._mm = b""
            self._pid = os.getpid()
            self._cache.clear()
        return self._mm

    def buffer(self):
        return self._open()

    def read(self, chunks: np.ndarray, loc) -> bytes:
        mm = self._open()
        cid, off, ln = int(loc[0]), int(loc[1]), int(loc[2])
        if cid < 0:
            return mm[off: off + ln]
        data = self._cache.get(cid)
        if data is None:
            rs, rl, codec, usize = (int(v) for v in chunks[cid])
            data = _decompress(bytes(mm[rs: rs + rl]), codec, usize)
            self._cache[cid] = data
            while len(self._cache) > 4:
                self._cache.popitem(last=False)
        else:
            self._cache.move_to_end(cid)
        return data[off: off + ln]

    def close(self):
        if self._mm is not None and not isinstance(self._mm, bytes):
            self._mm.close()
        if self._f is not None:
            self._f.close()
        self._mm = self._f = None
        self._cache.clear()

    def __getstate__(self):
        return {"path": self.path}

    def __setstate__(self, st):
        self.__init__(st["path"])


# --------------------------------------------------------------------------------------
# Reader
# --------------------------------------------------------------------------------------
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


# --------------------------------------------------------------------------------------
# Recovery
# --------------------------------------------------------------------------------------
@dataclass
class RecoveryReport:
    """What `recover` did with one ``.partial`` file.

    action: "recovered" | "quarantined" | "skipped".
    """

    partial: Path
    action: str
    samples_kept: int = 0
    output: Path | None = None
    detail: str = ""

    def __str__(self) -> str:
        out = f" -> {self.output}" if self.output else ""
        return f"{self.partial.name}: {self.action}, {self.samples_kept} samples kept{out}. {self.detail}".strip()


def _read_complete_records(path: Path):
    """Non-seeking read of every complete record (schemas, channels, messages, metadata).
    Returns (schemas, channels, messages, metadata, error-or-None)."""
    schemas: dict = {}
    channels: dict = {}
    messages: list = []
    metadata: list = []
    err = None
    size = path.stat().st_size
    with open(path, "rb") as f:
        try:
            for rec in StreamReader(f, validate_crcs=True, record_size_limit=max(size, 1)).records:
                if isinstance(rec, Schema):
                    schemas[rec.id] = rec
                elif isinstance(rec, Channel):
                    channels[rec.id] = rec
                elif isinstance(rec, Message):
                    messages.append(rec)
                elif isinstance(rec, Metadata):
                    metadata.append(rec)
        except Exception as e:  # truncated tail, garbage, bad CRC: keep what came before
            err = f"{type(e).__name__}: {e}" if str(e) else type(e).__name__
    return schemas, channels, messages, metadata, err


def _unique(path: Path) -> Path:
    if not path.exists():
        return path
    k = 1
    while True:
        p = path.with_name(f"{path.name}.{k}")
        if not p.exists():
            return p
        k += 1


def _locked(path: Path) -> bool:
    """True if a live EpisodeWriter holds the flock on this partial file."""
    try:
        with open(path, "rb") as f:
            try:
                fcntl.flock(f.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                return True
            except OSError:
                return False
            fcntl.flock(f.fileno(), fcntl.LOCK_UN)
    except FileNotFoundError:
        return True  # it just finished (renamed)
    return False


def _recover_one(partial: Path, root: Path) -> RecoveryReport:
    final = partial.with_name(partial.name[: -len(PARTIAL_SUFFIX)])
    if _locked(partial):
        return RecoveryReport(partial, "skipped", detail="locked by a live writer (or just finished)")
    if final.exists():
        return RecoveryReport(partial, "skipped", detail=f"{final.name} already exists; resolve by hand")

    def quarantine(why: str) -> RecoveryReport:
        qdir = root / QUARANTINE_DIR
        qdir.mkdir(exist_ok=True)
        dest = _unique(qdir / partial.name)
        os.replace(partial, dest)
        _fsync_dir(qdir)
        return RecoveryReport(partial, "quarantined", 0, dest, f"{why}; moved to {dest}")

    schemas, channels, messages, metadata, err = _read_complete_records(partial)
    tail = f" (read stopped: {err})" if err else ""
    topic = {cid: ch.topic for cid, ch in channels.items()}
    meta = None
    for m in messages:
        if topic.get(m.channel_id) == TOPIC_EPISODE:
            try:
                meta = EpisodeMeta.from_json(m.data)
                break
            except ValueError:
                pass
    if meta is None:
        for md in metadata:
            if md.name == METADATA_NAME and "meta" in md.metadata:
                try:
                    meta = EpisodeMeta.from_json(md.metadata["meta"])
                    break
                except ValueError:
                    pass
    if meta is None:
        return quarantine("nothing readable: no episode metadata" + tail)
    # a sample is complete when all 4 sample topics have a message at its log time
    by_topic: dict[str, set] = {t: set() for t in SAMPLE_TOPICS}
    for m in messages:
        t = topic.get(m.channel_id)
        if t in by_topic:
            by_topic[t].add(m.log_time)
    complete = set.intersection(*by_topic.values())
    dropped = len(set.union(*by_topic.values())) - len(complete)
    if not complete:
        return quarantine("nothing readable: no complete sample" + tail)

    tmp = final.with_name(final.name + RECOVERING_SUFFIX)
    with open(tmp, "wb") as f:
        w = McapWriter(f, compression=CompressionType.NONE, index_types=IndexType.ALL, chunk_size=4 << 20)
        w.start(profile="", library=LIBRARY + " (recover)")
        md_ep = next((md.metadata for md in metadata if md.name == METADATA_NAME), None) or _metadata_record(meta)
        md_ep = dict(md_ep)
        md_ep.update(recovered="true", recovered_samples=str(len(complete)), recovered_from=partial.name,
                     recovered_unix=repr(time.time()))
        w.add_metadata(METADATA_NAME, md_ep)
        for md in metadata:
            if md.name != METADATA_NAME:
                w.add_metadata(md.name, md.metadata)
        sid_map = {0: 0}
        for sid, sc in schemas.items():
            sid_map[sid] = w.register_schema(sc.name, sc.encoding, sc.data)
        cid_map = {}
        for cid, ch in channels.items():
            cid_map[cid] = w.register_channel(ch.topic, ch.message_encoding, sid_map.get(ch.schema_id, 0), ch.metadata)
        for m in messages:
            t = topic.get(m.channel_id)
            if m.channel_id not in cid_map or (t in by_topic and m.log_time not in complete):
                continue
            w.add_message(cid_map[m.channel_id], m.log_time, m.data, m.publish_time, m.sequence)
        w.finish()
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, final)
    _fsync_dir(final.parent)
    partial.unlink()
    _fsync_dir(final.parent)
    detail = f"rewrote {len(complete)} complete samples"
    if dropped:
        detail += f", dropped {dropped} incomplete"
    return RecoveryReport(partial, "recovered", len(complete), final, detail + tail)


def recover(dir) -> list[RecoveryReport]:
    """Recover every ``*.mcap.partial`` under ``dir`` (recursively; skips ``.trash`` and
    ``quarantine``).

    For each: read every complete record with the non-seeking `mcap` StreamReader, keep the
    samples whose 4 messages (both images, /tcp, /label) all survived, write a valid MCAP
    with metadata ``recovered=true`` / ``recovered_samples=N`` to a temp file, fsync,
    rename to ``NAME.mcap`` and delete the partial. Files with nothing readable are moved
    to ``dir/quarantine/``. Partials locked by a live writer are skipped.
    Returns one `RecoveryReport` per partial file.
    """
    root = Path(dir)
    if not root.exists():
        raise ValueError(f"dataset path does not exist: {root}")
    if not root.is_dir():
        raise ValueError(f"dataset path is not a directory: {root}")
    reports = []
    for p in sorted(root.rglob("*" + RECOVERING_SUFFIX)):
        if not _skip(p, root):
            p.unlink()  # an interrupted earlier recovery; the partial is still there
    for p in sorted(root.rglob("*.mcap" + PARTIAL_SUFFIX)):
        if _skip(p, root) or not p.is_file():
            continue
        reports.append(_recover_one(p, root))
    return reports


def _skip(p: Path, root: Path) -> bool:
    rel = p.relative_to(root).parts[:-1]
    return any(part.startswith(".") or part == QUARANTINE_DIR for part in rel)
