"""`studio`: the one command-line entry point. Subcommands are thin: they parse, call the
layer that owns the work, and print (JSON as the last line where `--json` is given)."""
from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")


def _die(msg: str, code: int = 2) -> None:
    print(f"studio: error: {msg}", file=sys.stderr)
    raise SystemExit(code)


def _resolve(name_or_path: str):
    from sim.objects import ObjectFileError, resolve_object

    try:
        return resolve_object(name_or_path)
    except ObjectFileError as e:
        _die(str(e))


# ---------------------------------------------------------------------------- objects
def cmd_objects(a) -> int:
    from sim.objects import library

    objs = [o.summary() for o in library()]
    if a.json:
        print(json.dumps(objs))
    else:
        for o in objs:
            print(f"{o['name']:18s} {o['split']:8s} {o['category']:12s} symmetry={o['symmetry']}")
    return 0


# -------------------------------------------------------------------------------- sim
def _workcell(a, spec):
    from sim.scene import WorkcellConfig
    from sim.workcell import Workcell

    cfg = WorkcellConfig(clearance_mm=getattr(a, "clearance_mm", None),
                         image_size=getattr(a, "size", None) or WorkcellConfig.image_size)
    return Workcell(spec, cfg, seed=a.seed)


def cmd_sim_check(a) -> int:
    import numpy as np

    from sim.guided import guided_insertion

    spec = _resolve(a.object)
    wc = _workcell(a, spec)
    rng = np.random.default_rng(a.seed)
    scene = wc.randomize(rng)
    res = guided_insertion(wc, rng)
    out = {"object": spec.name, "inserted": res.inserted, "depth_mm": res.depth_mm,
           "steps": res.steps, "sim_time_s": res.sim_time_s, "axis_error_mm": res.axis_error_mm,
           "clearance_mm": wc.spec.socket.clearance_mm, "seed": a.seed,
           "divergences": res.divergences, "socket_pose": scene["socket_pose"]}
    if a.json:
        print(json.dumps(out))
    else:
        print(f"{spec.name}: {'inserted' if res.inserted else 'NOT inserted'} "
              f"depth {res.depth_mm:.2f} mm, axis error {res.axis_error_mm:.3f} mm, "
              f"{res.steps} steps, {res.sim_time_s:.2f} s simulated")
    return 0 if res.inserted else 1


def cmd_sim_table(a) -> int:
    """Guided insertion over the library (or a list) x seeds x clearances."""
    import numpy as np
    from tqdm import tqdm

    from sim.guided import guided_insertion
    from sim.objects import library
    from sim.scene import WorkcellConfig
    from sim.workcell import Workcell

    specs = library() if not a.objects else [_resolve(n) for n in a.objects.split(",")]
    if a.categories:
        cats = set(a.categories.split(","))
        specs = [s for s in specs if s.category in cats]
    rows = []
    t0 = time.time()
    for c in a.clearance_mm:
        cc = None if c < 0 else c
        for spec in tqdm(specs, desc=f"clearance {cc if cc is not None else 'default'}", file=sys.stderr):
            wc = Workcell(spec, WorkcellConfig(clearance_mm=cc), seed=0)
            ok, depths = 0, []
            for seed in range(a.seeds):
                rng = np.random.default_rng(seed)
                wc.randomize(rng)
                r = guided_insertion(wc, rng)
                ok += r.inserted
                depths.append(r.depth_mm)
            rows.append({"object": spec.name, "split": spec.split, "category": spec.category,
                         "clearance_mm": wc.spec.socket.clearance_mm, "trials": a.seeds,
                         "inserted": ok, "min_depth_mm": min(depths)})
    out = {"rows": rows, "wall_s": round(time.time() - t0, 1),
           "command": " ".join(["studio", *sys.argv[1:]])}
    for r in rows:
        print(f"| {r['object']:16s} | {r['split']:7s} | {r['clearance_mm']:.2f} | {r['inserted']}/{r['trials']} |")
    if a.json:
        Path(a.json).parent.mkdir(parents=True, exist_ok=True)
        Path(a.json).write_text(json.dumps(out, indent=1))
    return 0 if all(r["inserted"] == r["trials"] for r in rows) else 1


def cmd_render(a) -> int:
    import cv2
    import numpy as np

    from sim.regions import SweepBox

    spec = _resolve(a.object)
    wc = _workcell(a, spec)
    rng = np.random.default_rng(a.seed)
    wc.randomize(rng)
    pose = SweepBox().sample(wc.goal_true(), rng)
    wc.teleport(pose)
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    imgs = wc.render(a.size)
    paths = []
    for name, img in zip(("wrist_a", "wrist_b"), imgs):
        p = out / f"{spec.name}_seed{a.seed}_{name}.png"
        cv2.imwrite(str(p), cv2.cvtColor(img, cv2.COLOR_RGB2BGR))
        paths.append(str(p))
    print(json.dumps({"object": spec.name, "pose": [round(float(x), 5) for x in wc.tcp_pose()],
                      "files": paths}))
    return 0


# ------------------------------------------------------------------------------ main
def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="studio", description="EasyInsert Studio")
    sub = p.add_subparsers(dest="cmd", required=True)

    s = sub.add_parser("objects", help="list the built-in object library")
    s.add_argument("--json", action="store_true")
    s.set_defaults(fn=cmd_objects)

    sim = sub.add_parser("sim", help="workcell checks").add_subparsers(dest="simcmd", required=True)
    s = sim.add_parser("check", help="guided insertion in a freshly randomised scene")
    s.add_argument("--object", required=True, help="library name or path to a .toml object file")
    s.add_argument("--seed", type=int, default=0)
    s.add_argument("--clearance-mm", type=float, default=None, help="override the object's clearance")
    s.add_argument("--json", action="store_true")
    s.set_defaults(fn=cmd_sim_check)
    s = sim.add_parser("table", help="guided insertion over the library x seeds x clearances")
    s.add_argument("--objects", default=None, help="comma-separated names/paths (default: library)")
    s.add_argument("--categories", default=None, help="comma-separated categories to keep")
    s.add_argument("--seeds", type=int, default=5)
    s.add_argument("--clearance-mm", type=float, nargs="+", default=[-1.0],
                   help="clearances to test; -1 = each object's own")
    s.add_argument("--json", default=None, help="write the table as JSON here")
    s.set_defaults(fn=cmd_sim_table)

    s = sub.add_parser("render", help="save both wrist views from a random sweep-box pose")
    s.add_argument("--object", required=True)
    s.add_argument("--out", required=True)
    s.add_argument("--seed", type=int, default=0)
    s.add_argument("--size", type=int, default=None, help="image size in px (default: config)")
    s.set_defaults(fn=cmd_render)

    from studio import cli_more

    cli_more.add_commands(sub)
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return int(args.fn(args) or 0)
    except KeyboardInterrupt:
        print("studio: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
