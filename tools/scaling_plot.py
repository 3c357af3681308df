"""The data-scaling curve: success on the validation objects against the number of
training objects, from results/universe/scaling/val_nN.json (see docs/RESULTS.md for the
runs that made them), or from val_nN_sS.json, one per evaluation seed (tools/scaling_curve.py),
summed per N with each seed's rate kept. Writes the plot and a JSON summary.

    python tools/scaling_plot.py [--dir results/universe/scaling] [--title "..."]
"""
from __future__ import annotations

import argparse
import json
import re
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--dir", default=str(ROOT / "results" / "universe" / "scaling"))
    ap.add_argument("--title", default="800 steps from v8, batch 32 (small budget)")
    a = ap.parse_args()
    d = Path(a.dir)
    by_n: dict[int, dict] = {}
    for f in d.glob("val_n*.json"):
        m = re.fullmatch(r"val_n(\d+)(?:_s(\d+))?", f.stem)
        if m is None:
            continue
        objs = json.loads(f.read_text())["objects"]
        r = by_n.setdefault(int(m.group(1)), {"n_objects": int(m.group(1)), "successes": 0, "trials": 0, "seeds": {}})
        k, t = sum(o["successes"] for o in objs), sum(o["trials"] for o in objs)
        r["successes"] += k
        r["trials"] += t
        r["seeds"][m.group(2) or "0"] = [k, t]
    rows = [by_n[n] for n in sorted(by_n)]
    if not rows:
        print(f"no val_n*.json in {d}", file=sys.stderr)
        return 1
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import matplotlib.ticker

    fig, ax = plt.subplots(figsize=(5, 3.2), dpi=120)
    xs = [r["n_objects"] for r in rows]
    ys = [100.0 * r["successes"] / r["trials"] for r in rows]
    ax.plot(xs, ys, "o-")
    for x, r in zip(xs, rows):          # each seed's rate, where there are several
        if len(r["seeds"]) > 1:
            ax.plot([x] * len(r["seeds"]), [100.0 * k / t for k, t in r["seeds"].values()], "_", color="grey")
    for r, x, y in zip(rows, xs, ys):
        ax.annotate(f"{r['successes']}/{r['trials']}", (x, y), textcoords="offset points", xytext=(0, 6),
                    ha="center", fontsize=8)
    ax.set_xscale("log")
    ax.set_xticks(xs, [str(x) for x in xs])
    ax.xaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
    ax.set_xlabel("training objects (20 paper + N-20 procedural)")
    ax.set_ylabel("success on 20 validation objects (%)")
    ax.set_title(a.title, fontsize=9)
    ax.set_ylim(0, 100)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(d / "scaling.png")
    from sim.files import atomic_write_json

    atomic_write_json(d / "scaling.json", {"rows": rows})
    for r in rows:
        print(json.dumps(r))
    return 0


if __name__ == "__main__":
    sys.exit(main())
