"""The coarse-to-fine controller driven by the *true* Δp: the ceiling of controller + arm
on given objects (is a failure the policy's reading, or the physics?).

    MUJOCO_GL=egl .venv/bin/python tools/gt_c2f.py doughnut,round-2 --trials 20 --seed 0 --json OUT
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from sim.objects import resolve_object  # noqa: E402
from sim.pose import ominus  # noqa: E402
from studio.cli_policy import run_eval  # noqa: E402
import sim.workcell as W  # noqa: E402


class TruthPredictor:
    """(img_a, img_b) -> (1, 4) true Δp of the workcell run_eval builds (images unused)."""

    camera = None

    def __init__(self):
        self.wc = None
        orig = W.Workcell.__init__
        me = self

        def init(wc, *a, **k):
            orig(wc, *a, **k)
            me.wc = wc
        W.Workcell.__init__ = init   # run_eval builds its own workcell: remember it

    def __call__(self, img_a, img_b):
        wc = self.wc
        return ominus(wc.goal_true(), wc.tcp_pose(), wc.symmetry)[None]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("objects")
    ap.add_argument("--trials", type=int, default=20)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", default=None)
    a = ap.parse_args()
    pred = TruthPredictor()
    rows = []
    for name in a.objects.split(","):
        r, trials = run_eval([resolve_object(name)], a.trials, controller="c2f", predictor=pred, seed=a.seed)
        rows.append({**r[0], "failures": [{"seed": t["seed"], "final_error_mm": t["final_error_mm"],
                                           "phases": t["phases"]} for t in trials if not t["success"]]})
        print(f"{name}: {r[0]['successes']}/{r[0]['trials']}, mean steps {r[0]['mean_steps']}", flush=True)
    out = {"command": "tools/gt_c2f.py " + " ".join(sys.argv[1:]), "objects": rows}
    if a.json:
        Path(a.json).write_text(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
