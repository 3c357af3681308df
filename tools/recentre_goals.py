"""Re-register every scene of a recipe-built dataset with the centring registration and
write the new goals as index overrides (labels change; no file is rewritten).

    MUJOCO_GL=egl .venv/bin/python tools/recentre_goals.py DATASET_DIR [--dry-run]

Datasets built before `GuidedParams.centre_s` registered the plug pressed onto a wall of
its clearance (0.49 mm in world +x on average, the direction the compliant arm leans under
a downward push), so every label carried that bias. Each unit's scene is rebuilt from the
recipe's seed exactly as `data.recipes.build` drew it (checked against the stored socket
pose), the scripted registration runs again, and its goal overrides the unit's episodes.
The files keep their own goal: `DatasetIndex.clear_goal` (or the API's relabel with
`clear`) restores it.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def main(argv=None) -> int:
    from data.goal import GoalRecord, register_auto
    from data.index import DatasetIndex
    from data.recipes import Recipe, expand_objects
    from sim.workcell import Workcell

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("dataset")
    ap.add_argument("--dry-run", action="store_true")
    a = ap.parse_args(argv)
    root = Path(a.dataset)
    rfile = root / "RECIPE.json"
    if not rfile.is_file():
        sys.exit(f"{rfile} not found: only recipe-built datasets can be re-registered scene by scene")
    d = json.loads(rfile.read_text())
    known = set(Recipe.__dataclass_fields__)
    recipe = Recipe(**{k: v for k, v in d.items() if k in known})
    # Episodes without camera fields in the recipe were recorded at the old defaults.
    recipe.cam_fovy_deg = float(d.get("cam_fovy_deg", 90.0))
    recipe.cam_offsamples = int(d.get("cam_offsamples", 0))
    units = [(s, k) for s in expand_objects(recipe.objects) for k in range(recipe.scenes_per_object)]
    moved = []
    with DatasetIndex(root) as ix:
        rows = ix.episodes()
        for i, (spec, k) in enumerate(units):
            unit = root / spec.name / f"scene{k:02d}"
            if not (unit / "DONE.json").exists():
                continue
            old = GoalRecord.load(unit / "goal.json")
            seed = recipe.seed * 100003 + i
            wc = Workcell(spec, recipe.workcell_config(), seed=seed)
            rng = np.random.default_rng(seed)
            wc.randomize(rng)
            if not np.allclose(wc.socket_pose, old.T_world_socket, atol=1e-9):
                sys.exit(f"{unit}: the rebuilt scene's socket {wc.socket_pose} is not the recorded "
                         f"{old.T_world_socket}; refusing to relabel")
            new = register_auto(wc, rng)
            wc.close()
            ids = [r.episode_id for r in rows if Path(r.relpath).parts[:2] == (spec.name, f"scene{k:02d}")]
            shift = (np.asarray(new.p_goal[:2]) - np.asarray(old.p_goal[:2])) * 1000
            moved.append(float(np.hypot(*shift)))
            print(f"{spec.name} scene {k}: {len(ids)} episodes, goal error {old.error_mm:.3f} -> "
                  f"{new.error_mm:.3f} mm (moved {moved[-1]:.3f} mm)", flush=True)
            if not a.dry_run and ids:
                ix.set_goal(ids, new.p_goal, note=f"recentred registration, goal error {new.error_mm} mm")
    print(json.dumps({"units": len(moved), "median_shift_mm": round(float(np.median(moved)), 3) if moved else None,
                      "dry_run": a.dry_run}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
