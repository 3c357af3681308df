"""Scale-out benchmark (issue 14): the same work with 1 and 2 workers / processes, baselines
in the same run, each through the real CLI (start-up included). Prints JSON; --out writes it.

    python bench/bench_scale.py --out results/bench/scale.json

- ``eval``: `studio eval` of the same trials (shipped checkpoint, c2f) with --workers 1
  (in process) and --workers 2 (local Ray cluster): wall seconds, ratio, and whether the
  per-object rows and per-trial records are identical.
- ``collect``: `studio collect dataset` of sweep-only units with --workers 1 and 2:
  labelled samples/s over the whole command and over the build loop alone (no start-up).
- ``train``: `studio train` on that data, one process against --nproc 2 (torchrun, gloo
  DDP, the batch split over the ranks): samples/s of the training loop.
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
ENV = dict(os.environ, MUJOCO_GL="egl", RAY_USAGE_STATS_ENABLED="0")


def log(*a):
    print(*a, file=sys.stderr, flush=True)


def studio(*args) -> tuple[float, str]:
    """Run the CLI; (wall s, stdout). Raises with the stderr tail on failure."""
    t = time.perf_counter()
    p = subprocess.run([sys.executable, "-m", "studio.cli", *map(str, args)], capture_output=True, text=True, check=False,
                       env=ENV, cwd=ROOT)
    wall = time.perf_counter() - t
    if p.returncode != 0:
        raise RuntimeError(f"studio {' '.join(map(str, args))} failed:\n{p.stderr[-3000:]}")
    return wall, p.stdout


def bench_eval(tmp: Path, objects: str, trials: int) -> dict:
    out = {"objects": objects, "trials_per_object": trials}
    res = {}
    for w in (1, 2):
        wall, _ = studio("eval", "--objects", objects, "--trials", trials, "--seed", 7, "--workers", w,
                         "--json", tmp / f"eval{w}.json")
        res[w] = json.loads((tmp / f"eval{w}.json").read_text())
        out[f"wall_s_{w}_workers"] = round(wall, 1)
        log(f"eval: {w} worker(s) {wall:.1f} s")
    out["ratio"] = round(out["wall_s_1_workers"] / out["wall_s_2_workers"], 2)
    out["rows_identical"] = res[1]["objects"] == res[2]["objects"]
    out["trials_identical"] = res[1]["trials"] == res[2]["trials"]
    out["successes"] = sum(r["successes"] for r in res[1]["objects"])
    return out


def bench_collect(tmp: Path, objects: str, scenes: int, sweep: int) -> dict:
    out = {"objects": objects, "scenes_per_object": scenes, "sweep_per_scene": sweep}
    for w in (1, 2):
        d = tmp / f"data{w}"
        wall, stdout = studio("collect", "dataset", "--objects", objects, "--scenes", scenes, "--sweep", sweep,
                              "--wiggle", 0, "--seed", 3, "--out", d, "--workers", w)
        res = json.loads(stdout.strip().splitlines()[-1])
        n = res["done_samples"]
        out[f"{w}_workers"] = {"samples": n, "wall_s": round(wall, 1), "build_s": res["wall_s"],
                               "samples_per_s": round(n / wall, 1),
                               "samples_per_s_build": round(n / max(res["wall_s"], 1e-9), 1)}
        log(f"collect: {w} worker(s) {out[f'{w}_workers']}")
    a, b = (sorted(p.read_text() for p in (tmp / f"data{w}").glob("*/scene*/DONE.json")) for w in (1, 2))
    out["done_records_identical"] = a == b
    out["ratio"] = round(out["2_workers"]["samples_per_s"] / out["1_workers"]["samples_per_s"], 2)
    return out


def bench_train(tmp: Path, data: Path, steps: int, batch: int, width: int) -> dict:
    out = {"steps": steps, "batch": batch, "width": width, "image_size": 96}
    for n in (1, 2):
        extra = ["--nproc", n] if n > 1 else []
        wall, stdout = studio("train", "--data", data, "--out", tmp / f"train{n}.safetensors", "--steps", steps,
                              "--batch", batch, "--width", width, "--val-every", 0, "--ckpt-every", 0,
                              "--preload", *extra)
        s = json.loads(stdout.strip().splitlines()[-1])
        out[f"{n}_procs"] = {"samples_per_s": round(s["samples_per_s"], 1), "loop_wall_s": round(s["wall_s"], 1),
                             "command_wall_s": round(wall, 1), "threads_per_rank": s["threads"],
                             "final_loss": round(s["final_loss"], 4)}
        log(f"train: {n} process(es) {out[f'{n}_procs']}")
    out["ratio"] = round(out["2_procs"]["samples_per_s"] / out["1_procs"]["samples_per_s"], 2)
    return out


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", default=None, help="write the JSON here too")
    ap.add_argument("--eval-objects", default="type-c,rectangle")
    ap.add_argument("--eval-trials", type=int, default=10, help="per object (2 objects x 10 = 20 trials)")
    ap.add_argument("--collect-objects", default="rectangle,round-1")
    ap.add_argument("--collect-scenes", type=int, default=2)
    ap.add_argument("--collect-sweep", type=int, default=1000)
    ap.add_argument("--train-steps", type=int, default=20)
    ap.add_argument("--train-batch", type=int, default=32)
    ap.add_argument("--train-width", type=int, default=32)
    ap.add_argument("--sections", default="eval,collect,train", help="which of eval,collect,train to run")
    a = ap.parse_args()
    sections = set(a.sections.split(","))
    t0 = time.time()
    with tempfile.TemporaryDirectory() as td:
        tmp = Path(td)
        res = {"machine": {"cpu_count": os.cpu_count(), "python": platform.python_version(),
                           "processor": platform.processor() or platform.machine(),
                           "load_avg_at_start": [round(x, 2) for x in os.getloadavg()]}}
        res["complete"] = False

        def save():                 # after every section: a stopped run keeps what it measured
            res["machine"]["load_avg_now"] = [round(x, 2) for x in os.getloadavg()]
            res["total_wall_s"] = round(time.time() - t0, 1)
            if a.out:
                sys.path.insert(0, str(ROOT))
                from sim.files import atomic_write_bytes

                atomic_write_bytes(a.out, (json.dumps(res, indent=1) + "\n").encode())

        if "eval" in sections:
            res["eval"] = bench_eval(tmp, a.eval_objects, a.eval_trials)
            save()
        if "collect" in sections:
            res["collect"] = bench_collect(tmp, a.collect_objects, a.collect_scenes, a.collect_sweep)
            save()
        if "train" in sections:
            if "collect" not in sections:       # training data of its own (one unit)
                studio("collect", "dataset", "--objects", "rectangle", "--scenes", 1, "--sweep", 300,
                       "--wiggle", 0, "--out", tmp / "data1")
            res["train"] = bench_train(tmp, tmp / "data1", a.train_steps, a.train_batch, a.train_width)
        res["complete"] = sections >= {"eval", "collect", "train"}
        save()
    print(json.dumps(res, indent=1))


if __name__ == "__main__":
    main()
