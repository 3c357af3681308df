"""Apply RULE2.md: the second candidate (reversals_to_damp=2) against the present default.

    python3 results/universe/damp/decide2.py
"""
import json
from pathlib import Path

R = Path(__file__).resolve().parent


def total(names):
    return sum(sum(o["successes"] for o in json.loads((R / f"{n}.json").read_text())["objects"]) for n in names)


sets = [("external20 validation half, seeds 0-2 (360)", [f"ext20val_{{}}_s{s}" for s in range(3)], 163),
        ("procedural validation, own clearances, seeds 0-2 (300)", [f"procval_{{}}_s{s}" for s in range(3)], 289),
        ("procedural validation at 0.1 mm, seed 0 (100)", ["procval_c01_{}_s0"], 73),
        ("wide validation, seed 0 (100)", ["wideval_{}_s0"], 81)]
ok, sum1, sum2 = True, 0, 0
for what, names, floor in sets:
    a, b = total(n.format("damp") for n in names), total(n.format("damp2") for n in names)
    sum1, sum2 = sum1 + a, sum2 + b
    ok &= b >= floor
    print(f"{what}: candidate {b} (floor {floor}: {'met' if b >= floor else 'NOT met'}), present default {a}")
print(f"total over the four: candidate {sum2}, present default {sum1}")
ok &= sum2 >= sum1
print("decision:", "reversals_to_damp=2 becomes the default" if ok else "the present default stays (reversals_to_damp=1)")
