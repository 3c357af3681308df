"""Where a local Ray cluster's start-up goes on this machine (issue 14: why 2 workers do
not pay off on a short job). Prints JSON; --out writes it.

    python bench/bench_ray_startup.py --out results/bench/ray_startup.json

One run, in a fresh process, the way `data.workers` starts Ray (one CPU, no dashboard, a
128 MiB object store): the wall time of ``import ray`` and ``ray.init``; the CPU seconds
each of Ray's processes had used once ``ray.init`` returned (from /proc, so Linux only);
the wall time until a trivial actor answers; the time that actor then spends importing
torch, MuJoCo and the policy modules (what every eval worker does before loading weights);
``ray.shutdown``. The baseline in the same run: the same imports in this process, which
the one-worker path pays as well.
"""
from __future__ import annotations

import argparse
import glob
import json
import os
import platform
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def heavy_imports() -> float:
    """Seconds to import what an eval worker imports before loading a policy."""
    t = time.perf_counter()
    import mujoco  # noqa: F401
    import torch  # noqa: F401

    import policy.checkpoint  # noqa: F401
    import policy.evaluate  # noqa: F401
    return time.perf_counter() - t


def ray_process_cpu(me: int) -> dict[str, float]:
    """CPU seconds (user + system) of this process and every process whose command line
    names Ray, keyed by a short name."""
    tick = os.sysconf("SC_CLK_TCK")
    out: dict[str, float] = {}
    for p in glob.glob("/proc/[0-9]*"):
        try:
            st = open(p + "/stat").read().rsplit(")", 1)[1].split()
            cmd = open(p + "/cmdline").read().replace("\0", " ").strip()
        except OSError:
            continue
        pid = int(p.rsplit("/", 1)[1])
        if pid != me and "ray" not in cmd:
            continue
        # a Python process by its script (argv[1]), a binary (GCS, raylet) by its executable;
        # ray::NAME workers as they name themselves. (Scanning argv for any ".py" named the
        # raylet after a script in its --python_worker_command.)
        argv = cmd.split()
        exe = argv[0].rsplit("/", 1)[-1]
        script = next((w for w in argv[1:3] if w.endswith(".py")), None)
        name = "driver" if pid == me else (script.rsplit("/", 1)[-1] if exe.startswith("python") and script
                                           else exe)
        out[name] = round(out.get(name, 0.0) + (int(st[11]) + int(st[12])) / tick, 2)
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=None)
    a = ap.parse_args()
    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
    os.environ.setdefault("MUJOCO_GL", "egl")
    t0 = time.perf_counter()
    import ray
    t_import = time.perf_counter() - t0
    t1 = time.perf_counter()
    ray.init(num_cpus=1, include_dashboard=False, object_store_memory=128 * 1024 ** 2, configure_logging=False,
             log_to_driver=False)
    t_init = time.perf_counter() - t1
    cpu = ray_process_cpu(os.getpid())

    @ray.remote(num_cpus=1)
    class Probe:
        def ping(self):
            return os.getpid()

        def imports(self):
            sys.path.insert(0, str(ROOT))
            return heavy_imports()

    t2 = time.perf_counter()
    actor = Probe.remote()
    ray.get(actor.ping.remote())
    t_actor = time.perf_counter() - t2
    t_actor_imports = ray.get(actor.imports.remote())
    t3 = time.perf_counter()
    ray.kill(actor)
    ray.shutdown()
    t_shutdown = time.perf_counter() - t3
    baseline = heavy_imports()
    out = {"bench": "ray_startup", "ray_version": ray.__version__, "machine": platform.machine(),
           "cpus": os.cpu_count(), "load_average_at_end": os.getloadavg()[0],
           "import_ray_s": round(t_import, 2), "ray_init_s": round(t_init, 2),
           "cpu_s_after_init": cpu, "cpu_s_after_init_total": round(sum(cpu.values()), 2),
           "actor_ready_s": round(t_actor, 2), "actor_imports_s": round(t_actor_imports, 2),
           "shutdown_s": round(t_shutdown, 2),
           "baseline_imports_in_driver_s": round(baseline, 2),
           "command": "python bench/bench_ray_startup.py" + (f" --out {a.out}" if a.out else "")}
    text = json.dumps(out, indent=1)
    print(text)
    if a.out:
        Path(a.out).parent.mkdir(parents=True, exist_ok=True)
        tmp = Path(a.out).with_suffix(".tmp")
        tmp.write_text(text + "\n")
        tmp.replace(a.out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
