"""The fine-tune table of results/external15/finetune.sh: per object, zero-shot over seeds
0-2 (eval_seed*.json), `studio finetune`'s before -> after at the registered socket, its
stage times, and the fine-tuned checkpoint over seeds 0-2 (the socket moved per trial).

    python results/external15/finetune_table.py
"""
import json
from pathlib import Path

D = Path(__file__).resolve().parent
zs = {}
for s in range(3):
    for r in json.load(open(D / f"eval_seed{s}.json"))["objects"]:
        zs.setdefault(r["object"], []).append(r["successes"])
print("| object | zero-shot, 30 scenes | fine-tune: before → after (registered socket) | collect / train / evals / total s | fine-tuned, 30 scenes |")
print("|---|---|---|---|---|")
tot = [0, 0, 0, 0]
for f in sorted(D.glob("finetune/*.json")):
    if "_after_" in f.name:
        continue
    o = f.stem
    ft = json.load(open(f))
    after = [json.load(open(p))["objects"][0]["successes"] for p in sorted(D.glob(f"finetune/{o}_after_seed?.json"))]
    b, a = ft["before"]["successes"], ft["after"]["successes"]
    w = ft["stage_wall_s"]
    evals = w.get("eval_before_s", 0) + w.get("eval_after_s", 0)
    print(f"| {o} | {sum(zs[o])} ({', '.join(map(str, zs[o]))}) | {b} → {a} | "
          f"{w['collect_s']:.0f} / {w['train_s']:.0f} / {evals:.0f} / {w['total_s']:.0f} | "
          f"{sum(after)} ({', '.join(map(str, after))}){'' if len(after) == 3 else ' (incomplete)'} |")
    tot = [tot[0] + sum(zs[o]), tot[1] + b, tot[2] + a, tot[3] + sum(after)]
print(f"| **total** | {tot[0]} | {tot[1]} → {tot[2]} | | {tot[3]} |")
