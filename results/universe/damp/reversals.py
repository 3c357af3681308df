"""Count coarse-phase swings in evaluation traces: a trial "swings" when four or more
consecutive phase-1 iterations turn the predicted Δxy by more than 120°.

    python3 results/universe/damp/reversals.py results/external20/val_u9_s*.json results/external20/test_u9_s*.json results/external17/eval_u9hold_s*.json

Prints (success, swings) counts and the swinging failures per file.
"""
import collections
import json
import sys

import numpy as np

tot = collections.Counter()
for f in sys.argv[1:]:
    for t in json.load(open(f))["trials"]:
        p, ph = np.array(t["delta_p_pred"]), t["phases"]
        flips = sum(1 for i in range(1, len(p)) if ph[i] == 1 and ph[i - 1] == 1
                    and np.dot(p[i, :2], p[i - 1, :2]) < -0.5 * np.linalg.norm(p[i, :2]) * np.linalg.norm(p[i - 1, :2]))
        swings = flips >= 4
        tot[f"success={t['success']} swings={swings}"] += 1
        if swings and not t["success"]:
            tot["swinging failure: " + t["object"].split("/")[-1]] += 1
for k, v in sorted(tot.items()):
    print(k, v)
