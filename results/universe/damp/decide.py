"""Apply RULE.md to the validation runs: prints each criterion and the decision.

    python3 results/universe/damp/decide.py
"""
import json
from pathlib import Path

R = Path(__file__).resolve().parent


def total(names):
    n = 0
    for name in names:
        d = json.loads((R / f"{name}.json").read_text())
        n += sum(o["successes"] for o in d["objects"])
    return n


rows = [("external20 validation half, seeds 0-2 (360)", total(f"ext20val_damp_s{s}" for s in range(3)), 163, 157),
        ("procedural validation, own clearances, seeds 0-2 (300)", total(f"procval_damp_s{s}" for s in range(3)), 289, 292),
        ("procedural validation at 0.1 mm, seed 0 (100)", total(["procval_c01_damp_s0"]), 73, 75),
        ("wide validation, seed 0 (100)", total(["wideval_damp_s0"]), 81, 83)]
ok = True
for what, got, need, base in rows:
    ok &= got >= need
    print(f"{what}: damp {got}, needs >= {need} (default {base}): {'met' if got >= need else 'NOT met'}")
print("decision:", "damp_reversals becomes the default" if ok else "the default controller stays")
