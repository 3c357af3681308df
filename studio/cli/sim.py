"""`studio sim check|table` and `studio render`: the workcell on its own."""
from __future__ import annotations

import json
import sys
import time

from studio.cli.common import command_line, number, resolve, write_json


def _workcell(a, spec):
    from sim.scene import WorkcellConfig
    from sim.workcell import Workcell

    cfg = WorkcellConfig(clearance_mm=getattr(a, "clearance_mm", None),
                         image_size=getattr(a, "size", None) or WorkcellConfig.image_size)
    return Workcell(spec, cfg, seed=a.seed)


def cmd_sim_check(a) -> int:
    from sim.guided import check_object
    from sim.scene import WorkcellConfig

    if a.clearance_mm is not None:
        number(a.clearance_mm, "--clearance-mm", 0.01, 5.0)
    spec = resolve(_object(a))
    out = check_object(spec, a.seed, WorkcellConfig(clearance_mm=a.clearance_mm))
    if a.json:
        print(json.dumps(out))
    else:
        print(f"{spec.name}: {'inserted' if out['inserted'] else 'NOT inserted'} "
              f"depth {out['depth_mm']:.2f} mm, axis error {out['axis_error_mm']:.3f} mm, "
              f"{out['steps']} steps, {out['sim_time_s']:.2f} s simulated")
    return 0 if out["inserted"] else 1


def cmd_sim_table(a) -> int:
    """Guided insertion over the library (or a list) x seeds x clearances."""
    import numpy as np
    from tqdm import tqdm

    from sim.guided import guided_insertion
    from sim.objects import library
    from sim.scene import WorkcellConfig
    from sim.workcell import Workcell

    specs = library() if not a.objects else [resolve(n) for n in a.objects.split(",")]
    if a.categories:
        cats = set(a.categories.split(","))
        specs = [s for s in specs if s.category in cats]
    for c in a.clearance_mm:
        if c >= 0:
            number(c, "--clearance-mm", 0.01, 5.0)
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
            wc.close()
    out = {"rows": rows, "wall_s": round(time.time() - t0, 1), "command": command_line()}
    for r in rows:
        print(f"| {r['object']:16s} | {r['split']:7s} | {r['clearance_mm']:.2f} | {r['inserted']}/{r['trials']} |")
    if a.json:
        write_json(a.json, out)
    return 0 if all(r["inserted"] == r["trials"] for r in rows) else 1


def cmd_render(a) -> int:
    from pathlib import Path

    import cv2
    import numpy as np

    from sim.regions import SweepBox

    spec = resolve(_object(a))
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


#: the top-level commands register() adds (studio.cli registers only the modules a command needs)
COMMANDS = ('sim', 'render')


def _object_argument(parser) -> None:
    """The object, as `--object NAME_OR_PATH` or as the one positional argument (users type
    `studio sim check my_part.toml`); exactly one of the two."""
    g = parser.add_mutually_exclusive_group(required=True)
    g.add_argument("object_pos", nargs="?", metavar="OBJECT", help="library name or path to a .toml object file")
    g.add_argument("--object", help="the same, as an option")


def _object(a) -> str:
    return a.object if a.object is not None else a.object_pos


def register(sub, groups) -> None:
    sim = groups.get("sim", "workcell checks")
    s = sim.add_parser("check", help="guided insertion in a freshly randomised scene")
    _object_argument(s)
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
    _object_argument(s)
    s.add_argument("--out", required=True)
    s.add_argument("--seed", type=int, default=0)
    s.add_argument("--size", type=int, default=None, help="image size in px (default: config)")
    s.set_defaults(fn=cmd_render)
