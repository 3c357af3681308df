"""SQLite index of the episodes under a dataset directory (``DIR/index.sqlite``, WAL mode).

The index is a cache plus the user's edits; the MCAP files stay the truth for samples:

- `DatasetIndex.refresh()` scans ``DIR`` recursively for ``*.mcap`` (skipping ``.trash/``,
  ``quarantine/`` and dot-dirs), adds new files, rescans changed ones (size / mtime) and drops
  removed ones. Each row caches the episode's `SampleTable` (offsets + labels), so opening
  a dataset never rescans unchanged files.
- Edits that live only in the index: tags (beyond the file's own ``meta.tags``; every tag
  edit is one batch that `undo_tags()` reverts, the last `TAG_UNDO_KEEP` are kept), soft
  delete (file moved to ``DIR/.trash/``, restorable), a goal override per episode
  (re-registration: labels are recomputed from the new goal; files are not rewritten), and
  a success / failure label override (the file's own label, format_version 2, is the default).

Schema migrations keep old index files working: version 1 (no outcome) is upgraded in place
on open (columns added, every row marked for one rescan).

Episode ids are the uuid hex of `EpisodeMeta.episode_id`; a moved/renamed file keeps its
tags and overrides.
"""
from __future__ import annotations

import json
import os
import sqlite3
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .episode import OUTCOMES, QUARANTINE_DIR, EpisodeReader, SampleTable, check_outcome

INDEX_NAME = "index.sqlite"
TRASH_DIR = ".trash"
SCHEMA_VERSION = 2
#: `episodes(outcome=...)` value selecting episodes without a label.
UNLABELLED = "unlabelled"
#: how many tag-edit batches `DatasetIndex.undo_tags` can walk back
TAG_UNDO_KEEP = 50

_SCHEMA = """
CREATE TABLE IF NOT EXISTS info(key TEXT PRIMARY KEY, value TEXT);
CREATE TABLE IF NOT EXISTS episodes(
    episode_id TEXT PRIMARY KEY,
    relpath TEXT NOT NULL UNIQUE,      -- current location relative to DIR (in .trash when deleted)
    orig_relpath TEXT NOT NULL,        -- where restore() puts it back
    object TEXT NOT NULL, kind TEXT NOT NULL, split TEXT NOT NULL,
    symmetry INTEGER NOT NULL, hz REAL NOT NULL,
    samples INTEGER NOT NULL, duration REAL NOT NULL,
    p_goal TEXT NOT NULL,              -- JSON (4,) goal recorded in the file, m / rad
    created REAL NOT NULL,
    size INTEGER NOT NULL, mtime_ns INTEGER NOT NULL,
    complete INTEGER NOT NULL, recovered INTEGER NOT NULL,
    deleted REAL,                      -- unix time of soft delete, NULL if live
    delete_batch INTEGER,
    sample_table BLOB NOT NULL,
    outcome TEXT                       -- the file's success / failure label (v2), NULL if none
);
CREATE TABLE IF NOT EXISTS tags(
    episode_id TEXT NOT NULL, tag TEXT NOT NULL, source TEXT NOT NULL,   -- 'file' | 'user'
    PRIMARY KEY(episode_id, tag));
CREATE TABLE IF NOT EXISTS tags_removed(episode_id TEXT NOT NULL, tag TEXT NOT NULL,
    PRIMARY KEY(episode_id, tag));
CREATE TABLE IF NOT EXISTS goal_overrides(
    episode_id TEXT PRIMARY KEY, p_goal TEXT NOT NULL, note TEXT, set_unix REAL NOT NULL);
CREATE TABLE IF NOT EXISTS outcome_overrides(   -- outcome NULL: the user cleared the file's label
    episode_id TEXT PRIMARY KEY, outcome TEXT, note TEXT, set_unix REAL NOT NULL);
CREATE TABLE IF NOT EXISTS tag_undo(     -- each tag edit's previous state, for undo_tags()
    batch INTEGER NOT NULL, episode_id TEXT NOT NULL, tag TEXT NOT NULL,
    source TEXT,                       -- the tag's source before the edit ('file' | 'user'), NULL: absent
    removed INTEGER NOT NULL,          -- it was in tags_removed before the edit
    note TEXT, set_unix REAL NOT NULL,
    PRIMARY KEY(batch, episode_id, tag));
CREATE INDEX IF NOT EXISTS episodes_object ON episodes(object);
CREATE INDEX IF NOT EXISTS tags_tag ON tags(tag);
"""


def check_dataset_dir(root) -> Path:
    """Validate a dataset directory path; returns it as a Path. ValueError naming the problem."""
    if root is None or str(root) == "":
        raise ValueError("dataset path is empty")
    p = Path(root).expanduser()
    if not p.exists():
        raise ValueError(f"dataset path does not exist: {p}")
    if not p.is_dir():
        raise ValueError(f"dataset path is a file, not a directory: {p}")
    return p


def iter_episode_files(root: Path, pattern: str = "*.mcap") -> list[Path]:
    """Episode files under root, recursively, skipping dot-dirs (.trash) and quarantine/."""
    out = []
    for dirpath, dirnames, filenames in os.walk(root):
        dirnames[:] = sorted(d for d in dirnames if not d.startswith(".") and d != QUARANTINE_DIR)
        for fn in sorted(filenames):
            if Path(fn).match(pattern):
                out.append(Path(dirpath) / fn)
    return out


@dataclass
class EpisodeRow:
    """One indexed episode.

    p_goal is the effective goal (override if set, else the file's), (4,) m / rad world.
    """

    episode_id: str
    path: Path
    relpath: str
    object: str
    kind: str
    split: str
    symmetry: int
    hz: float
    samples: int
    duration: float
    p_goal: np.ndarray
    p_goal_file: np.ndarray
    goal_override: np.ndarray | None
    tags: list[str]
    created: float
    complete: bool
    recovered: bool
    deleted: bool
    outcome: str | None = None        # effective label: "success" | "failure" | None
    outcome_file: str | None = None   # the label recorded in the file


@dataclass
class RefreshReport:
    """What `DatasetIndex.refresh` found. Lists hold relative paths."""

    root: Path
    added: list[str] = field(default_factory=list)
    changed: list[str] = field(default_factory=list)
    removed: list[str] = field(default_factory=list)
    moved: list[str] = field(default_factory=list)
    unchanged: int = 0
    partials: list[str] = field(default_factory=list)
    problems: list[str] = field(default_factory=list)
    episodes: int = 0

    @property
    def empty(self) -> bool:
        return self.episodes == 0

    def __str__(self) -> str:
        s = (f"{self.root}: {self.episodes} episodes (+{len(self.added)} new, {len(self.changed)} changed, "
             f"{len(self.moved)} moved, -{len(self.removed)} removed)")
        if self.empty:
            s += " — empty dataset"
        if self.partials:
            s += f"; {len(self.partials)} .partial files (run recover)"
        if self.problems:
            s += f"; problems: {'; '.join(self.problems)}"
        return s


def _ids(ids) -> list[str]:
    if isinstance(ids, str):
        return [ids]
    out = list(ids)
    if not all(isinstance(i, str) for i in out):
        raise ValueError(f"episode ids must be strings, got {out!r}")
    return out


def _strs(v) -> list[str] | None:
    if v is None:
        return None
    return [v] if isinstance(v, str) else list(v)


class DatasetIndex:
    """The index of one dataset directory.

    Args:
        root: dataset directory (must exist and be a directory).
        refresh: scan the directory now (default True).

    Not picklable / not shared across processes: open one per process (WAL allows
    concurrent readers and one writer; a busy timeout of 30 s is set).
    """

    def __init__(self, root, refresh: bool = True):
        self.root = check_dataset_dir(root)
        self.db_path = self.root / INDEX_NAME
        self._db = sqlite3.connect(self.db_path, timeout=30.0, isolation_level=None)
        self._db.execute("PRAGMA journal_mode=WAL")
        self._db.execute("PRAGMA synchronous=NORMAL")
        self._db.executescript(_SCHEMA)
        row = self._db.execute("SELECT value FROM info WHERE key='schema_version'").fetchone()
        if row is None:
            self._db.execute("INSERT INTO info VALUES('schema_version', ?)", (str(SCHEMA_VERSION),))
        elif int(row[0]) < SCHEMA_VERSION:
            self._migrate(int(row[0]))
        elif int(row[0]) != SCHEMA_VERSION:
            raise ValueError(f"{self.db_path}: index schema version {row[0]} is newer than this code's "
                             f"{SCHEMA_VERSION}; update the code (or delete the file to rebuild it)")
        self.last_report: RefreshReport | None = None
        if refresh:
            self.refresh()

    def _migrate(self, old: int) -> None:
        """Upgrade an index written by older code, in one transaction."""
        db = self._db
        db.execute("BEGIN IMMEDIATE")
        try:
            if old < 2:
                cols = {r[1] for r in db.execute("PRAGMA table_info(episodes)")}
                if "outcome" not in cols:
                    db.execute("ALTER TABLE episodes ADD COLUMN outcome TEXT")
                # v1 rows never read the file's label: rescan each once (size -1 never matches)
                db.execute("UPDATE episodes SET size=-1 WHERE deleted IS NULL")
            db.execute("UPDATE info SET value=? WHERE key='schema_version'", (str(SCHEMA_VERSION),))
            db.execute("COMMIT")
        except BaseException:
            db.execute("ROLLBACK")
            raise

    # -- lifecycle ------------------------------------------------------------------------
    def close(self) -> None:
        self._db.close()

    def __enter__(self) -> "DatasetIndex":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __getstate__(self):
        raise TypeError("DatasetIndex holds an SQLite connection and cannot be pickled; open one per process")

    # -- scanning -------------------------------------------------------------------------
    def refresh(self) -> RefreshReport:
        """Bring the index in line with the files: new, changed, moved, removed."""
        rep = RefreshReport(self.root)
        files = {}
        for p in iter_episode_files(self.root):
            st = p.stat()
            files[p.relative_to(self.root).as_posix()] = (st.st_size, st.st_mtime_ns)
        rep.partials = [p.relative_to(self.root).as_posix()
                        for p in iter_episode_files(self.root, "*.mcap.partial")]
        db = self._db
        rows = {r[1]: r for r in db.execute(
            "SELECT episode_id, relpath, size, mtime_ns FROM episodes WHERE deleted IS NULL")}
        by_id = {r[0]: r[1] for r in db.execute("SELECT episode_id, relpath FROM episodes")}
        scanned = {}  # read changed/new files before taking the write lock
        for rel, (size, mtime) in files.items():
            old = rows.get(rel)
            if old is not None and old[2] == size and old[3] == mtime:
                rep.unchanged += 1
                continue
            try:
                with EpisodeReader(self.root / rel) as r:
                    scanned[rel] = (r.table, r.meta, r.complete, r.recovered, r.outcome)
            except (ValueError, OSError) as e:
                scanned[rel] = e
        db.execute("BEGIN IMMEDIATE")
        try:
            for rel, res in scanned.items():
                size, mtime = files[rel]
                old = rows.get(rel)
                if isinstance(res, Exception):
                    rep.problems.append(f"{rel}: unreadable ({res})")
                    if old is not None:
                        db.execute("DELETE FROM episodes WHERE relpath=?", (rel,))
                    continue
                table, meta, complete, recovered, outcome = res
                eid = meta.episode_id
                other = by_id.get(eid)
                if other is not None and other != rel:
                    if other in files or other.startswith(TRASH_DIR + "/"):
                        rep.problems.append(f"{rel}: duplicate episode_id {eid} (also {other}); skipped")
                        continue
                    rep.moved.append(rel)
                    db.execute("DELETE FROM episodes WHERE episode_id=?", (eid,))
                elif old is not None and old[0] != eid:
                    db.execute("DELETE FROM episodes WHERE relpath=?", (rel,))
                    rep.changed.append(rel)
                elif old is not None:
                    rep.changed.append(rel)
                else:
                    rep.added.append(rel)
                n = len(table)
                dur = float(table.t_sim[-1] - table.t_sim[0]) if n > 1 else 0.0
                db.execute(
                    "INSERT OR REPLACE INTO episodes(episode_id, relpath, orig_relpath, object, kind, split, "
                    "symmetry, hz, samples, duration, p_goal, created, size, mtime_ns, complete, recovered, "
                    "deleted, delete_batch, sample_table, outcome) "
                    "VALUES(?,?,?,?,?,?,?,?,?,?,?,?,?,?,?,?,NULL,NULL,?,?)",
                    (eid, rel, rel, meta.object_name, meta.kind, meta.split, meta.symmetry, meta.hz, n, dur,
                     json.dumps(table.p_goal_file.tolist()), meta.created_unix, size, mtime, int(complete),
                     int(recovered), table.to_bytes(), outcome))
                by_id[eid] = rel
                db.execute("DELETE FROM tags WHERE episode_id=? AND source='file'", (eid,))
                for t in meta.tags:
                    db.execute("INSERT OR IGNORE INTO tags SELECT ?, ?, 'file' WHERE NOT EXISTS "
                               "(SELECT 1 FROM tags_removed WHERE episode_id=? AND tag=?)", (eid, t, eid, t))
            for rel, r in rows.items():
                if rel not in files and by_id.get(r[0]) == rel:
                    db.execute("DELETE FROM episodes WHERE relpath=?", (rel,))
                    rep.removed.append(rel)
            for eid, rel in db.execute("SELECT episode_id, relpath FROM episodes WHERE deleted IS NOT NULL").fetchall():
                if not (self.root / rel).exists():
                    db.execute("DELETE FROM episodes WHERE episode_id=?", (eid,))
                    rep.problems.append(f"{rel}: trashed file is gone; dropped from the index")
            db.execute("COMMIT")
        except BaseException:
            db.execute("ROLLBACK")
            raise
        rep.episodes = db.execute("SELECT COUNT(*) FROM episodes WHERE deleted IS NULL").fetchone()[0]
        self.last_report = rep
        return rep

    # -- queries --------------------------------------------------------------------------
    def _row(self, r) -> EpisodeRow:
        (eid, relpath, obj, kind, split, sym, hz, samples, dur, goal, created, complete, recovered,
         deleted, override, outcome_file, has_oo, outcome_over) = r
        g_file = np.asarray(json.loads(goal), dtype=np.float64)
        g_over = None if override is None else np.asarray(json.loads(override), dtype=np.float64)
        tags = [t for (t,) in self._db.execute("SELECT tag FROM tags WHERE episode_id=? ORDER BY tag", (eid,))]
        return EpisodeRow(eid, self.root / relpath, relpath, obj, kind, split, int(sym), float(hz), int(samples),
                          float(dur), g_file if g_over is None else g_over, g_file, g_over, tags, float(created),
                          bool(complete), bool(recovered), deleted is not None,
                          outcome_over if has_oo else outcome_file, outcome_file)

    _COLS = ("e.episode_id, e.relpath, e.object, e.kind, e.split, e.symmetry, e.hz, e.samples, e.duration, "
             "e.p_goal, e.created, e.complete, e.recovered, e.deleted, g.p_goal, e.outcome, "
             "o.episode_id IS NOT NULL, o.outcome")
    _FROM = ("episodes e LEFT JOIN goal_overrides g ON g.episode_id=e.episode_id "
             "LEFT JOIN outcome_overrides o ON o.episode_id=e.episode_id")
    #: SQL of the effective outcome (override, else the file's)
    _OUTCOME = "(CASE WHEN o.episode_id IS NOT NULL THEN o.outcome ELSE e.outcome END)"

    def episodes(self, *, object=None, kind=None, split=None, tag=None, outcome=None,
                 include_deleted: bool = False, deleted_only: bool = False) -> list[EpisodeRow]:
        """Rows matching every given filter, oldest first.

        object / kind / split: a value or a list of values (any of them).
        tag: a tag or a list of tags (the episode must carry all of them).
        outcome: "success" | "failure" | "unlabelled" (effective label), or a list of them.
        """
        where, args = [], []
        for col, v in (("object", object), ("kind", kind), ("split", split)):
            vs = _strs(v)
            if vs is not None:
                where.append(f"e.{col} IN ({','.join('?' * len(vs))})")
                args += vs
        for t in _strs(tag) or []:
            where.append("EXISTS (SELECT 1 FROM tags t WHERE t.episode_id=e.episode_id AND t.tag=?)")
            args.append(t)
        outs = _strs(outcome)
        if outs is not None:
            bad = [o for o in outs if o not in OUTCOMES + (UNLABELLED,)]
            if bad:
                raise ValueError(f"outcome filter must be among {OUTCOMES + (UNLABELLED,)}, got {bad}")
            conds = [f"{self._OUTCOME} IS NULL" if o == UNLABELLED else f"{self._OUTCOME}=?" for o in outs]
            args += [o for o in outs if o != UNLABELLED]
            where.append("(" + " OR ".join(conds) + ")")
        if deleted_only:
            where.append("e.deleted IS NOT NULL")
        elif not include_deleted:
            where.append("e.deleted IS NULL")
        sql = (f"SELECT {self._COLS} FROM {self._FROM}"
               + (" WHERE " + " AND ".join(where) if where else "") + " ORDER BY e.created, e.relpath")
        return [self._row(r) for r in self._db.execute(sql, args).fetchall()]

    def get(self, episode_id: str) -> EpisodeRow:
        """The row of one episode (deleted ones included). ValueError if unknown."""
        r = self._db.execute(f"SELECT {self._COLS} FROM {self._FROM} WHERE e.episode_id=?",
                             (episode_id,)).fetchone()
        if r is None:
            raise ValueError(f"unknown episode id {episode_id!r} in {self.db_path}")
        return self._row(r)

    def __len__(self) -> int:
        return self._db.execute("SELECT COUNT(*) FROM episodes WHERE deleted IS NULL").fetchone()[0]

    def table(self, episode_id: str) -> SampleTable:
        """The cached `SampleTable` of an episode (no file access)."""
        r = self._db.execute("SELECT sample_table FROM episodes WHERE episode_id=?", (episode_id,)).fetchone()
        if r is None:
            raise ValueError(f"unknown episode id {episode_id!r} in {self.db_path}")
        return SampleTable.from_bytes(r[0])

    def reader(self, episode_id: str) -> EpisodeReader:
        """An `EpisodeReader` on the episode with its effective (override) goal."""
        row = self.get(episode_id)
        return EpisodeReader(row.path, p_goal=row.p_goal, table=self.table(episode_id))

    def summary(self) -> dict:
        """{"episodes", "samples", "by_kind": {kind: samples}, "by_object": {object: samples},
        "by_outcome": {"success" | "failure" | "unlabelled": episodes}}."""
        q = "SELECT {0}, SUM(samples) FROM episodes WHERE deleted IS NULL GROUP BY {0}"
        n, s = self._db.execute("SELECT COUNT(*), COALESCE(SUM(samples),0) FROM episodes "
                                "WHERE deleted IS NULL").fetchone()
        outcomes = dict(self._db.execute(
            f"SELECT COALESCE({self._OUTCOME}, '{UNLABELLED}'), COUNT(*) FROM {self._FROM} "
            f"WHERE e.deleted IS NULL GROUP BY 1").fetchall())
        return {"episodes": n, "samples": s,
                "by_kind": dict(self._db.execute(q.format("kind")).fetchall()),
                "by_object": dict(self._db.execute(q.format("object")).fetchall()),
                "by_outcome": {k: outcomes.get(k, 0) for k in (*OUTCOMES, UNLABELLED)}}

    def _require(self, ids: list[str], *, live: bool | None = None) -> None:
        for eid in ids:
            r = self._db.execute("SELECT deleted FROM episodes WHERE episode_id=?", (eid,)).fetchone()
            if r is None:
                raise ValueError(f"unknown episode id {eid!r} in {self.db_path}")
            if live is True and r[0] is not None:
                raise ValueError(f"episode {eid} is deleted (in {TRASH_DIR}); restore it first")
            if live is False and r[0] is None:
                raise ValueError(f"episode {eid} is not deleted")

    # -- tags -----------------------------------------------------------------------------
    def tag(self, ids, *tags: str, note: str = "") -> int:
        """Add tags to episodes. ids: one id or a list. Returns the undo batch (`undo_tags`)."""
        return self.edit_tags(ids, add=tags, note=note)

    def untag(self, ids, *tags: str, note: str = "") -> int:
        """Remove tags (also the file's own tags: remembered so a rescan keeps them off).
        Returns the undo batch (`undo_tags`)."""
        return self.edit_tags(ids, remove=tags, note=note)

    def edit_tags(self, ids, add=(), remove=(), note: str = "") -> int:
        """Add and remove tags of episodes in one transaction, recorded as one undo batch
        (each (episode, tag)'s previous state). Returns the batch number for `undo_tags`."""
        ids = _ids(ids)
        add, remove = ([v] if isinstance(v, str) else v for v in (add, remove))
        add = self._check_tags(add) if add else []
        remove = self._check_tags(remove) if remove else []
        if not add and not remove:
            raise ValueError("no tag given")
        both = sorted(set(add) & set(remove))
        if both:
            raise ValueError(f"tags both added and removed: {both}")
        self._require(ids)
        db = self._db
        with db:
            db.execute("BEGIN")
            batch = db.execute("SELECT COALESCE(MAX(batch), 0) + 1 FROM tag_undo").fetchone()[0]
            now = time.time()
            for eid in ids:
                for tags, sqls in ((add, self._TAG_ADD), (remove, self._TAG_REMOVE)):
                    for t in tags:
                        src = db.execute("SELECT source FROM tags WHERE episode_id=? AND tag=?", (eid, t)).fetchone()
                        rem = db.execute("SELECT 1 FROM tags_removed WHERE episode_id=? AND tag=?", (eid, t)).fetchone()
                        db.execute("INSERT OR IGNORE INTO tag_undo VALUES(?,?,?,?,?,?,?)",
                                   (batch, eid, t, None if src is None else src[0], int(rem is not None), str(note), now))
                        for sql in sqls:
                            db.execute(sql, (eid, t))
            db.execute("DELETE FROM tag_undo WHERE batch <= ?", (batch - TAG_UNDO_KEEP,))
        return int(batch)

    _TAG_ADD = ("INSERT OR IGNORE INTO tags VALUES(?,?,'user')", "DELETE FROM tags_removed WHERE episode_id=? AND tag=?")
    _TAG_REMOVE = ("DELETE FROM tags WHERE episode_id=? AND tag=?", "INSERT OR IGNORE INTO tags_removed VALUES(?,?)")

    def undo_tags(self) -> dict:
        """Revert the most recent tag edit (`tag` / `untag` / `edit_tags` batch): every
        (episode, tag) it touched back to its state before. Returns {"batch", "episodes",
        "note"} ({} when there is nothing to undo)."""
        db = self._db
        with db:
            db.execute("BEGIN")
            b = db.execute("SELECT MAX(batch) FROM tag_undo").fetchone()[0]
            if b is None:
                return {}
            rows = db.execute("SELECT episode_id, tag, source, removed, note FROM tag_undo WHERE batch=? "
                              "ORDER BY rowid", (b,)).fetchall()
            for eid, t, src, removed, _ in rows:
                db.execute("DELETE FROM tags WHERE episode_id=? AND tag=?", (eid, t))
                db.execute("DELETE FROM tags_removed WHERE episode_id=? AND tag=?", (eid, t))
                if db.execute("SELECT 1 FROM episodes WHERE episode_id=?", (eid,)).fetchone() is None:
                    continue                   # purged since: nothing to restore
                if src is not None:
                    db.execute("INSERT INTO tags VALUES(?,?,?)", (eid, t, src))
                if removed:
                    db.execute("INSERT INTO tags_removed VALUES(?,?)", (eid, t))
            db.execute("DELETE FROM tag_undo WHERE batch=?", (b,))
        return {"batch": int(b), "episodes": list(dict.fromkeys(r[0] for r in rows)), "note": rows[0][4] if rows else ""}

    @staticmethod
    def _check_tags(tags) -> list[str]:
        if not tags:
            raise ValueError("no tag given")
        out = []
        for t in tags:
            if not isinstance(t, str) or not t.strip():
                raise ValueError(f"tag must be a non-empty string, got {t!r}")
            out.append(t.strip())
        return out

    # -- soft delete ----------------------------------------------------------------------
    def delete(self, ids) -> list[str]:
        """Soft-delete: move the files to ``DIR/.trash/<relpath>``; `undo()` / `restore()`
        bring them back. Returns the ids."""
        ids = _ids(ids)
        self._require(ids, live=True)
        batch = (self._db.execute("SELECT COALESCE(MAX(delete_batch), 0) FROM episodes").fetchone()[0]) + 1
        now = time.time()
        for eid in ids:
            rel = self._db.execute("SELECT relpath FROM episodes WHERE episode_id=?", (eid,)).fetchone()[0]
            src = self.root / rel
            dst_rel = f"{TRASH_DIR}/{rel}"
            dst = self.root / dst_rel
            if dst.exists():
                dst_rel = f"{TRASH_DIR}/{rel}.{int(now * 1000)}"
                dst = self.root / dst_rel
            dst.parent.mkdir(parents=True, exist_ok=True)
            if not src.exists():
                raise ValueError(f"cannot delete {eid}: file {src} is missing (refresh the index)")
            os.replace(src, dst)
            with self._db:
                self._db.execute("UPDATE episodes SET relpath=?, deleted=?, delete_batch=? WHERE episode_id=?",
                                 (dst_rel, now, batch, eid))
        return ids

    def restore(self, ids) -> list[str]:
        """Move soft-deleted episodes back to where they were. Returns the ids."""
        ids = _ids(ids)
        self._require(ids, live=False)
        for eid in ids:
            rel, orig = self._db.execute("SELECT relpath, orig_relpath FROM episodes WHERE episode_id=?",
                                         (eid,)).fetchone()
            src, dst = self.root / rel, self.root / orig
            if dst.exists():
                raise ValueError(f"cannot restore {eid}: {dst} already exists")
            if not src.exists():
                raise ValueError(f"cannot restore {eid}: trashed file {src} is missing")
            dst.parent.mkdir(parents=True, exist_ok=True)
            os.replace(src, dst)
            st = dst.stat()
            with self._db:
                self._db.execute("UPDATE episodes SET relpath=?, deleted=NULL, delete_batch=NULL, size=?, "
                                 "mtime_ns=? WHERE episode_id=?", (orig, st.st_size, st.st_mtime_ns, eid))
        return ids

    def undo(self) -> list[str]:
        """Restore the most recent `delete()` batch. Returns the restored ids ([] if none)."""
        r = self._db.execute("SELECT MAX(delete_batch) FROM episodes WHERE deleted IS NOT NULL").fetchone()
        if r[0] is None:
            return []
        ids = [e for (e,) in self._db.execute("SELECT episode_id FROM episodes WHERE delete_batch=?", (r[0],))]
        return self.restore(ids)

    def purge_trash(self) -> int:
        """Permanently delete every trashed file. Returns how many."""
        rows = self._db.execute("SELECT episode_id, relpath FROM episodes WHERE deleted IS NOT NULL").fetchall()
        for eid, rel in rows:
            try:
                (self.root / rel).unlink()
            except FileNotFoundError:
                pass
            with self._db:
                self._db.execute("DELETE FROM episodes WHERE episode_id=?", (eid,))
        return len(rows)

    # -- goal override (re-registration) --------------------------------------------------
    def set_goal(self, ids, p_goal, note: str = "") -> None:
        """Override the goal of episodes (4,) m / rad, world frame. Labels of every reader
        opened through the index (`reader`, DeltaPoseDataset, stats) use it."""
        ids = _ids(ids)
        g = np.asarray(p_goal, dtype=np.float64).reshape(-1)
        if g.shape != (4,) or not np.all(np.isfinite(g)):
            raise ValueError(f"p_goal must be 4 finite numbers (x, y, z, psi), got {p_goal!r}")
        self._require(ids)
        with self._db:
            self._db.execute("BEGIN")
            for eid in ids:
                self._db.execute("INSERT OR REPLACE INTO goal_overrides VALUES(?,?,?,?)",
                                 (eid, json.dumps(g.tolist()), note, time.time()))

    def clear_goal(self, ids) -> None:
        """Drop goal overrides: back to the goal recorded in the file."""
        ids = _ids(ids)
        with self._db:
            self._db.execute("BEGIN")
            for eid in ids:
                self._db.execute("DELETE FROM goal_overrides WHERE episode_id=?", (eid,))

    def goal_overrides(self) -> dict[str, np.ndarray]:
        """{episode_id: (4,) override goal}."""
        return {e: np.asarray(json.loads(g), dtype=np.float64)
                for e, g in self._db.execute("SELECT episode_id, p_goal FROM goal_overrides")}


    # -- success / failure label -------------------------------------------------------------
    def set_outcome(self, ids, outcome: str | None, note: str = "") -> None:
        """Label episodes "success" or "failure" (None: explicitly unlabelled), overriding the
        label in the file (which is never rewritten). ids: one id or a list."""
        ids = _ids(ids)
        outcome = check_outcome(outcome)
        self._require(ids)
        with self._db:
            self._db.execute("BEGIN")
            for eid in ids:
                self._db.execute("INSERT OR REPLACE INTO outcome_overrides VALUES(?,?,?,?)",
                                 (eid, outcome, str(note), time.time()))

    def clear_outcome(self, ids) -> None:
        """Drop label overrides: back to the label recorded in the file (if any)."""
        ids = _ids(ids)
        self._require(ids)
        with self._db:
            self._db.execute("BEGIN")
            for eid in ids:
                self._db.execute("DELETE FROM outcome_overrides WHERE episode_id=?", (eid,))

    def outcome(self, episode_id: str) -> str | None:
        """The effective label of one episode: "success" | "failure" | None."""
        return self.get(episode_id).outcome
