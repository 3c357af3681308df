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
    from sim import scene

    # run_eval builds its own WorkcellConfig: give every one made in this process the band.
    init = scene.WorkcellConfig.__init__

    def init_with_band(self, *a, **k):
        init(self, *a, **k)
        self.track_deadband_m = db

    scene.WorkcellConfig.__init__ = init_with_band
    assert scene.WorkcellConfig().track_deadband_m == db

    from data.recipes import expand_objects
    from policy.rollout import PolicyPredictor
    from studio.cli_policy import load_policy, run_eval

    pol, _, _ = load_policy(None)
    specs = expand_objects(["rectangle", "round-1", "type-c", "key"])
    for c in clearances:
        rows, _ = run_eval(specs, 10, controller="c2f", predictor=PolicyPredictor(pol, seed=0), seed=0,
                           clearance_mm=c)
        print(f"dead band {db * 1e3:.1f} mm, clearance {c} mm: {sum(r['successes'] for r in rows)}/40 "
              f"{[(r['object'], r['successes']) for r in rows]}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
