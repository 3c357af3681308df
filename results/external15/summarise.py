"""Per-object table of one or more sets of `studio eval --json` outputs (one per seed).

    python results/external15/summarise.py NAME=GLOB [NAME=GLOB ...]

e.g. `paper='results/external15/eval_seed?.json'`. Prints a markdown table: per object the
successes of each set summed over its seeds, then the totals and objects >= 27/30."""
import glob
import json
import sys

sets = {}
for arg in sys.argv[1:]:
    name, pattern = arg.split("=", 1)
    files = sorted(glob.glob(pattern))
    per, tot, n, near = {}, [], 0, 0
    for f in files:
        rows = json.load(open(f))["objects"]
        tot.append(sum(r["successes"] for r in rows))
        n += sum(r["trials"] for r in rows)
        near += sum(r["within_5mm"] for r in rows)
        for r in rows:
            per.setdefault(r["object"], []).append(r["successes"])
    sets[name] = (per, tot, n, near, len(files))
names = list(sets)
objs = sorted(next(iter(sets.values()))[0])
print("| object | " + " | ".join(f"{k} (seeds)" for k in names) + " |")
print("|---|" + "---|" * len(names))
for o in objs:
    print(f"| {o} | " + " | ".join(f"{sum(sets[k][0][o])} ({', '.join(map(str, sets[k][0][o]))})" for k in names) + " |")
print("| **total** | " + " | ".join(f"**{sum(sets[k][1])}/{sets[k][2]}** ({', '.join(map(str, sets[k][1]))})" for k in names) + " |")
print("| < 5 mm | " + " | ".join(f"{sets[k][3]}/{sets[k][2]}" for k in names) + " |")
print("| objects at >= 90 % | " + " | ".join(f"{sum(sum(v) >= 0.9 * 10 * sets[k][4] for v in sets[k][0].values())}/{len(objs)}" for k in names) + " |")
