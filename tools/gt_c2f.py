"""The coarse-to-fine controller driven by the *true* Δp: the ceiling of controller + arm
on given objects (is a failure the policy's reading, or the physics?).

    MUJOCO_GL=egl .venv/bin/python tools/gt_c2f.py doughnut,round-2 --trials 20 --seed 0 --json OUT
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from sim.objects import resolve_object  # noqa: E402
from sim.pose import ominus  # noqa: E402
from policy.evaluate import EvalConfig, evaluate, make_workcell  # noqa: E402
from sim.files import atomic_write_json  # noqa: E402


class TruthPredictor:
    """(img_a, img_b) -> (1, 4) true Δp of the workcell it is evaluated in (images unused)."""

    camera = None

    def __init__(self):
        self.wc = None

    def workcell(self, cfg: EvalConfig):
        """The evaluation's workcell builder: builds the default one and keeps it."""
        def build(spec):
            self.wc = make_workcell(spec, cfg, None)
            return self.wc
        return build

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
        cfg = EvalConfig(trials=a.trials, controller="c2f", seed=a.seed)
        r, trials = evaluate([resolve_object(name)], pred, cfg, workcell=pred.workcell(cfg))
        rows.append({**r[0], "failures": [{"seed": t["seed"], "final_error_mm": t["final_error_mm"],
                                           "phases": t["phases"]} for t in trials if not t["success"]]})
        print(f"{name}: {r[0]['successes']}/{r[0]['trials']}, mean steps {r[0]['mean_steps']}", flush=True)
    out = {"command": "tools/gt_c2f.py " + " ".join(sys.argv[1:]), "objects": rows}
    if a.json:
        atomic_write_json(a.json, out, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
