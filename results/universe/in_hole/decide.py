"""Apply RULE.md to the six validation tables in this folder; prints the table and the verdict.
    python results/universe/in_hole/decide.py"""
import json
from pathlib import Path

R = Path(__file__).parent


def load(name):
    d = json.loads((R / f"{name}.json").read_text())
    return d, sum(r["successes"] for r in d["objects"]), sum(r["within_1cm"] for r in d["objects"])


rows, ok = [], True
gain = 0
for v in ("v1_c01", "v2_wide", "v3_own"):
    (db, b, b1), (dc, c, c1) = load(f"{v}_base_s0"), load(f"{v}_hole_s0")
    changed = [(rb["object"], rb["successes"], rc["successes"]) for rb, rc in zip(db["objects"], dc["objects"])
               if rb["successes"] != rc["successes"]]
    rows.append((v, b, c, b1, c1, changed))
    if v != "v3_own":
        gain += c - b
    ok &= c >= b - 2
v3 = rows[2]
ok &= gain >= 3 and v3[4] >= v3[3] - 1
for v, b, c, b1, c1, ch in rows:
    print(f"{v}: baseline {b}/100 (<1 cm {b1}), candidate {c}/100 (<1 cm {c1}); objects that changed: {ch}")
print(f"V1 + V2 gain {gain:+d}; adopt: {ok}")
