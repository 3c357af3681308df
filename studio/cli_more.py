"""`studio collect ...` and `studio dataset ...` subcommands."""
from __future__ import annotations

import json
import sys
import time
from pathlib import Path


def _progress_bar(total: int, desc: str):
    """A tqdm bar on a terminal; plain `progress DONE/TOTAL` lines (2 Hz) when piped, so
    logs and supervising scripts can follow a long job."""
    from tqdm import tqdm

    tty = sys.stderr.isatty()
    bar = tqdm(total=total, desc=desc, unit="sample", file=sys.stderr, dynamic_ncols=True,
               disable=not tty)
    last = [0.0]

    def cb(done, tot, info):
        if tty:
            bar.n = done
            bar.set_postfix(info, refresh=False)
            bar.refresh()
        elif time.monotonic() - last[0] >= 0.5 or done >= tot:
            last[0] = time.monotonic()
            print(f"progress {done}/{tot} {desc}", file=sys.stderr, flush=True)

    return bar, cb


def cmd_collect(a) -> int:
    import numpy as np

    from data.collect import CollectConfig, collect_sweep, collect_wiggle
    from data.episode import recover
    from data.goal import register_auto
    from sim.scene import WorkcellConfig
    from sim.workcell import Workcell
    from studio.cli import _die, _resolve

    if a.samples < 1:
        _die("--samples must be >= 1")
    spec = _resolve(a.object)
    out = Path(a.out)
    if out.exists() and not out.is_dir():
        _die(f"--out {out} exists and is not a directory")
    out.mkdir(parents=True, exist_ok=True)
    for rep in recover(out):
        print(f"studio: {rep.action} {rep.partial}: {rep.detail}", file=sys.stderr)
    try:
        cfg = CollectConfig(hz=a.hz)
    except ValueError as e:
        _die(str(e))
    wc = Workcell(spec, WorkcellConfig(image_size=a.size), seed=a.seed)
    rng = np.random.default_rng(a.seed)
    wc.randomize(rng)
    goal = register_auto(wc, rng)
    goal.save(out / f"goal_{spec.name}_s{a.seed}.json")
    print(f"studio: goal registered for {spec.name}: error {goal.error_mm:.3f} mm, "
          f"{goal.error_deg:.3f} deg vs ground truth", file=sys.stderr)
    bar, cb = _progress_bar(a.samples, f"{a.kind} {spec.name}")
    t0 = time.time()
    fn = collect_sweep if a.kind == "sweep" else collect_wiggle
    try:
        res = fn(wc, out, a.samples, goal, seed=a.seed, cfg=cfg, progress=cb)
    finally:
        bar.close()
    res["wall_s"] = round(time.time() - t0, 3)
    res["samples_per_s"] = round(res["samples"] / max(res["wall_s"], 1e-9), 1)
    res["goal_error_mm"] = goal.error_mm
    print(json.dumps(res))
    return 0


def cmd_dataset_stats(a) -> int:
    from data.stats import dataset_stats, format_stats
    from studio.cli import _die

    try:
        st = dataset_stats(a.dir)
    except (ValueError, FileNotFoundError, NotADirectoryError) as e:
        _die(str(e))
    if a.json:
        print(json.dumps(st))
    else:
        print(format_stats(st))
    return 0 if st["integrity_ok"] else 1


def cmd_dataset_export(a) -> int:
    from data.rerun_export import export_rerun
    from studio.cli import _die

    try:
        p = export_rerun(a.dir, a.out)
    except (ValueError, FileNotFoundError, NotADirectoryError) as e:
        _die(str(e))
    print(json.dumps({"rrd": str(p), "bytes": Path(p).stat().st_size}))
    return 0


def add_commands(sub) -> None:
    col = sub.add_parser("collect", help="collect labelled episodes").add_subparsers(dest="kind", required=True)
    from studio import cli_policy, experiments

    cli_policy.add_commands(sub, col)
    __import__("studio.cli_serve").cli_serve.add_commands(sub)
    experiments.add_commands(sub)
    for kind, hlp in (("sweep", "automated free-space sweep around a registered goal"),
                      ("wiggle", "close-contact wiggle with the scripted operator")):
        s = col.add_parser(kind, help=hlp)
        s.add_argument("--object", required=True)
        s.add_argument("--samples", type=int, required=True)
        s.add_argument("--out", required=True)
        s.add_argument("--seed", type=int, default=0)
        s.add_argument("--hz", type=float, default=15.0, help="capture rate in simulated time")
        s.add_argument("--size", type=int, default=96, help="wrist image size (px)")
        s.set_defaults(fn=cmd_collect)

    ds = sub.add_parser("dataset", help="inspect datasets").add_subparsers(dest="dscmd", required=True)
    s = ds.add_parser("stats", help="counts, Δp ranges and integrity checks")
    s.add_argument("dir")
    s.add_argument("--json", action="store_true")
    s.set_defaults(fn=cmd_dataset_stats)
    s = ds.add_parser("export-rerun", help="export a dataset to a rerun .rrd file")
    s.add_argument("dir")
    s.add_argument("--out", required=True)
    s.set_defaults(fn=cmd_dataset_export)
