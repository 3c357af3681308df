"""How rerun's own web viewer copes with a long evaluation's recording (issue 16): the time
until the viewer shows a rollout file's blueprint, for one trial (the baseline, in the same
run) and for N trials with the shipped blueprint (`data.rerun_export.tabbed_trials`: at most
`ROLLOUT_TABS` tabs, failures first) and, unless --no-uncapped, with one tab per trial (what
the files held before the cap). Prints JSON; --out writes it.

    .venv/bin/python bench/bench_rerun_viewer.py --trials 150 --out results/bench/rerun_viewer.json

The trials are synthetic but shaped like `studio eval --rrd`'s: 12 iterations each, 32
diffusion samples per iteration, two 96 x 96 wrist views per iteration, every tenth trial
failed. The viewer is the one bundled in rerun-sdk, served on loopback, in headless Chromium
under SwiftShader (`tools/rerun_screenshot.screenshot`, which waits until the viewer holds
the first trial's entities and exactly the blueprint's views, stable over three frames).
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

ITERS = 12


def synthetic_trials(n: int, seed: int = 0) -> list[dict]:
    """n trials in `data.rerun_export.record_trials`' form, every tenth failed."""
    rng = np.random.default_rng(seed)
    out = []
    for k in range(n):
        ticks = [{"t_sim": 0.4 * (i + 1), "phase": 1 if i < 4 else 2 if i < 9 else 3,
                  "p_meas": [0.5, 0.0, 0.1 - 0.005 * i, 0.0], "delta_p_pred": [0.01, 0.0, -0.02, 0.1],
                  "delta_p_true": [0.012, 0.001, -0.02, 0.09], "samples": rng.normal(0, 0.01, (32, 4))}
                 for i in range(ITERS)]
        images = [(rng.integers(0, 255, (96, 96, 3), np.uint8), rng.integers(0, 255, (96, 96, 3), np.uint8))
                  for _ in range(ITERS)]
        out.append({"trial": k, "ticks": ticks, "goal": [0.5, 0.0, 0.04, 0.0], "object_name": "usb-3",
                    "images": images, "success": k % 10 != 9})
    return out


def measure(rrd: Path, png: Path, timeout: float) -> dict:
    from data.rerun_export import blueprint_views
    from tools.rerun_screenshot import screenshot

    views = len(blueprint_views(rrd))
    t0 = time.monotonic()
    try:
        info = screenshot(rrd, png, timeout=timeout)
        return {"views": views, "rrd_mb": round(rrd.stat().st_size / 2**20, 1), "started_s": info["started_s"],
                "loaded_s": info["loaded_s"], "total_s": info["total_s"], "ok": True}
    except Exception as e:            # a viewer that never shows the layout is the finding, not a crash
        return {"views": views, "rrd_mb": round(rrd.stat().st_size / 2**20, 1), "ok": False,
                "after_s": round(time.monotonic() - t0, 1), "error": f"{type(e).__name__}: {str(e)[:300]}"}


def main(argv=None) -> int:
    import data.rerun_export as rx

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--trials", type=int, default=150)
    ap.add_argument("--timeout", type=float, default=420.0, help="s the viewer gets per file")
    ap.add_argument("--no-uncapped", action="store_true", help="skip the one-tab-per-trial file")
    ap.add_argument("--out", type=Path)
    a = ap.parse_args(argv)
    res = {"python": platform.python_version(), "cpu_count": os.cpu_count(), "load_avg": os.getloadavg(),
           "trials": a.trials, "iterations_per_trial": ITERS, "rollout_tabs": rx.ROLLOUT_TABS, "runs": {}}
    with tempfile.TemporaryDirectory(prefix="bench_rerun_") as d:
        d = Path(d)
        one = rx.record_trials(d / "one.rrd", synthetic_trials(1))
        res["runs"]["1 trial (baseline)"] = measure(one, d / "one.png", a.timeout)
        trials = synthetic_trials(a.trials)
        capped = rx.record_trials(d / "capped.rrd", trials)
        res["runs"][f"{a.trials} trials, <= {rx.ROLLOUT_TABS} tabs"] = measure(capped, d / "capped.png", a.timeout)
        if not a.no_uncapped:
            cap = rx.ROLLOUT_TABS
            rx.ROLLOUT_TABS = a.trials         # the blueprint as before the cap: a tab per trial
            try:
                full = rx.record_trials(d / "full.rrd", trials)
            finally:
                rx.ROLLOUT_TABS = cap
            res["runs"][f"{a.trials} trials, a tab each"] = measure(full, d / "full.png", a.timeout)
    text = json.dumps(res, indent=2)
    print(text)
    if a.out:
        a.out.parent.mkdir(parents=True, exist_ok=True)
        a.out.write_text(text + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
