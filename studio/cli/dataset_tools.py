"""`studio dataset export-lerobot | check | browse | foxglove-layout | tag | delete | undo | label`:
handing a dataset to the ecosystem (LeRobot, Foxglove) and curating it.

Episodes are named by their id (32 hex digits) or a unique prefix of at least 8; deletion is
the index's soft delete (files move to DIR/.trash, `studio dataset undo DIR` brings the last
batch back), and a command never acts on more episodes than it names. The one bulk action,
`check --tag-flagged TAG`, tags exactly the episodes the check flags, as one tag batch that
`studio dataset undo DIR --tags` reverts (as it reverts any `tag` command). `browse` is the
many-episode view of the studio's Dataset panel in the terminal, with the same filters
(data/curation.py is shared by the CLI, the panel and the REST API).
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
    """Exit 0 whenever the check ran (flags or not); 2 for bad input. --tag-flagged TAG then
    tags every flagged episode (one undoable batch); --json prints {"flags", "tag_flagged"}."""
    from data.curation import check_tag, tag_flagged
    from data.quality import check_dataset, format_flags

    try:
        tag = None if a.tag_flagged is None else check_tag(a.tag_flagged)
        flags = check_dataset(a.dir)
    except ValueError as e:
        die(str(e))
    tagged = None
    if tag is not None:
        with _index(a.dir) as ix:
            tagged = tag_flagged(ix, flags, tag)
    if a.json:
        fl = [f.to_dict() for f in flags]
        print(json.dumps(fl if tagged is None else {"flags": fl, "tag_flagged": tagged}))
    else:
        print(format_flags(flags))
    if tagged is not None:
        print(f"studio: tagged {len(tagged['flagged'])} flagged episode(s) {tag!r} ({len(tagged['added'])} newly); "
              f"undo: studio dataset undo {a.dir} --tags", file=sys.stderr)
    return 0


def _browse_rows(ix, flt, dir, check: bool) -> list[dict]:
    """The rows of `browse`: the index part of the filter first, so only those are checked."""
    from data.curation import browse_row
    from data.quality import check_episode

    out = []
    for r in ix.episodes():
        if not flt.keep_row(r):
            continue
        flags = check_episode(r, dir) if check else None
        if not flt.keep_checks(None if flags is None else {f.check for f in flags}):
            continue
        out.append(browse_row(ix, r, flags))
    return out


def format_browse(rows: list[dict]) -> str:
    """One line per episode: id, kind, samples, duration, tags, label, flags, Δp start→end."""
    from data.curation import format_delta_p_summary

    def flags(e):
        if e["flags"] is None:
            return "?"
        return ",".join(f["check"] + (f"×{f['n_frames']}" if f["n_frames"] else "") for f in e["flags"]) or "-"

    cols = [("id", lambda e: e["id"][:8]), ("kind", lambda e: e["kind"]), ("samples", lambda e: str(e["samples"])),
            ("dur s", lambda e: f"{e['duration_s']:.1f}"), ("tags", lambda e: ",".join(e["tags"]) or "-"),
            ("label", lambda e: e["outcome"] or "-"), ("flags", flags),
            ("Δp start→end", lambda e: format_delta_p_summary(e["delta_p"]))]
    cells = [[f(e) for _, f in cols] for e in rows]
    width = [max([len(h)] + [len(c[i]) for c in cells]) for i, (h, _) in enumerate(cols)]
    right = {"samples", "dur s"}

    def line(vals):
        return "  ".join(v.rjust(w) if h in right else v.ljust(w)
                         for v, w, (h, _) in zip(vals, width, cols)).rstrip()

    return "\n".join([line([h for h, _ in cols])] + [line(c) for c in cells])


def cmd_browse(a) -> int:
    """The many-episode view: one line (or JSON object) per episode matching the filters."""
    from dataclasses import asdict

    from data.curation import EpisodeFilter
    from data.index import UNLABELLED

    if a.flagged and a.flag:
        die("give --flagged or --flag CHECK, not both")
    if a.no_flags and (a.flagged or a.flag):
        die("--no-flags cannot filter by flag: drop --flagged / --flag")
    try:
        flt = EpisodeFilter.of(tag=a.tag, flag="any" if a.flagged else a.flag, kind=a.kind,
                               outcome=UNLABELLED if a.label == "none" else a.label)
    except ValueError as e:
        die(str(e))
    with _index(a.dir) as ix:
        total = len(ix)
        rows = _browse_rows(ix, flt, a.dir, check=not a.no_flags)
    if a.json:
        print(json.dumps({"dir": str(a.dir), "total": total, "matching": len(rows), "filter": asdict(flt),
                          "episodes": rows}))
        return 0
    if rows:
        print(format_browse(rows))
    shown = {k: v for k, v in asdict(flt).items() if v is not None}
    print(f"{len(rows)} of {total} episode(s)" + (f" matching {shown}" if shown else "")
          + ("" if a.no_flags else f", {sum(bool(e['flags']) for e in rows)} flagged"), file=sys.stderr)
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
            ix.edit_tags(ids, add=a.add, remove=a.remove)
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
        if a.tags:
            r = ix.undo_tags()
            if not r:
                print(f"studio: no tag change to undo in {a.dir}", file=sys.stderr)
            print(json.dumps({"tags_restored": r.get("episodes", []), "note": r.get("note", "")}))
            return 0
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


#: the top-level commands register() adds (studio.cli registers only the modules a command needs)
COMMANDS = ('dataset',)


def register(sub, groups) -> None:
    from data.collect import CollectConfig
    from data.episode import OUTCOMES
    from data.quality import CHECKS
    from data.sample import KINDS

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
    s.add_argument("--tag-flagged", metavar="TAG", help="then tag every flagged episode TAG (e.g. bad; the LeRobot "
                                                        "export leaves 'bad' out); undo: `undo DIR --tags`")
    s.set_defaults(fn=cmd_check)
    s = ds.add_parser("browse", help="the many-episode view: one line per episode (id, kind, samples, duration, "
                                     "tags, label, quality flags, Δp start→end), filtered like the Dataset panel")
    s.add_argument("dir")
    s.add_argument("--kind", choices=KINDS)
    s.add_argument("--tag", help="only episodes carrying this tag")
    s.add_argument("--label", choices=[*OUTCOMES, "none"], help="success / failure label ('none': unlabelled)")
    s.add_argument("--flagged", action="store_true", help="only episodes with some quality flag")
    s.add_argument("--flag", choices=[*CHECKS, "unreadable", "none"],
                   help="only episodes with this check's flag ('none': checked and clean)")
    s.add_argument("--no-flags", action="store_true", help="skip the quality checks (they decode every frame)")
    s.add_argument("--json", action="store_true", help="print one JSON object (the rows of GET .../browse)")
    s.set_defaults(fn=cmd_browse)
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
    s = ds.add_parser("undo", help="restore the most recently deleted batch of episodes (--tags: revert the last "
                                   "tag change instead)")
    s.add_argument("dir")
    s.add_argument("--tags", action="store_true", help="revert the last tag change (a `tag` command or "
                                                       "`check --tag-flagged`)")
    s.set_defaults(fn=cmd_undo)
    s = ds.add_parser("label", help="success / failure label of episodes (index override; 'file' = the file's)")
    s.add_argument("dir")
    s.add_argument("episodes", nargs="+", help="episode ids (or unique prefixes of >= 8 hex digits)")
    s.add_argument("--outcome", required=True, choices=[*OUTCOMES, "none", "file"])
    s.add_argument("--note", default="")
    s.set_defaults(fn=cmd_label)
