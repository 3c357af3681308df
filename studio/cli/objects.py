"""`studio objects`: the object library (and, from sim.procedural, generated objects)."""
from __future__ import annotations

import json


def cmd_objects(a) -> int:
    from sim.objects import library

    objs = [o.summary() for o in library()]
    if a.json:
        print(json.dumps(objs))
    else:
        for o in objs:
            print(f"{o['name']:18s} {o['split']:8s} {o['category']:12s} symmetry={o['symmetry']}")
    return 0


def register(sub, groups) -> None:
    s = sub.add_parser("objects", help="list the built-in object library")
    s.add_argument("--json", action="store_true")
    s.set_defaults(fn=cmd_objects)
    # Subcommands (e.g. `objects generate`) go here: `s.add_subparsers(dest="objects_cmd")`;
    # with none given, `studio objects` lists the library.
    s.objects_sub = s.add_subparsers(dest="objects_cmd", required=False)
