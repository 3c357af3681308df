"""`studio collect sweep|wiggle|dataset` and `studio dataset ...`: data collection and
inspection."""
from __future__ import annotations

import json
import sys
import time
from pathlib import Path

from studio.cli.common import config_arg, die, expand, number, progress_bar, resolve, run_units, stop_on_signals


def cmd_collect(a) -> int:
    import numpy as np

    from data.collect import CollectConfig, collect_sweep, collect_wiggle
    from data.episode import recover
    from data.goal import register_auto
    from sim.scene import WorkcellConfig
    from sim.workcell import Workcell

    if a.samples < 1:
        die("--samples must be >= 1")
    spec = resolve(a.object)
    out = Path(a.out)
    if out.exists() and not out.is_dir():
        die(f"--out {out} exists and is not a directory")
    try:
        cfg = CollectConfig(hz=a.hz)
    except ValueError as e:
        die(str(e))
    out.mkdir(parents=True, exist_ok=True)
    for rep in recover(out):
        print(f"studio: {rep.action} {rep.partial}: {rep.detail}", file=sys.stderr)
    wc = Workcell(spec, WorkcellConfig(image_size=a.size), seed=a.seed)
    rng = np.random.default_rng(a.seed)
    wc.randomize(rng)
    goal = register_auto(wc, rng)
    goal.save(out / f"goal_{spec.name}_s{a.seed}.json")
    print(f"studio: goal registered for {spec.name}: error {goal.error_mm:.3f} mm, "
          f"{goal.error_deg:.3f} deg vs ground truth", file=sys.stderr)
    kind = a.collect_cmd
    bar, cb = progress_bar(a.samples, f"{kind} {spec.name}")
    t0 = time.time()
    fn = collect_sweep if kind == "sweep" else collect_wiggle
    stop = stop_on_signals()     # SIGINT / SIGTERM / SIGHUP: finish the episode file, keep it
    try:
        res = fn(wc, out, a.samples, goal, seed=a.seed, cfg=cfg, progress=cb, cancel=stop)
    finally:
        bar.close()
    if stop.is_set():
        print(f"studio: stopped by a signal after {res['samples']} samples (files closed)", file=sys.stderr)
    res["wall_s"] = round(time.time() - t0, 3)
    res["samples_per_s"] = round(res["samples"] / max(res["wall_s"], 1e-9), 1)
    res["goal_error_mm"] = goal.error_mm
    print(json.dumps(res))
    return 0


def cmd_collect_dataset(a) -> int:
    from data.recipes import Recipe, build

    number(a.cam_fovy_deg, "--fov", 20.0, 120.0)
    if a.cam_offsamples < 0:
        die(f"--msaa must be >= 0, got {a.cam_offsamples}")
    number(a.wiggle_rub_power, "--wiggle-rub-power", 0.25, 4.0)
    r = Recipe(objects=a.objects.split(","), scenes_per_object=a.scenes_per_object, sweep_per_scene=a.sweep_per_scene,
               wiggle_per_scene=a.wiggle_per_scene, seed=a.seed, image_size=a.image_size, hz=a.hz,
               wiggle_rub_power=a.wiggle_rub_power, wiggle_lift_to_move=a.wiggle_lift_to_move,
               cam_fovy_deg=a.cam_fovy_deg, cam_offsamples=a.cam_offsamples, object_colors=a.object_colors,
               cam_jitter_mm=number(a.cam_jitter_mm, "--cam-jitter-mm", 0.0, 10.0),
               cam_jitter_deg=number(a.cam_jitter_deg, "--cam-jitter-deg", 0.0, 10.0))
    from studio.cli.policy import workers_check

    workers_check(a)
    expand(a.objects)   # a bad file is an error before any unit runs; the loader's notes on stderr
    return run_units("dataset", lambda cb, stop: build(r, a.out, progress=cb, cancel=stop, workers=a.workers,
                                                       address=a.ray_address))


def cmd_dataset_stats(a) -> int:
    from data.stats import dataset_stats, format_stats

    try:
        st = dataset_stats(a.dir)
    except (ValueError, FileNotFoundError, NotADirectoryError) as e:
        die(str(e))
    if a.json:
        print(json.dumps(st))
    else:
        print(format_stats(st))
    return 0 if st["integrity_ok"] else 1


def cmd_dataset_recover(a) -> int:
    """Partial episodes (``*.mcap.partial``, left by a killed writer) -> valid ``.mcap``
    files keeping every complete sample, or quarantined; prints one line per file."""
    from data.episode import recover

    try:
        reports = recover(a.dir)
    except (ValueError, OSError) as e:
        die(str(e))
    for r in reports:
        print(f"studio: {r}", file=sys.stderr)
    print(json.dumps({"recovered": sum(r.action == "recovered" for r in reports),
                      "quarantined": sum(r.action == "quarantined" for r in reports),
                      "skipped": sum(r.action == "skipped" for r in reports),
                      "samples_kept": sum(r.samples_kept for r in reports)}))
    return 0


def cmd_dataset_export_rerun(a) -> int:
    from data.rerun_export import export_rerun

    try:
        p = export_rerun(a.dir, a.out)
    except (ValueError, FileNotFoundError, NotADirectoryError) as e:
        die(str(e))
    print(json.dumps({"rrd": str(p), "bytes": Path(p).stat().st_size}))
    return 0


#: the top-level commands register() adds (studio.cli registers only the modules a command needs)
COMMANDS = ('collect', 'dataset')
#: the subcommands of a shared group this module adds (studio.cli.wanted_modules)
SUBCOMMANDS = {'collect': ('sweep', 'wiggle', 'dataset')}


def register(sub, groups) -> None:
    from data.collect import CollectConfig
    from data.recipes import Recipe

    col = groups.get("collect", "collect labelled episodes")
    for kind, hlp in (("sweep", "automated free-space sweep around a registered goal"),
                      ("wiggle", "close-contact wiggle with the scripted operator")):
        s = col.add_parser(kind, help=hlp)
        s.add_argument("--object", required=True)
        s.add_argument("--samples", type=int, required=True)
        s.add_argument("--out", required=True)
        s.add_argument("--seed", type=int, default=0)
        config_arg(s, CollectConfig, "hz", "capture rate in simulated time")
        s.add_argument("--size", type=int, default=Recipe.image_size, help="wrist image size (px)")
        s.set_defaults(fn=cmd_collect)

    s = col.add_parser("dataset", help="a whole dataset from a recipe (resumable)")
    s.add_argument("--objects", default="train", help="names, object files, folders of them, or 'train' / 'heldout'")
    config_arg(s, Recipe, "scenes_per_object", "randomised scenes per object", flag="--scenes")
    config_arg(s, Recipe, "sweep_per_scene", "sweep samples per scene", flag="--sweep")
    config_arg(s, Recipe, "wiggle_per_scene", "wiggle samples per scene", flag="--wiggle")
    s.add_argument("--out", required=True)
    config_arg(s, Recipe, "seed")
    config_arg(s, Recipe, "image_size", "wrist image size (px)", flag="--size")
    config_arg(s, Recipe, "hz", "capture rate in simulated time")
    config_arg(s, Recipe, "cam_fovy_deg", "wrist camera vertical fov (deg)", flag="--fov")
    config_arg(s, Recipe, "cam_offsamples", "multisample anti-aliasing samples (0 = off)", flag="--msaa")
    config_arg(s, Recipe, "wiggle_rub_power",
               "rubbing gestures aim at 9 mm * u**P off the hole (2: mostly within 2 mm; "
               "1: evenly out to 9 mm, more top-face frames)")
    config_arg(s, Recipe, "wiggle_lift_to_move",
               "the scripted operator lifts the plug over the top face before a gesture "
               "aimed off the hole (else a plug in the hole stays in it)")
    config_arg(s, Recipe, "object_colors", "file: the object files' colours; random: plug and housing "
                                           "over the whole hue range per scene", choices=["file", "random"])
    config_arg(s, Recipe, "cam_jitter_mm", "per-scene wrist camera mount jitter, ± mm per axis")
    config_arg(s, Recipe, "cam_jitter_deg", "per-scene wrist camera mount rotation, up to deg")
    from studio.cli.policy import worker_flags

    worker_flags(s)
    s.set_defaults(fn=cmd_collect_dataset)

    ds = groups.get("dataset", "inspect datasets")
    s = ds.add_parser("stats", help="counts, Δp ranges and integrity checks")
    s.add_argument("dir")
    s.add_argument("--json", action="store_true")
    s.set_defaults(fn=cmd_dataset_stats)
    s = ds.add_parser("recover", help="turn partial episodes left by a killed writer into valid files")
    s.add_argument("dir")
    s.set_defaults(fn=cmd_dataset_recover)
    s = ds.add_parser("export-rerun", help="export a dataset to a rerun .rrd file")
    s.add_argument("dir")
    s.add_argument("--out", required=True)
    s.set_defaults(fn=cmd_dataset_export_rerun)
