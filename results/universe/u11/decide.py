"""Apply RULE.md to u11's validation runs.

    python3 results/universe/u11/decide.py
"""
import json
from pathlib import Path

R = Path(__file__).resolve().parent


def total(names):
    return sum(sum(o["successes"] for o in json.loads((R / f"{n}.json").read_text())["objects"]) for n in names)


rows = [("external20 validation half, seeds 0-2 (360)", [f"ext20val_u11_s{s}" for s in range(3)], 169, 157),
        ("procedural validation, own clearances, seeds 0-2 (300)", [f"procval_u11_s{s}" for s in range(3)], 286, 292),
        ("procedural validation at 0.1 mm, seed 0 (100)", ["procval_c01_u11_s0"], 71, 75),
        ("wide validation, seed 0 (100)", ["wideval_u11_s0"], 79, 83)]
ok = True
for what, names, need, base in rows:
    got = total(names)
    ok &= got >= need
    print(f"{what}: u11 {got}, needs >= {need} (u9 {base}): {'met' if got >= need else 'NOT met'}")
print("decision:", "u11 becomes the default" if ok else "u9 stays the default")
