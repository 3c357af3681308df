"""Whole datasets from a recipe: for each object, several randomised scenes, each with
its goal registered by the scripted insertion, an automated sweep and scripted wiggle.

Resumable and crash-safe: every (object, scene) unit writes into its own folder and marks
it done with an atomic `DONE.json`; a rerun skips done units and redoes unfinished ones
from scratch (their partial files are moved aside first), so a killed build loses at most
the unit in progress.
"""
from __future__ import annotations

import shutil
import sys
import threading
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from data.collect import CollectConfig, collect_sweep, collect_wiggle
from data.goal import register_auto
from sim.files import atomic_write_json
from sim.errors import ObjectFileError
from sim.objects import ObjectSpec, library, resolve_object
from sim.scene import WorkcellConfig
from sim.workcell import Workcell


@dataclass
class Recipe:
    """Paper-like mix: about 80 % sweep and 20 % close-contact wiggle samples."""

    objects: list[str] = field(default_factory=lambda: ["train"])   # names, paths, "train", "heldout"
    scenes_per_object: int = 4
    sweep_per_scene: int = 1000
    wiggle_per_scene: int = 250
    seed: int = 0
    image_size: int = 96
    hz: float = CollectConfig.hz
    cam_fovy_deg: float = WorkcellConfig.cam_fovy_deg      # wrist camera fov (deg)
    cam_offsamples: int = WorkcellConfig.cam_offsamples    # MSAA samples (0 = aliased)
    wiggle_rub_power: float = CollectConfig.wiggle_rub_power  # reach of the rubbing gestures
    wiggle_lift_to_move: bool = CollectConfig.wiggle_lift_to_move
    # Training-only scene randomisation (WorkcellConfig's switches; the defaults keep the
    # object files' colours and the nominal camera mounts).
    object_colors: str = WorkcellConfig.object_colors
    cam_jitter_mm: float = WorkcellConfig.cam_jitter_mm
    cam_jitter_deg: float = WorkcellConfig.cam_jitter_deg

    def to_dict(self) -> dict:
        return asdict(self)

    def workcell_config(self) -> WorkcellConfig:
        """The workcell every scene of this recipe is collected in (image size, cameras,
        training randomisation)."""
        return WorkcellConfig(image_size=self.image_size, cam_fovy_deg=self.cam_fovy_deg,
                              cam_offsamples=self.cam_offsamples, object_colors=self.object_colors,
                              cam_jitter_mm=self.cam_jitter_mm, cam_jitter_deg=self.cam_jitter_deg)


def expand_objects(names: list[str]) -> list[ObjectSpec]:
    """Names, object file paths, folders of object files (every *.toml, sorted) and the
    library's "train" / "heldout" -> [ObjectSpec]."""
    out: list[ObjectSpec] = []
    for n in names:
        if n in ("train", "heldout"):
            out += [o for o in library() if o.split == n]
        elif Path(n).is_dir():
            files = sorted(Path(n).glob("*.toml"))
            if not files:
                raise ObjectFileError(f"{n}: folder holds no .toml object files")
            out += [resolve_object(str(f)) for f in files]
        else:
            out.append(resolve_object(n))
    return out


Collector = Callable[..., tuple[dict, bool]]


def _run_unit(collect: Collector, spec: ObjectSpec, k: int, unit_seed: int, unit: Path, wc_cfg: WorkcellConfig,
              base: int = 0, progress: Callable | None = None, cancel: threading.Event | None = None) -> dict:
    """One (object, scene) unit from scratch: {"status": "done" | "failed" | "cancelled",
    "record" (the DONE record) | "error"}. Idempotent: a partial folder is removed first,
    so a unit lost with a killed worker is simply run again."""
    if unit.exists():       # unfinished by a crash: redo it whole
        shutil.rmtree(unit)
    unit.mkdir(parents=True)
    wc = Workcell(spec, wc_cfg, seed=unit_seed)
    try:
        rng = np.random.default_rng(unit_seed)
        wc.randomize(rng)
        try:
            goal = register_auto(wc, rng)
        except RuntimeError as e:
            shutil.rmtree(unit)
            return {"status": "failed", "error": f"{spec.name} scene {k}: {e}"}
        goal.save(unit / "goal.json")
        record, cancelled = collect(wc, unit, goal, unit_seed, base, spec, progress, cancel)
    finally:
        wc.close()
    if cancelled:
        return {"status": "cancelled"}
    record = {**record, "goal_error_mm": goal.error_mm, "seed": unit_seed}
    atomic_write_json(unit / "DONE.json", record)
    return {"status": "done", "record": record}


def _unit_on_worker(collect: Collector, item: tuple) -> dict:
    """data.workers unit: (spec, k, unit_seed, unit dir, workcell config) -> _run_unit's result."""
    spec, k, unit_seed, unit, wc_cfg = item
    return _run_unit(collect, spec, k, unit_seed, unit, wc_cfg)


def build_scenes(specs: list[ObjectSpec], scenes_per_object: int, out: Path, seed: int,
                 wc_cfg: WorkcellConfig, per_unit: int, setup: Callable[..., Collector], setup_args: tuple, *,
                 kind: str, progress: Callable | None = None, cancel: threading.Event | None = None, log=None,
                 workers: int = 1, address: str | None = None) -> dict:
    """The resumable unit loop every scene-based dataset shares: for each (object, scene)
    unit, a folder with a randomised scene (seed `seed * 100003 + i`, i the unit's index
    in (object, scene) order, whatever the number of workers), its scripted goal
    registration and whatever the collector writes there. A finished unit is marked by
    an atomic DONE.json and skipped on a rerun, an unfinished one (a crash, a killed
    worker) is redone whole, a scene whose registration fails is skipped and reported.

    setup(*setup_args) -> collect(wc, unit_dir, goal, unit_seed, base, spec, progress,
    cancel) -> (DONE record, cancelled): a module-level function, so that each Ray
    worker (workers > 1 or an `address`, see data.workers) builds its collector once (a
    policy, say); one worker runs in this process. progress(done, total, info) counts
    samples (within a unit in process; per finished unit on workers). Returns {"units",
    "samples_target", "done_samples", "failures", "wall_s", "workers"}."""
    from data.workers import map_units, uses_ray

    log = log or (lambda msg: print(msg, file=sys.stderr, flush=True))
    units = [(s, k) for s in specs for k in range(scenes_per_object)]
    total = len(units) * per_unit
    t0 = time.time()
    failures: list[str] = []
    todo = []
    done_samples = 0
    for i, (spec, k) in enumerate(units):
        unit = out / spec.name / f"scene{k:02d}"
        if (unit / "DONE.json").exists():
            done_samples += per_unit
        else:
            todo.append((spec, k, seed * 100003 + i, unit, wc_cfg))
    state = {"done": done_samples}

    def finished(item, res) -> None:
        spec, k = item[0], item[1]
        if res["status"] == "failed":
            failures.append(res["error"])
            log(f"{kind}: skipping {res['error']}")
        elif res["status"] == "done":
            state["done"] += per_unit
            if progress is not None:
                progress(state["done"], total, {"object": spec.name, "scene": f"scene{k:02d}"})
            log(f"{kind}: {spec.name} scene {k} done ({state['done']}/{total} samples, "
                f"{state['done'] / max(time.time() - t0, 1e-9):.0f}/s)")

    if uses_ray(workers, address):
        map_units(setup, setup_args, _unit_on_worker, todo, workers=workers, address=address, cancel=cancel,
                  ordered=False, on_result=lambda j, res: finished(todo[j], res),
                  label=lambda it: f"{it[0].name} scene {it[1]}")
    else:
        collect = setup(*setup_args)
        for item in todo:
            if cancel is not None and cancel.is_set():
                break
            spec, k, unit_seed, unit, cfg = item
            base = state["done"]

            def prog(done, tot, info, _base=base):
                if progress is not None:
                    progress(_base + done, total, info)

            res = _run_unit(collect, spec, k, unit_seed, unit, cfg, base, prog, cancel)
            if res["status"] == "cancelled":
                break
            finished(item, res)
    return {"units": len(units), "samples_target": total, "done_samples": state["done"],
            "failures": failures, "wall_s": round(time.time() - t0, 1), "workers": workers}


def recipe_collector(recipe_dict: dict) -> Collector:
    """The collector of a recipe's unit: its sweep, then its wiggle (build_scenes' setup)."""
    recipe = Recipe(**recipe_dict)
    cfg = CollectConfig(hz=recipe.hz, wiggle_rub_power=recipe.wiggle_rub_power,
                        wiggle_lift_to_move=recipe.wiggle_lift_to_move)

    def collect(wc, unit, goal, seed, base, spec, progress, cancel):
        def prog(done, tot, info):
            if progress is not None:
                progress(done, tot, {"object": spec.name, "scene": unit.name})

        r1 = collect_sweep(wc, unit, recipe.sweep_per_scene, goal, seed=seed, cfg=cfg, progress=prog,
                           cancel=cancel)
        r2 = collect_wiggle(wc, unit, recipe.wiggle_per_scene, goal, seed=seed + 1, cfg=cfg,
                            progress=lambda d, t, inf: prog(r1["samples"] + d, t, inf), cancel=cancel)
        return {"sweep": r1["samples"], "wiggle": r2["samples"]}, r1["cancelled"] or r2["cancelled"]

    return collect


def build(recipe: Recipe, out_dir: str | Path, *, progress=None,
          cancel: threading.Event | None = None, log=None, workers: int = 1, address: str | None = None) -> dict:
    """Build (or finish building) the dataset. Returns a summary; writes RECIPE.json.
    workers / address: spread the (object, scene) units over Ray workers (data.workers);
    the units, their seeds and so the samples are the same for any number."""
    from data.workers import check_workers

    check_workers(workers, address)
    CollectConfig(hz=recipe.hz, wiggle_rub_power=recipe.wiggle_rub_power,  # validates first
                  wiggle_lift_to_move=recipe.wiggle_lift_to_move)
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise NotADirectoryError(f"dataset path {out} exists and is not a directory")
    specs = expand_objects(recipe.objects)
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_json(out / "RECIPE.json", recipe.to_dict(), indent=1)
    per_unit = recipe.sweep_per_scene + recipe.wiggle_per_scene
    return build_scenes(specs, recipe.scenes_per_object, out, recipe.seed, recipe.workcell_config(), per_unit,
                        recipe_collector, (recipe.to_dict(),), kind="recipe", progress=progress, cancel=cancel,
                        log=log, workers=workers, address=address)
