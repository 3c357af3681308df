"""Scanning an episode file's records without decoding image payloads, into the
`SampleTable` (offsets + labels) that the reader serves from and the index caches."""
from __future__ import annotations

import json
import mmap
import os
import struct
from collections import OrderedDict
from dataclasses import dataclass, field
from io import BytesIO
from pathlib import Path

import numpy as np

from ..sample import EpisodeMeta
from .format import (_CODEC, _MAGIC, _OP_CHANNEL, _OP_CHUNK, _OP_DATA_END, _OP_FOOTER, _OP_MESSAGE,
                     _OP_METADATA, _OP_SCHEMA, METADATA_NAME, SAMPLE_TOPICS, TOPIC_EPISODE, TOPIC_GOAL,
                     TOPIC_IMAGES, TOPIC_LABEL, TOPIC_OUTCOME, TOPIC_TCP, _pb_len_field, check_outcome,
                     pose_from_msg)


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
    outcome: str | None = None                      # last valid /outcome label (format_version >= 2)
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
                        elif topic == TOPIC_OUTCOME:
                            try:
                                s.outcome = check_outcome(json.loads(bytes(b[p0:rend])).get("outcome")) or s.outcome
                            except (ValueError, AttributeError):
                                pass  # a bad label is no label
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
        outcome: the file's success / failure label ("" when none; tables cached before
            format_version 2 have none).
    """

    meta_json: str
    p_goal_file: np.ndarray
    t_sim: np.ndarray
    T_world_tcp: np.ndarray
    contact: np.ndarray
    log_time: np.ndarray
    img: np.ndarray
    chunks: np.ndarray
    outcome: str = ""

    def __len__(self) -> int:
        return int(self.t_sim.shape[0])

    def to_bytes(self) -> bytes:
        bio = BytesIO()
        np.savez(bio, meta_json=np.array(self.meta_json), p_goal_file=self.p_goal_file, t_sim=self.t_sim,
                 T_world_tcp=self.T_world_tcp, contact=self.contact, log_time=self.log_time,
                 img=self.img, chunks=self.chunks, outcome=np.array(self.outcome))
        return bio.getvalue()

    @classmethod
    def from_bytes(cls, b: bytes) -> "SampleTable":
        z = np.load(BytesIO(b), allow_pickle=False)
        return cls(meta_json=str(z["meta_json"]), outcome=str(z["outcome"]) if "outcome" in z.files else "",
                   **{k: z[k] for k in ("p_goal_file", "t_sim", "T_world_tcp", "contact", "log_time", "img",
                                        "chunks")})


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
        outcome=s.outcome or "",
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
