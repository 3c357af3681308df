"""`studio objects`: the object library (and, from sim.procedural, generated objects)."""
from __future__ import annotations

import json
import sys
from pathlib import Path


def cmd_objects(a) -> int:
    from sim.objects import library

    objs = [o.summary() for o in library()]
    if a.json:
        print(json.dumps(objs))
    else:
        for o in objs:
            print(f"{o['name']:18s} {o['split']:8s} {o['category']:12s} symmetry={o['symmetry']}")
    return 0


def cmd_objects_generate(a) -> int:
    """Write --n procedural object files into --out (sim.procedural.generate)."""
    from sim.procedural import FAMILIES, RANGES, generate
    from studio.cli.common import die, print_json

    if a.ranges not in RANGES:
        die(f"--ranges: unknown {a.ranges!r}; known: {', '.join(RANGES)}")

    fams = [f.strip() for f in a.families.split(",") if f.strip()] if a.families else None
    if fams:
        bad = [f for f in fams if f not in FAMILIES]
        if bad:
            die(f"--families: unknown {bad}; known: {', '.join(FAMILIES)}")
    if not 0 <= a.n <= 100_000:
        die(f"--n must be within [0, 100000], got {a.n}")
    if not 0 <= a.seed < 2 ** 32:
        die(f"--seed must be within [0, 2**32), got {a.seed}")
    try:
        seeds = tuple(int(x) for x in a.check_seeds.split(",")) if a.check_seeds else ()
    except ValueError:
        die(f"--check-seeds must be comma-separated integers, got {a.check_seeds!r}")
    check = not a.no_check and bool(seeds)

    def progress(done, total, row):
        print(f"progress {done}/{total} {row['name']} {row['status']}", file=sys.stderr, flush=True)

    try:
        rows = generate(a.n, a.seed, a.out, fams, check=check, check_seeds=seeds or (0,),
                        progress=progress, ranges=a.ranges)
    except (ValueError, FileExistsError, RuntimeError) as e:
        die(str(e))
    written = [r for r in rows if r["status"] in ("written", "exists")]
    rejected = [r for r in rows if r["status"] == "rejected"]
    for r in rejected:
        print(f"rejected {r['name']} (attempt {r['attempt']}): {r['reason']}", file=sys.stderr)
    summary = {"out": a.out, "n": a.n, "seed": a.seed, "ranges": a.ranges, "written": len(written), "rejected": len(rejected),
               "check": check, "report": str(Path(a.out) / "generate.json"),
               "files": [r["file"] for r in written]}
    if a.json:
        print_json(summary)
    else:
        print(f"{len(written)} object files in {a.out} ({len(rejected)} draws rejected; "
              f"report {summary['report']})")
    return 0


def cmd_objects_families(a) -> int:
    from sim.procedural import families_table

    rows = families_table()
    if a.json:
        print(json.dumps(rows))
    else:
        for r in rows:
            print(f"{r['name']:16s} {r['category']:10s} {'(wide only) ' if r['wide_only'] else ''}{r['doc']}")
    return 0


def cmd_objects_distance(a) -> int:
    """Nearest held-out object of each given object, and each held-out object's nearest
    among them (aligned IoU, sim.shape_distance)."""
    from sim.shape_distance import heldout_neighbours_report, nearest_heldout_report
    from studio.cli.common import command_line, die, expand, resolve, write_json

    specs = []
    for item in a.objects:
        p = Path(item)
        if p.is_dir():
            specs += expand(item)       # every *.toml, the loader's notes on stderr
        else:
            specs.append(resolve(item))
    if not specs:
        die("no objects given (names, .toml files or directories of them)")
    out = {"objects": nearest_heldout_report(specs), "heldout": heldout_neighbours_report(specs),
           "measure": "IoU after the best rotation and translation at the same scale",
           "command": command_line()}
    for r in out["heldout"]:
        print(f"{r['heldout']:16s} nearest {r['nearest']} IoU {r['iou']:.3f}")
    if a.json:
        write_json(a.json, out)
    return 0


#: the top-level commands register() adds (studio.cli registers only the modules a command needs)
COMMANDS = ('objects',)


def register(sub, groups) -> None:
    s = sub.add_parser("objects", help="list the built-in object library")
    s.add_argument("--json", action="store_true")
    s.set_defaults(fn=cmd_objects)
    # Subcommands (e.g. `objects generate`) go here: `s.add_subparsers(dest="objects_cmd")`;
    # with none given, `studio objects` lists the library.
    s.objects_sub = s.add_subparsers(dest="objects_cmd", required=False)
    g = s.objects_sub.add_parser("generate", help="write procedural object files (sim.procedural)")
    g.add_argument("--n", type=int, required=True, help="how many object files")
    g.add_argument("--seed", type=int, required=True, help="universe seed: (seed, index) fixes each object")
    g.add_argument("--out", required=True, help="directory for <name>.toml and generate.json")
    g.add_argument("--families", default=None, help="comma-separated family names (default: all but "
                   "the named-only ones such as held-far; see `studio objects families`)")
    g.add_argument("--ranges", default="standard", help="the universe's sizes, fits and housings: "
                   "standard (the issue's ranges; every earlier universe) or wide (pins of ~2 mm to "
                   "~55 mm plugs, gears, fits 0.05-2 mm, sockets 3-35 mm deep) or wide-tight (wide at fits of "
                   "0.04-0.2 mm); sim.procedural.RANGES")
    g.add_argument("--no-check", action="store_true", help="skip the guided-insertion check")
    g.add_argument("--check-seeds", default="0", help="scene seeds of the guided check (default: 0)")
    g.add_argument("--json", action="store_true", help="print a JSON summary as the last line")
    g.set_defaults(fn=cmd_objects_generate)
    f = s.objects_sub.add_parser("families", help="list the procedural families")
    f.add_argument("--json", action="store_true")
    f.set_defaults(fn=cmd_objects_families)
    d = s.objects_sub.add_parser("distance", help="nearest held-out object of each object, and back")
    d.add_argument("objects", nargs="+", help="names, .toml files or directories of them")
    d.add_argument("--json", default=None, help="write the report here")
    d.set_defaults(fn=cmd_objects_distance)
