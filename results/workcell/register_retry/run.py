"""Guided insertion tried up to three times per scene (session 17), on the six generated
objects whose goal registration failed in u10's collection (`results/universe/u10/run17.sh`):
5 scenes each (seeds 0-4), the same scene for each try, a new start error per try.

    MUJOCO_GL=egl .venv/bin/python results/workcell/register_retry/run.py
"""
import json
import sys
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parents[2]))

from sim.files import atomic_write_json  # noqa: E402
from sim.guided import guided_insertion  # noqa: E402
from sim.objects import load_object_file  # noqa: E402
from sim.workcell import Workcell  # noqa: E402

rows = []
for f in sorted((HERE / "objects").glob("*.toml")):
    spec = load_object_file(f)
    scenes = []
    for seed in range(5):
        wc = Workcell(spec, seed=seed)
        rng = np.random.default_rng(seed)
        wc.randomize(rng)
        tries = []
        for _ in range(3):
            r = guided_insertion(wc, rng)
            tries.append({"inserted": r.inserted, "depth_mm": r.depth_mm})
            if r.inserted:
                break
        wc.close()
        scenes.append({"seed": seed, "tries": tries})
    first = sum(s["tries"][0]["inserted"] for s in scenes)
    within = sum(s["tries"][-1]["inserted"] for s in scenes)
    rows.append({"object": spec.name, "clearance_mm": spec.socket.clearance_mm, "depth_mm": spec.socket.depth_mm,
                 "first_try": first, "within_3": within, "scenes": scenes})
    print(f"{spec.name}: {first}/5 at the first try, {within}/5 within 3", flush=True)
atomic_write_json(HERE / "result.json", {"command": "results/workcell/register_retry/run.py", "objects": rows}, indent=1)
print(f"total: {sum(r['first_try'] for r in rows)}/30 first try, {sum(r['within_3'] for r in rows)}/30 within 3")
