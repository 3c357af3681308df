"""One-click fine-tuning end to end (issue 14): the same `studio finetune` with the
before-evaluation after the collection (`--no-overlap-before`, the baseline) and beside it
(the default), in the same run, through the real CLI. Prints JSON; --out writes it.

    python bench/bench_finetune.py --objects round-1 --out results/bench/finetune.json

Per object and variant: the stage wall times (`stage_wall_s`; total_s is the wall clock from
the click to the after-table), the before/after successes, and whether the two variants'
tables are identical (they must be: the overlap changes when the evaluation runs, not what).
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
VARIANTS = (("serial", ["--no-overlap-before"]), ("overlap", []))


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
    ap.add_argument("--out", default=None)
    a = ap.parse_args()
    res = {"machine": {"cpu_count": os.cpu_count(), "python": platform.python_version(),
                       "load_avg_at_start": [round(x, 2) for x in os.getloadavg()]}, "objects": {}}
    with tempfile.TemporaryDirectory() as td:
        for obj in a.objects.split(","):
            row = {}
            for label, extra in VARIANTS:
                d = Path(td) / f"{obj}-{label}"
                d.mkdir()
                wall, r = run(obj, d, extra)
                row[label] = {"command_wall_s": round(wall, 1), "stage_wall_s": r["stage_wall_s"],
                              "before": r["before"]["successes"], "after": r["after"]["successes"],
                              "trials": r["after"]["trials"], "_tables": (r["before"], r["after"])}
                print(f"{obj} {label}: {row[label]['stage_wall_s']}", file=sys.stderr, flush=True)
            row["tables_identical"] = row["serial"].pop("_tables") == row["overlap"].pop("_tables")
            row["total_ratio"] = round(row["serial"]["stage_wall_s"]["total_s"] / row["overlap"]["stage_wall_s"]["total_s"], 2)
            res["objects"][obj] = row
    res["machine"]["load_avg_now"] = [round(x, 2) for x in os.getloadavg()]
    text = json.dumps(res, indent=1)
    if a.out:
        sys.path.insert(0, str(ROOT))
        from sim.files import atomic_write_bytes

        atomic_write_bytes(a.out, (text + "\n").encode())
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
