"""`recover(dir)`: crashed ``*.mcap.partial`` files become valid ``.mcap`` files (or are
quarantined), keeping every complete sample that reached the disk."""
from __future__ import annotations

import fcntl
import os
import time
from dataclasses import dataclass
from pathlib import Path

from mcap.records import Channel, Message, Metadata, Schema
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, IndexType
from mcap.writer import Writer as McapWriter

from ..sample import EpisodeMeta
from .format import (LIBRARY, METADATA_NAME, PARTIAL_SUFFIX, QUARANTINE_DIR, RECOVERING_SUFFIX,
                     SAMPLE_TOPICS, TOPIC_EPISODE, TOPIC_TF, _fsync_dir, _metadata_record)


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
    incomplete = set.union(*by_topic.values()) - complete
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
            # per-sample messages (the 4 sample topics, /tf) of an incomplete sample are dropped
            if m.channel_id not in cid_map or ((t in by_topic or t == TOPIC_TF) and m.log_time in incomplete):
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
