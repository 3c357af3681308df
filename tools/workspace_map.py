"""Success over the workspace: where in the socket's range and from which start offset a
policy fails (blind spots show as clusters of red).

    .venv/bin/python tools/workspace_map.py RESULT.json [RESULT.json ...] --out map.png [--json bins.json]

Reads the per-trial records of `studio eval --json` files (each has its socket pose and
start pose) and draws two panels: the socket's (x, y) coloured by success, and success
rate against the start's horizontal offset from the socket. With --json it also writes
the success rate per socket-x band and per offset band.
"""
from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from sim.files import atomic_write_json  # noqa: E402


def load_trials(paths: list[str]) -> list[dict]:
    out = []
    for p in paths:
        d = json.loads(Path(p).read_text())
        for t in d.get("trials", []):
            if "socket_pose" in t and "start" in t:
                out.append(t)
    if not out:
        raise SystemExit(f"no per-trial records with socket_pose and start in {paths}")
    return out


def bands(trials: list[dict], key, edges: list[float]) -> list[dict]:
    rows = []
    for lo, hi in zip(edges[:-1], edges[1:]):
        sel = [t for t in trials if lo <= key(t) < hi]
        rows.append({"lo": lo, "hi": hi, "trials": len(sel), "successes": sum(t["success"] for t in sel),
                     "rate": round(sum(t["success"] for t in sel) / len(sel), 3) if sel else None})
    return rows


def offset_cm(t: dict) -> float:
    s, p = t["socket_pose"], t["start"]
    return math.hypot(p[0] - s[0], p[1] - s[1]) * 100


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("results", nargs="+")
    ap.add_argument("--out", required=True, help="PNG")
    ap.add_argument("--json", default=None, help="also write the banded success rates here")
    a = ap.parse_args()
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    trials = load_trials(a.results)
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(11, 4.4))
    ok = [t for t in trials if t["success"]]
    # One marker per socket placement (the paired mode repeats placements across objects):
    # colour = success rate there, size = trials there.
    spots: dict[tuple, list[bool]] = {}
    for t in trials:
        spots.setdefault((round(t["socket_pose"][0], 3), round(t["socket_pose"][1], 3)), []).append(t["success"])
    xs, ys = zip(*spots)
    rate = [sum(v) / len(v) for v in spots.values()]
    size = [12 + 10 * len(v) for v in spots.values()]
    sc = ax1.scatter(xs, ys, c=rate, s=size, cmap="RdYlGn", vmin=0, vmax=1, edgecolors="k", linewidths=0.4)
    fig.colorbar(sc, ax=ax1, label="success rate at that placement")
    ax1.set_xlabel("socket x (m, world)")
    ax1.set_ylabel("socket y (m, world)")
    ax1.set_title(f"socket position ({len(spots)} placements)")
    ax1.set_aspect("equal")
    x_edges = [0.45, 0.50, 0.55, 0.60, 0.65 + 1e-9]
    off_edges = [0.0, 2.0, 3.0, 3.5, 4.0, 4.5, 5.0, 5.5, 6.0, 100.0]
    xb = bands(trials, lambda t: t["socket_pose"][0], x_edges)
    ob = bands(trials, offset_cm, off_edges)
    ax2.bar(range(len(ob)), [b["rate"] or 0 for b in ob], color="tab:blue")
    ax2.set_xticks(range(len(ob)), [f"{b['lo']:.1f}-{min(b['hi'], 9.9):.1f}\n(n={b['trials']})" for b in ob],
                   fontsize=8)
    ax2.set_ylim(0, 1.05)
    ax2.set_xlabel("start offset from the socket (cm, horizontal)")
    ax2.set_ylabel("success rate")
    ax2.set_title("start offset")
    fig.suptitle(f"{len(ok)}/{len(trials)} over {len({t['object'] for t in trials})} objects")
    fig.tight_layout()
    Path(a.out).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(a.out, dpi=110)
    if a.json:
        atomic_write_json(a.json, {"command": "tools/workspace_map.py " + " ".join(sys.argv[1:]),
                                   "socket_x_bands": xb, "offset_bands": ob})
    for b in xb:
        print(f"socket x {b['lo']:.2f}-{b['hi']:.2f} m: {b['successes']}/{b['trials']}")
    for b in ob:
        print(f"offset {b['lo']:.1f}-{b['hi']:.1f} cm: {b['successes']}/{b['trials']}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
