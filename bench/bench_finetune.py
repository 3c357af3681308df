"""One-click fine-tuning end to end (issue 14): the same `studio finetune` with all of its
collection in one process, in turn (the default, the baseline), and with the sweep in a
second process beside the wiggle, the first rollouts and the before-evaluation
(`--parallel-collect`), in the same run, through the real CLI, the variants alternating per object.
Prints JSON; --out writes it.

    python bench/bench_finetune.py --objects round-1,doughnut --out results/bench/finetune.json

Per object and variant: the stage wall times (`stage_wall_s`; total_s is the wall clock from
registration to the after-table), the before/after successes and the data's counts. The
before-tables must be identical (the same policy, the same trial seeds); the after-tables
may differ, since the parallel sweep starts from a fresh copy of the scene and the wiggle
sees the registration's lights rather than the sweep's last ones.
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
ENV = dict(os.environ, MUJOCO_GL="egl")
VARIANTS = (("serial", []), ("parallel", ["--parallel-collect"]))


def run(obj: str, out: Path, extra: list[str]) -> tuple[float, dict]:
    t = time.perf_counter()
    p = subprocess.run([sys.executable, "-m", "studio.cli", "finetune", "--object", obj, "--out", str(out / "ft.safetensors"),
                        "--work-dir", str(out / "work"), "--json", str(out / "ft.json"), *extra],
                       capture_output=True, text=True, env=ENV, cwd=ROOT, check=False)
    wall = time.perf_counter() - t
    if p.returncode != 0:
        raise RuntimeError(f"studio finetune {obj} {extra} failed:\n{p.stderr[-3000:]}")
    return wall, json.loads((out / "ft.json").read_text())


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--objects", default="round-1")
    ap.add_argument("--init", default=None, help="default: the shipped generalist")
    ap.add_argument("--out", default=None)
    a = ap.parse_args()
    res = {"machine": {"cpu_count": os.cpu_count(), "python": platform.python_version(),
                       "load_avg_at_start": [round(x, 2) for x in os.getloadavg()]}, "objects": {}}
    sys.path.insert(0, str(ROOT))
    from sim.files import atomic_write_bytes

    def write() -> str:
        rows = res["objects"].values()
        res["total"] = {v: {"after": sum(r[v]["after"] for r in rows), "before": sum(r[v]["before"] for r in rows),
                            "total_s": round(sum(r[v]["stage_wall_s"]["total_s"] for r in rows), 1)}
                        for v, _ in VARIANTS}
        res["machine"]["load_avg_now"] = [round(x, 2) for x in os.getloadavg()]
        text = json.dumps(res, indent=1)
        if a.out:                       # after every object: a stopped run keeps what it measured
            atomic_write_bytes(a.out, (text + "\n").encode())
        return text

    with tempfile.TemporaryDirectory() as td:
        for i, obj in enumerate(a.objects.split(",")):
            row = {}
            # alternate which variant goes first, so neither always meets a warmer machine
            for label, extra in (VARIANTS if i % 2 == 0 else VARIANTS[::-1]):
                d = Path(td) / f"{obj}-{label}"
                d.mkdir()
                wall, r = run(obj, d, extra + (["--init", a.init] if a.init else []))
                row[label] = {"command_wall_s": round(wall, 1), "stage_wall_s": r["stage_wall_s"],
                              "before": r["before"]["successes"], "after": r["after"]["successes"],
                              "trials": r["after"]["trials"], "samples_by_kind": r["samples_by_kind"],
                              "_before": r["before"]}
                print(f"{obj} {label}: {row[label]['stage_wall_s']}", file=sys.stderr, flush=True)
            row["before_identical"] = row["serial"].pop("_before") == row["parallel"].pop("_before")
            row["total_ratio"] = round(row["serial"]["stage_wall_s"]["total_s"] / row["parallel"]["stage_wall_s"]["total_s"], 2)
            res["objects"][obj] = row
            write()
    print(write())
    return 0


if __name__ == "__main__":
    sys.exit(main())
