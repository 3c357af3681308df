"""c2f with the shipped policy at a given tracking dead band (WorkcellConfig.track_deadband_m)
on the clearance experiment's objects (rectangle, round-1, type-c, key; 10 trials, seed 0,
the zero-shot seeds), at the given clearances. Prints one line per clearance.

    MUJOCO_GL=egl .venv/bin/python tools/track_deadband.py DEADBAND_M CLEARANCES_MM
    e.g. tools/track_deadband.py 0.0015 0.1,0.5
"""
from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def main() -> int:
    if len(sys.argv) != 3:
        print(__doc__, file=sys.stderr)
        return 2
    db = float(sys.argv[1])
    clearances = [float(x) for x in sys.argv[2].split(",")]
    from dataclasses import replace

    from data.recipes import expand_objects
    from policy.checkpoint import DEFAULT_CHECKPOINT, load_checkpoint
    from policy.evaluate import EvalConfig, evaluate, make_workcell
    from policy.rollout import PolicyPredictor
    from sim.workcell import Workcell

    pol, _ = load_checkpoint(DEFAULT_CHECKPOINT)
    specs = expand_objects(["rectangle", "round-1", "type-c", "key"])
    for c in clearances:
        cfg = EvalConfig(trials=10, controller="c2f", seed=0, clearance_mm=c)
        pred = PolicyPredictor(pol, seed=0)

        def with_band(spec):
            # The evaluation's workcell with this dead band (the workcell config is the
            # only place the band is set).
            wc = make_workcell(spec, cfg, pred)
            band = Workcell(spec, replace(wc.cfg, track_deadband_m=db), seed=0)
            wc.close()
            return band

        rows, _ = evaluate(specs, pred, cfg, workcell=with_band)
        print(f"dead band {db * 1e3:.1f} mm, clearance {c} mm: {sum(r['successes'] for r in rows)}/40 "
              f"{[(r['object'], r['successes']) for r in rows]}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
