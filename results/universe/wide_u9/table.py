"""Per-object table of `studio eval --json` outputs, one column per checkpoint, seeds summed.

    python results/universe/wide_u9/table.py DIR PREFIX LABEL=TAG [LABEL=TAG ...]

reads DIR/PREFIX_TAG_s{0,1,2}.json (those present), e.g.
`python results/universe/wide_u9/table.py results/universe/wide_u9 wideval u5=u5 u9=u9`."""
import json
import sys
from pathlib import Path

d, prefix, cols = Path(sys.argv[1]), sys.argv[2], [a.split("=", 1) for a in sys.argv[3:]]
data = {}
for label, tag in cols:
    runs = [json.loads(p.read_text()) for s in range(3) if (p := d / f"{prefix}_{tag}_s{s}.json").exists()]
    data[label] = runs
objs = [o["object"] for o in data[cols[0][0]][0]["objects"]]
clear = {o["object"]: o["clearance_mm"] for o in data[cols[0][0]][0]["objects"]}
print("| object | clearance mm | " + " | ".join(f"{l} (per seed)" for l, _ in cols) + " |")
print("|---|---|" + "---|" * len(cols))
for name in objs:
    cells = []
    for label, _ in cols:
        per = [next(o["successes"] for o in r["objects"] if o["object"] == name) for r in data[label]]
        n = sum(next(o["trials"] for o in r["objects"] if o["object"] == name) for r in data[label])
        cells.append(f"{sum(per)}/{n} ({', '.join(map(str, per))})")
    print(f"| {name} | {clear[name]:g} | " + " | ".join(cells) + " |")
tot = []
for label, _ in cols:
    per = [sum(o["successes"] for o in r["objects"]) for r in data[label]]
    n = sum(sum(o["trials"] for o in r["objects"]) for r in data[label])
    near = sum(sum(o["within_5mm"] for o in r["objects"]) for r in data[label])
    tot.append(f"**{sum(per)}/{n}** ({', '.join(map(str, per))}); < 5 mm {near}")
print("| **total** | | " + " | ".join(tot) + " |")
