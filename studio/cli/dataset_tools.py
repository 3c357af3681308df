"""`studio dataset export-lerobot | check | foxglove-layout | tag | delete | undo | label`:
handing a dataset to the ecosystem (LeRobot, Foxglove) and curating it.

Episodes are named by their id (32 hex digits) or a unique prefix of at least 8; deletion is
the index's soft delete (files move to DIR/.trash, `studio dataset undo DIR` brings the last
batch back), and a command never acts on more episodes than it names.
"""
from __future__ import annotations

import json
import sys

from studio.cli.common import die

MIN_PREFIX = 8


def _ids(ix, given: list[str], *, include_deleted: bool = False) -> list[str]:
    """Full episode ids for the ids / prefixes given; a clear error for unknown or ambiguous ones."""
    known = [r.episode_id for r in ix.episodes(include_deleted=include_deleted)]
    out = []
    for g in given:
        g = g.strip().lower()
        if len(g) < MIN_PREFIX:
            die(f"episode {g!r}: give the id or at least {MIN_PREFIX} of its leading hex digits")
        hits = [k for k in known if k.startswith(g)]
        if not hits:
            die(f"no {'' if include_deleted else 'live '}episode {g!r} in {ix.root} (see `studio dataset check` "
                f"or the index)")
        if len(hits) > 1:
            die(f"episode prefix {g!r} is ambiguous: {', '.join(h[:12] for h in hits)}")
        out.append(hits[0])
    return list(dict.fromkeys(out))


def _index(path: str):
    from data.index import DatasetIndex

    try:
        return DatasetIndex(path)
    except ValueError as e:
        die(str(e))


def cmd_export_lerobot(a) -> int:
    from data.lerobot_export import export_lerobot

    try:
        rep = export_lerobot(a.dir, a.out, fps=a.fps, include_bad=a.include_bad)
    except (ValueError, FileExistsError) as e:
        die(str(e))
    print(f"studio: wrote LeRobot v3.0 dataset {rep['out']}: {rep['episodes']} episodes, {rep['frames']} frames"
          + (f" ({rep['skipped_bad']} tagged bad left out)" if rep["skipped_bad"] else ""), file=sys.stderr)
    print(json.dumps(rep))
    return 0


def cmd_check(a) -> int:
    """Exit 0 whenever the check ran (flags or not); 2 for bad input."""
    from data.quality import check_dataset, format_flags

    try:
        flags = check_dataset(a.dir)
    except ValueError as e:
        die(str(e))
    if a.json:
        print(json.dumps([f.to_dict() for f in flags]))
    else:
        print(format_flags(flags))
    return 0


def cmd_foxglove_layout(a) -> int:
    from data.foxglove import layout_json

    text = layout_json()
    if a.out:
        from pathlib import Path

        from sim.files import atomic_write_bytes

        atomic_write_bytes(Path(a.out), text.encode())
        print(f"studio: wrote {a.out} (Foxglove: Layouts > Import from file)", file=sys.stderr)
    else:
        sys.stdout.write(text)
    return 0


def cmd_tag(a) -> int:
    if not a.add and not a.remove:
        die("give --add TAG and/or --remove TAG")
    with _index(a.dir) as ix:
        ids = _ids(ix, a.episodes)
        try:
            if a.add:
                ix.tag(ids, *a.add)
            if a.remove:
                ix.untag(ids, *a.remove)
        except ValueError as e:
            die(str(e))
        print(json.dumps({"episodes": ids, "tags": {i: ix.get(i).tags for i in ids}}))
    return 0


def cmd_delete(a) -> int:
    with _index(a.dir) as ix:
        ids = _ids(ix, a.episodes)
        try:
            ix.delete(ids)
        except ValueError as e:
            die(str(e))
    print(f"studio: moved {len(ids)} episode(s) to {a.dir}/.trash; undo: studio dataset undo {a.dir}", file=sys.stderr)
    print(json.dumps({"deleted": ids}))
    return 0


def cmd_undo(a) -> int:
    with _index(a.dir) as ix:
        try:
            ids = ix.undo()
        except ValueError as e:
            die(str(e))
    print(json.dumps({"restored": ids}))
    return 0


def cmd_label(a) -> int:
    with _index(a.dir) as ix:
        ids = _ids(ix, a.episodes)
        try:
            if a.outcome == "file":
                ix.clear_outcome(ids)
            else:
                ix.set_outcome(ids, None if a.outcome == "none" else a.outcome, note=a.note)
        except ValueError as e:
            die(str(e))
        print(json.dumps({"episodes": ids, "outcome": {i: ix.outcome(i) for i in ids}}))
    return 0


def register(sub, groups) -> None:
    from data.collect import CollectConfig
    from data.episode import OUTCOMES

    ds = groups.get("dataset", "inspect datasets")
    s = ds.add_parser("export-lerobot", help="write the dataset as a LeRobot v3.0 dataset (state = measured TCP "
                                             "pose, action = the Δp label, both wrist cameras as videos)")
    s.add_argument("dir")
    s.add_argument("--out", required=True, help="the LeRobot dataset root to create (must not exist)")
    s.add_argument("--fps", type=int, default=int(CollectConfig.hz),
                   help=f"frame rate; episodes must be captured at it or a multiple (default: {int(CollectConfig.hz)})")
    s.add_argument("--include-bad", action="store_true", help='also export episodes tagged "bad"')
    s.set_defaults(fn=cmd_export_lerobot)
    s = ds.add_parser("check", help="automatic quality flags (frozen / duplicated frames, labels outside the "
                                    "regions, timestamps, contact without motion, short episodes)")
    s.add_argument("dir")
    s.add_argument("--json", action="store_true", help="print the flags as one JSON list")
    s.set_defaults(fn=cmd_check)
    s = ds.add_parser("foxglove-layout", help="print the Foxglove layout for episode files (docs/foxglove_layout.json)")
    s.add_argument("--out", help="write it to this file instead")
    s.set_defaults(fn=cmd_foxglove_layout)
    s = ds.add_parser("tag", help="add / remove tags of episodes (e.g. --add bad)")
    s.add_argument("dir")
    s.add_argument("episodes", nargs="+", help="episode ids (or unique prefixes of >= 8 hex digits)")
    s.add_argument("--add", nargs="+", default=[], metavar="TAG")
    s.add_argument("--remove", nargs="+", default=[], metavar="TAG")
    s.set_defaults(fn=cmd_tag)
    s = ds.add_parser("delete", help="soft-delete episodes (moved to DIR/.trash; `undo` restores)")
    s.add_argument("dir")
    s.add_argument("episodes", nargs="+", help="episode ids (or unique prefixes of >= 8 hex digits)")
    s.set_defaults(fn=cmd_delete)
    s = ds.add_parser("undo", help="restore the most recently deleted batch of episodes")
    s.add_argument("dir")
    s.set_defaults(fn=cmd_undo)
    s = ds.add_parser("label", help="success / failure label of episodes (index override; 'file' = the file's)")
    s.add_argument("dir")
    s.add_argument("episodes", nargs="+", help="episode ids (or unique prefixes of >= 8 hex digits)")
    s.add_argument("--outcome", required=True, choices=[*OUTCOMES, "none", "file"])
    s.add_argument("--note", default="")
    s.set_defaults(fn=cmd_label)
