"""Whole datasets from a recipe: for each object, several randomised scenes, each with
its goal registered by the scripted insertion, an automated sweep and scripted wiggle.

Resumable and crash-safe: every (object, scene) unit writes into its own folder and marks
it done with an atomic `DONE.json`; a rerun skips done units and redoes unfinished ones
from scratch (their partial files are moved aside first), so a killed build loses at most
the unit in progress.
"""
from __future__ import annotations

import json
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
    hz: float = 15.0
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


def build_scenes(specs: list[ObjectSpec], scenes_per_object: int, out: Path, seed: int,
                 wc_cfg: WorkcellConfig, per_unit: int, collect: Callable, *, kind: str,
                 cancel: threading.Event | None = None, log=None) -> dict:
    """The resumable unit loop every scene-based dataset shares: for each (object, scene)
    unit, a folder with a randomised scene (seed `seed * 100003 + i`), its scripted goal
    registration and whatever `collect(wc, unit_dir, goal, unit_seed, base, spec)` writes
    there. `collect` returns (DONE record, cancelled); a finished unit is marked by an
    atomic DONE.json and skipped on a rerun, an unfinished one (a crash) is redone whole,
    a scene whose registration fails is skipped and reported. Returns {"units",
    "samples_target", "done_samples", "failures", "wall_s"}."""
    log = log or (lambda msg: print(msg, file=sys.stderr, flush=True))
    units = [(s, k) for s in specs for k in range(scenes_per_object)]
    total = len(units) * per_unit
    done_samples = 0
    t0 = time.time()
    failures = []
    for i, (spec, k) in enumerate(units):
        if cancel is not None and cancel.is_set():
            break
        unit = out / spec.name / f"scene{k:02d}"
        marker = unit / "DONE.json"
        if marker.exists():
            done_samples += per_unit
            continue
        if unit.exists():       # unfinished by a crash: redo it whole
            shutil.rmtree(unit)
        unit.mkdir(parents=True)
        unit_seed = seed * 100003 + i
        wc = Workcell(spec, wc_cfg, seed=unit_seed)
        try:
            rng = np.random.default_rng(unit_seed)
            wc.randomize(rng)
            try:
                goal = register_auto(wc, rng)
            except RuntimeError as e:
                failures.append(f"{spec.name} scene {k}: {e}")
                log(f"{kind}: skipping {spec.name} scene {k}: {e}")
                shutil.rmtree(unit)
                continue
            goal.save(unit / "goal.json")
            record, cancelled = collect(wc, unit, goal, unit_seed, done_samples, spec)
        finally:
            wc.close()
        if cancelled:
            break
        atomic_write_json(marker, {**record, "goal_error_mm": goal.error_mm, "seed": unit_seed})
        done_samples += per_unit
        log(f"{kind}: {spec.name} scene {k} done ({done_samples}/{total} samples, "
            f"{done_samples / max(time.time() - t0, 1e-9):.0f}/s)")
    return {"units": len(units), "samples_target": total, "done_samples": done_samples,
            "failures": failures, "wall_s": round(time.time() - t0, 1)}


def build(recipe: Recipe, out_dir: str | Path, *, progress=None,
          cancel: threading.Event | None = None, log=None) -> dict:
    """Build (or finish building) the dataset. Returns a summary; writes RECIPE.json."""
    cfg = CollectConfig(hz=recipe.hz, wiggle_rub_power=recipe.wiggle_rub_power,  # validates first
                        wiggle_lift_to_move=recipe.wiggle_lift_to_move)
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise NotADirectoryError(f"dataset path {out} exists and is not a directory")
    out.mkdir(parents=True, exist_ok=True)
    (out / "RECIPE.json").write_text(json.dumps(recipe.to_dict(), indent=1))
    specs = expand_objects(recipe.objects)
    per_unit = recipe.sweep_per_scene + recipe.wiggle_per_scene
    total = len(specs) * recipe.scenes_per_object * per_unit

    def collect(wc, unit, goal, seed, base, spec):
        def prog(done, tot, info, _base=base):
            if progress is not None:
                progress(_base + done, total, {"object": spec.name, "scene": unit.name})

        r1 = collect_sweep(wc, unit, recipe.sweep_per_scene, goal, seed=seed, cfg=cfg, progress=prog,
                           cancel=cancel)
        r2 = collect_wiggle(wc, unit, recipe.wiggle_per_scene, goal, seed=seed + 1, cfg=cfg,
                            progress=lambda d, t, inf: prog(r1["samples"] + d, t, inf), cancel=cancel)
        return {"sweep": r1["samples"], "wiggle": r2["samples"]}, r1["cancelled"] or r2["cancelled"]

    return build_scenes(specs, recipe.scenes_per_object, out, recipe.seed, recipe.workcell_config(), per_unit,
                        collect, kind="recipe", cancel=cancel, log=log)
