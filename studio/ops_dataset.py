"""Dataset commands (run on the sim thread like every command; they touch only files).

Datasets are folders under ``DATA_DIR/datasets/<name>`` with their own SQLite index
(`data.index.DatasetIndex`, opened per command: SQLite handles are per thread). Episodes
are addressed by their episode id. Labels are derived, never stored: Δp of a frame is
``p_goal ⊖ T_world_tcp`` with the episode's effective goal (m / rad, TCP yaw frame), so a
relabel against the current goal only writes a goal override into the index.
"""
from __future__ import annotations

from contextlib import contextmanager

import numpy as np

from studio.errors import BadRequest, Conflict, NotFound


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
    return {"id": r.episode_id, "file": r.relpath, "object": r.object, "kind": r.kind, "split": r.split,
            "samples": r.samples, "duration_s": round(r.duration, 3), "hz": r.hz, "tags": r.tags,
            "deleted": r.deleted, "created": r.created, "relabelled": r.goal_override is not None,
            "p_goal": [float(x) for x in r.p_goal]}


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
        if add:
            idx.tag(episode, *add)
        if remove:
            idx.untag(episode, *remove)
        return _row_dict(idx.get(episode))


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


def ds_relabel(app, dataset: str, episodes=None, clear: bool = False) -> dict:
    """Relabel episodes against the current registered goal (a goal override in the index).

    episodes: ids, or None for every live episode of the current object. clear=True drops
    the overrides (back to the goal each file recorded)."""
    with _index(app, dataset) as idx:
        if episodes is None:
            ids = [r.episode_id for r in idx.episodes(object=app.spec.name)]
        else:
            ids = _ids(episodes)
            for e in ids:
                r = _known(idx, e)
                if not clear and r.object != app.spec.name:
                    raise Conflict(f"episode {e} is of object {r.object!r}, the current goal is for {app.spec.name!r}")
        if clear:
            idx.clear_goal(ids)
            return {"cleared": ids}
        if app.goal is None:
            raise Conflict("register a goal first")
        if ids:
            idx.set_goal(ids, np.asarray(app.goal.p_goal), note=f"studio relabel, goal error {app.goal.error_mm} mm")
        return {"relabelled": ids, "p_goal": app.goal.p_goal}


OPS = {"ds_list": ds_list, "ds_episodes": ds_episodes, "ds_frame": ds_frame, "ds_jpeg": ds_jpeg,
       "ds_tag": ds_tag, "ds_delete": ds_delete, "ds_undo": ds_undo, "ds_relabel": ds_relabel}
