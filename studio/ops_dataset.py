"""Dataset commands (run on the sim thread like every command; they touch only files).

Datasets are folders under ``DATA_DIR/datasets/<name>`` with their own SQLite index
(`data.index.DatasetIndex`, opened per command: SQLite handles are per thread). Episodes
are addressed by their episode id. Labels are derived, never stored: Δp of a frame is
``p_goal ⊖ T_world_tcp`` with the episode's effective goal (m / rad, TCP yaw frame), so a
relabel against the current goal only writes a goal override into the index.
"""
from __future__ import annotations

import logging
import threading
from contextlib import contextmanager

import numpy as np

from studio.errors import BadRequest, Conflict, NotFound

log = logging.getLogger(__name__)


@contextmanager
def _index(app, dataset: str):
    from data.index import DatasetIndex

    root = app.store.dataset_dir(dataset)
    idx = DatasetIndex(root)
    try:
        yield idx
    finally:
        idx.close()


def _row_dict(r) -> dict:
    from data.curation import episode_dict

    return episode_dict(r)


def _ids(episodes, what="episodes") -> list[str]:
    if isinstance(episodes, str):
        episodes = [episodes]
    if not isinstance(episodes, list) or not all(isinstance(e, str) for e in episodes) or not episodes:
        raise BadRequest(f"{what} must be a non-empty list of episode ids")
    return episodes


def _known(idx, eid: str):
    try:
        return idx.get(eid)
    except ValueError:
        raise NotFound(f"unknown episode {eid!r}") from None


def ds_list(app) -> list[dict]:
    from data.index import DatasetIndex

    out = []
    for name in app.store.dataset_names():
        idx = DatasetIndex(app.store.dataset_dir(name))
        try:
            s = idx.summary()
        finally:
            idx.close()
        out.append({"name": name, **s})
    return out


def ds_episodes(app, dataset: str, include_deleted: bool = False) -> list[dict]:
    with _index(app, dataset) as idx:
        return [_row_dict(r) for r in idx.episodes(include_deleted=bool(include_deleted))]


def ds_frame(app, dataset: str, episode: str, index: int, images: bool = False) -> dict:
    """One frame's labels (and, with images=True, both decoded (H, W, 3) uint8 views)."""
    from sim.pose import to_mm_deg

    if isinstance(index, bool) or not isinstance(index, int):
        raise BadRequest("index must be an integer")
    with _index(app, dataset) as idx:
        row = _known(idx, episode)
        with idx.reader(episode) as r:
            if not 0 <= index < len(r):
                raise BadRequest(f"frame index {index} out of range [0, {len(r)})")
            s = r[index]
            d = s.delta_p
            out = {"episode": episode, "index": index, "n": len(r), "t_sim": s.t_sim,
                   "T_world_tcp": [float(x) for x in s.T_world_tcp], "contact": s.contact,
                   "delta_p": [float(x) for x in d], "delta_p_mm_deg": [round(float(x), 3) for x in to_mm_deg(d)],
                   "kind": row.kind, "object": row.object, "tags": row.tags}
            if images:
                out["images"] = s.images
    return out


def ds_jpeg(app, dataset: str, episode: str, index: int, cam: int) -> bytes:
    if cam not in (0, 1):
        raise BadRequest("cam must be 0 (wrist_a) or 1 (wrist_b)")
    with _index(app, dataset) as idx:
        _known(idx, episode)
        with idx.reader(episode) as r:
            if isinstance(index, bool) or not isinstance(index, int) or not 0 <= index < len(r):
                raise BadRequest(f"frame index {index} out of range [0, {len(r)})")
            return r.jpeg(index, cam)


def _check_tags(tags) -> list[str]:
    if tags is None:
        return []
    if not isinstance(tags, list) or not all(isinstance(t, str) and t.strip() and len(t) <= 64 for t in tags):
        raise BadRequest("tags must be a list of non-empty strings (<= 64 chars)")
    return [t.strip() for t in tags]


def ds_tag(app, dataset: str, episode: str, add=None, remove=None) -> dict:
    add, remove = _check_tags(add), _check_tags(remove)
    with _index(app, dataset) as idx:
        row = _known(idx, episode)
        if row.deleted:
            raise Conflict(f"episode {episode} is deleted; undo first")
        if add or remove:
            try:
                idx.edit_tags(episode, add=add, remove=remove, note="studio page")
            except ValueError as e:
                raise BadRequest(str(e)) from None
        return _row_dict(idx.get(episode))


def ds_tags_undo(app, dataset: str) -> dict:
    """Revert the last tag change of this dataset (a tag button, `ds_tag_flagged`, or the
    CLI's `studio dataset tag`): every tag it touched back to its previous state."""
    with _index(app, dataset) as idx:
        r = idx.undo_tags()
    if not r:
        raise Conflict(f"Nothing to undo: no tag change recorded in dataset '{dataset}'.")
    return {"restored": r["episodes"], "note": r["note"]}


def ds_delete(app, dataset: str, episodes) -> dict:
    ids = _ids(episodes)
    with _index(app, dataset) as idx:
        for e in ids:
            if _known(idx, e).deleted:
                raise Conflict(f"episode {e} is already deleted")
        idx.delete(ids)
        return {"deleted": ids}


def ds_undo(app, dataset: str) -> dict:
    with _index(app, dataset) as idx:
        try:
            return {"restored": idx.undo()}
        except ValueError as e:
            raise Conflict(str(e)) from None


#: A goal "of the same socket placement" as an episode's: the episode's recorded goal and
#: the current one agree within these (re-registrations of one placement differ by < 2 mm;
#: another seed moves the socket by centimetres).
PLACEMENT_TOL_MM = 5.0
PLACEMENT_TOL_DEG = 3.0


def _placement_gap(p_file, p_goal, symmetry: int) -> tuple[float, float]:
    """(position mm, yaw deg) between two goals (4,) m / rad world; yaw wrapped by symmetry."""
    import math

    d = np.asarray(p_goal, float) - np.asarray(p_file, float)
    period = 2 * math.pi / max(int(symmetry), 1)
    dyaw = 0.0 if symmetry == 0 else abs(math.remainder(float(d[3]), period))
    return float(np.linalg.norm(d[:3]) * 1000.0), math.degrees(dyaw)


def ds_relabel(app, dataset: str, episodes=None, clear: bool = False, override: bool = False) -> dict:
    """Relabel episodes against the current registered goal (a goal override in the index).

    episodes: ids, or None for every live episode of the current object. Only episodes
    recorded at this socket placement are relabelled (their file's goal within
    PLACEMENT_TOL_MM / _DEG of the current goal); others are refused (409) unless
    override=True, which relabels them with a warning. clear=True drops the overrides
    (back to the goal each file recorded). The batch can be undone (`ds_relabel_undo`)."""
    if not isinstance(override, bool) or not isinstance(clear, bool):
        raise BadRequest("clear and override must be true or false")
    with _index(app, dataset) as idx:
        if episodes is None:
            rows = idx.episodes(object=app.spec.name)
        else:
            rows = [_known(idx, e) for e in _ids(episodes)]
            for r in rows:
                if not clear and r.object != app.spec.name:
                    raise Conflict(f"Episode {r.episode_id[:8]} is of object '{r.object}' but the current goal is "
                                   f"for '{app.spec.name}'; load '{r.object}' and its goal to relabel it.")
        ids = [r.episode_id for r in rows]
        previous = [(r.episode_id, None if r.goal_override is None else [float(x) for x in r.goal_override])
                    for r in rows]
        if clear:
            idx.clear_goal(ids)
            app.relabel_undo[dataset] = previous
            return {"cleared": ids}
        if app.goal is None:
            raise Conflict("Register a goal first: a relabel recomputes the labels against the current goal.")
        g = np.asarray(app.goal.p_goal, float)
        far = []
        for r in rows:
            mm, dg = _placement_gap(r.p_goal_file, g, r.symmetry)
            if mm > PLACEMENT_TOL_MM or dg > PLACEMENT_TOL_DEG:
                far.append((r.episode_id, mm, dg))
        if far and not override:
            e, mm, dg = far[0]
            raise Conflict(f"{len(far)} of {len(rows)} episodes were recorded at another socket placement "
                           f"(episode {e[:8]}: its goal is {mm:.1f} mm / {dg:.1f}° from the current goal); "
                           "relabelling them would make their labels wrong. Load that scene's seed and goal, "
                           "or relabel with override (marked in the answer).")
        if ids:
            idx.set_goal(ids, g, note=f"studio relabel, goal error {app.goal.error_mm} mm"
                                        + (", override across socket placements" if far else ""))
        app.relabel_undo[dataset] = previous
        out = {"relabelled": ids, "p_goal": app.goal.p_goal}
        if far:
            out["warning"] = (f"{len(far)} episodes relabelled across socket placements "
                              f"(up to {max(f[1] for f in far):.1f} mm away); undo restores their labels")
            out["other_placement"] = [f[0] for f in far]
        return out


def ds_relabel_undo(app, dataset: str) -> dict:
    """Undo the last relabel (or clear) of this dataset: every episode back to its previous
    goal override (or none)."""
    batch = app.relabel_undo.get(dataset)
    if not batch:
        raise Conflict(f"Nothing to undo: no relabel of '{dataset}' since the studio started.")
    with _index(app, dataset) as idx:
        for eid, prev in batch:
            try:
                idx.get(eid)
            except ValueError:
                continue                    # purged since: nothing to restore
            if prev is None:
                idx.clear_goal([eid])
            else:
                idx.set_goal([eid], np.asarray(prev), note="studio relabel undo")
    del app.relabel_undo[dataset]
    return {"restored": [e for e, _ in batch]}


def ds_outcome(app, dataset: str, outcome: str | None, episode: str | None = None, file: str | None = None) -> dict:
    """Label one episode's attempt "success" / "failure" (None: unlabelled) in the index,
    addressed by id or by its file name (the Record panel knows the file it just wrote)."""
    from data.episode.format import check_outcome

    try:
        outcome = check_outcome(outcome)
    except ValueError as e:
        raise BadRequest(str(e)) from None
    with _index(app, dataset) as idx:
        if episode is None:
            if not isinstance(file, str):
                raise BadRequest("give the episode id or its file name")
            rows = [r for r in idx.episodes() if r.relpath == file or r.relpath.endswith("/" + file)]
            if not rows:
                raise NotFound(f"no live episode file {file!r} in dataset {dataset!r}")
            episode = rows[0].episode_id
        _known(idx, episode)
        idx.set_outcome([episode], outcome, note="studio page")
        return _row_dict(idx.get(episode))


# ------------------------------------------------------------------- browsing many episodes
#: ds_browse's largest page
MAX_PAGE = 200


class _Quality:
    """Quality flags (data.quality.check_episode) and a thumbnail per episode, computed off
    the sim thread (they read and decode every frame: seconds for hundreds of episodes) and
    cached per dataset directory, keyed by the file's size, mtime and the effective goal (an
    edit or a relabel checks the episode again). One checker thread per dataset at a time;
    it gets plain rows and never touches the index or the studio's state."""

    def __init__(self):
        self._lock = threading.Lock()
        self._cache: dict[str, dict[str, tuple]] = {}       # root -> episode id -> (key, flags, thumb)
        self._busy: set[str] = set()

    @staticmethod
    def key(row) -> tuple:
        try:
            st = row.path.stat()
        except OSError:
            return (row.relpath, None)
        return (row.relpath, st.st_size, st.st_mtime_ns, tuple(round(float(x), 9) for x in row.p_goal))

    def get(self, root, rows) -> tuple[dict[str, tuple], int]:
        """({episode id: (flags, thumb)} of the rows checked as they are now, number pending);
        starts a checker for the pending ones."""
        root = str(root)
        keys = {r.episode_id: self.key(r) for r in rows}
        with self._lock:
            c = self._cache.setdefault(root, {})
            done = {e: v[1:] for e, v in c.items() if keys.get(e) == v[0]}
            todo = [r for r in rows if r.episode_id not in done]
            start = bool(todo) and root not in self._busy
            if start:
                self._busy.add(root)
        if start:
            threading.Thread(target=self._check, args=(root, todo, keys), name="studio-ds-quality",
                             daemon=True).start()
        return done, len(todo)

    def _check(self, root: str, rows, keys) -> None:
        from data.episode import EpisodeReader
        from data.quality import check_episode

        try:
            for row in rows:
                flags = [f.to_dict() for f in check_episode(row, root)]
                thumb = None
                try:
                    with EpisodeReader(row.path, p_goal=row.p_goal) as r:
                        if len(r):
                            k = len(r) // 2
                            thumb = (k, r.jpeg(k, 0))
                except (ValueError, OSError):
                    pass
                if not row.path.exists():         # deleted while checking: not a verdict on the file
                    continue
                with self._lock:
                    self._cache.setdefault(root, {})[row.episode_id] = (keys[row.episode_id], flags, thumb)
        except Exception:
            log.exception("quality check of %s failed", root)
        finally:
            with self._lock:
                self._busy.discard(root)


QUALITY = _Quality()


def ds_browse(app, dataset: str, tag: str | None = None, flag: str | None = None, outcome: str | None = None,
              kind: str | None = None, offset: int = 0, limit: int = 24, thumbs: bool = False) -> dict:
    """One page of a dataset's live episodes for a many-episode view, filtered, with their
    tags, success label, quality flags (`studio dataset check`'s, computed in the background:
    ``quality.pending`` counts those not checked yet, whose ``flags`` are None;
    ``quality.flagged`` those with at least one flag), the Δp start → end summary
    (``delta_p``, data.curation.delta_p_summary) and a thumbnail (the middle frame of
    wrist_a: its index, and with thumbs=True its JPEG as base64; the REST route of that frame
    is ``thumbnail.url``).

    The filters are data.curation.EpisodeFilter's (shared with `studio dataset browse`):
    tag: episodes carrying it; flag: a check name (data.quality.CHECKS, or "unreadable"),
    "any" (some flag) or "none" (checked, no flag); outcome: success | failure | unlabelled;
    kind: sweep | wiggle | rollout. offset / limit: the page (limit <= MAX_PAGE). Counts of
    tags, flags and labels are over the whole dataset, for the filter choices."""
    import base64

    from data.curation import EpisodeFilter, browse_row, facet_counts, filter_rows

    try:
        flt = EpisodeFilter.of(tag=tag, flag=flag, outcome=outcome, kind=kind)
    except ValueError as e:
        raise BadRequest(str(e)) from None
    for v, what, hi in ((offset, "offset", 10**9), (limit, "limit", MAX_PAGE)):
        if isinstance(v, bool) or not isinstance(v, int) or not (0 if what == "offset" else 1) <= v <= hi:
            raise BadRequest(f"{what} must be an integer in [{0 if what == 'offset' else 1}, {hi}]")
    if not isinstance(thumbs, bool):
        raise BadRequest("thumbs must be true or false")
    with _index(app, dataset) as idx:
        rows = idx.episodes()
        quality, pending = QUALITY.get(idx.root, rows)
        checks_of = {e: {f["check"] for f in q[0]} for e, q in quality.items()}
        facets = facet_counts(rows, checks_of)
        hits = filter_rows(rows, flt, checks_of)
        page = []
        for r in hits[offset:offset + limit]:
            q = quality.get(r.episode_id)
            e = browse_row(idx, r, None if q is None else q[0])
            th = None if q is None else q[1]
            if th is not None:
                e["thumbnail"] = {"index": th[0], "cam": 0,
                                  "url": f"/api/datasets/{dataset}/episodes/{r.episode_id}/frames/{th[0]}/0.jpg"}
                if thumbs:
                    e["thumbnail"]["jpeg_b64"] = base64.b64encode(th[1]).decode()
            else:
                e["thumbnail"] = None
            page.append(e)
    return {"dataset": dataset, "total": len(rows), "matching": len(hits), "offset": offset, "limit": limit,
            "episodes": page, "tags": facets["tags"], "flags": facets["flags"], "outcomes": facets["outcomes"],
            "quality": {"checked": len(rows) - pending, "pending": pending, "flagged": facets["flagged"]}}


def ds_delta_p(app, dataset: str, episode: str) -> dict:
    """Δp of every sample of one episode against time (data.curation.delta_p_series: TCP yaw
    frame, the episode's effective goal): {"episode", "n", "t_s", "dx_mm", "dy_mm", "dz_mm",
    "dpsi_deg" (lists of n), "summary" (start → end)}."""
    from data.curation import delta_p_series, delta_p_summary

    with _index(app, dataset) as idx:
        row = _known(idx, episode)
        s = delta_p_series(idx, row)
    return {"episode": episode, "n": int(len(s["t_s"])), **{k: [round(float(x), 4) for x in v] for k, v in s.items()},
            "summary": delta_p_summary(s)}


def ds_tag_flagged(app, dataset: str, tag: str = "bad") -> dict:
    """Tag every episode the quality check flags (the panel's "Tag flagged episodes 'bad'",
    `studio dataset check --tag-flagged`), as one tag change `ds_tags_undo` reverts. Refused
    (409) while the background check has not seen every episode: the set would be partial."""
    from data.curation import check_tag, tag_flagged

    try:
        tag = check_tag(tag)
    except ValueError as e:
        raise BadRequest(str(e)) from None
    with _index(app, dataset) as idx:
        rows = idx.episodes()
        quality, pending = QUALITY.get(idx.root, rows)
        if pending:
            raise Conflict(f"The quality check is still running ({pending} of {len(rows)} episodes not checked yet); "
                           "tag the flagged episodes when it is done.")
        return tag_flagged(idx, [f for q in quality.values() for f in q[0]], tag)


OPS = {"ds_list": ds_list, "ds_episodes": ds_episodes, "ds_frame": ds_frame, "ds_jpeg": ds_jpeg,
       "ds_tag": ds_tag, "ds_delete": ds_delete, "ds_undo": ds_undo, "ds_relabel": ds_relabel,
       "ds_relabel_undo": ds_relabel_undo, "ds_outcome": ds_outcome, "browse_dataset": ds_browse,
       "ds_delta_p": ds_delta_p, "ds_tag_flagged": ds_tag_flagged, "ds_tags_undo": ds_tags_undo}
