"""Apply RULE.md: u5 or u9 as the default. Prints the figures and the verdict.
    python results/external20/decide.py"""
import json
from pathlib import Path

R = Path(__file__).parent
U = R.parents[0] / "universe"


def total(path):
    return sum(r["successes"] for r in json.loads(Path(path).read_text())["objects"])


v9 = [total(R / f"val_u9_s{s}.json") for s in range(3)]
v5 = [total(R / f"val_u5_s{s}.json") for s in range(3)]
p5 = sum(total(R / f"procval_u5_s{s}.json") for s in range(3))
p9 = sum(total(U / "hold_descend" / f"val_hold_s{s}.json") for s in range(3))
c5 = total(R / "procval_c01_u5_s0.json")
c9 = total(U / "in_hole" / "v1_c01_base_s0.json")
rule1 = sum(v5) >= sum(v9) + 10 and all(a >= b - 3 for a, b in zip(v5, v9))
rule2 = p5 >= p9 - 6
rule3 = c5 >= c9 - 4
print(f"external20 validation (360 each): u9 {sum(v9)} {v9}, u5 {sum(v5)} {v5} -> rule 1 {rule1}")
print(f"seed-2000 validation, own clearances (300): u9 {p9}, u5 {p5} -> rule 2 {rule2}")
print(f"seed-2000 validation at 0.1 mm (100): u9 {c9}, u5 {c5} -> rule 3 {rule3}")
print("default:", "u5" if rule1 and rule2 and rule3 else "u9 (unchanged)")
