"""Scale-out on the real engines (issue 14): Ray workers for evaluation and collection,
torchrun (gloo DDP) for training, and the errors for bad input.

One local Ray cluster serves the whole module (a fixture); the CLI runs join it with
--ray-address, so Ray starts once."""
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
ENV = dict(os.environ, MUJOCO_GL="egl", RAY_USAGE_STATS_ENABLED="0")
STUDIO = [sys.executable, "-m", "studio.cli"]


def studio(*args, timeout=120, **kw):
    return subprocess.run([*STUDIO, *map(str, args)], capture_output=True, text=True, env=ENV, cwd=ROOT, check=False,
                          timeout=timeout, **kw)


@pytest.fixture(scope="module")
def ray_address():
    """A 2-CPU local Ray cluster for this module; yields its address."""
    import ray

    from data.workers import cluster

    with cluster(2) as info:
        assert info["local"] and info["cpus"] == 2
        yield ray.get_runtime_context().gcs_address


def test_eval_on_two_workers_gives_the_same_json_as_in_process(ray_address, tmp_path):
    """2 objects × 3 trials: per-object rows and every per-trial record identical for
    --workers 1 (in process, one workcell per object reused across trials) and
    --workers 2 (trials spread over two actors, each with its own workcells)."""
    from policy.evaluate import EvalConfig, evaluate
    from sim.objects import resolve_object

    args = ["eval", "--objects", "type-c,rectangle", "--trials", "3", "--controller", "oracle", "--seed", "3"]
    p2 = studio(*args, "--workers", "2", "--ray-address", ray_address, "--json", tmp_path / "w2.json")
    assert p2.returncode == 0, p2.stderr[-2000:]
    b = json.loads((tmp_path / "w2.json").read_text())
    assert b["config"]["workers"] == 2
    # --workers 1 is this in-process call (the CLI's own path)
    rows, trials = evaluate([resolve_object(n) for n in ("type-c", "rectangle")], None,
                            EvalConfig(trials=3, controller="oracle", seed=3))
    assert json.loads(json.dumps({"objects": rows, "trials": trials})) == {"objects": b["objects"],
                                                                          "trials": b["trials"]}
    assert [(t["object"], t["trial"]) for t in b["trials"]] == [(o, t) for o in ("type-c", "rectangle")
                                                               for t in range(3)]
    # the per-trial lines are printed in trial order, labelled
    lines = [ln for ln in p2.stderr.splitlines() if " trial " in ln and ("success" in ln or "fail" in ln)]
    assert [ln.split(":")[0] for ln in lines] == [f"{o} trial {t}" for o in ("type-c", "rectangle")
                                                  for t in range(3)]


def test_policy_trials_on_workers_match_in_process(ray_address, tiny_ckpt):
    """The policy path: each trial's sampler noise is its own, so the records of a
    diffusion policy do not depend on which worker ran which trial either."""
    from policy.checkpoint import load_checkpoint
    from policy.evaluate import EvalConfig, PredictorSpec, evaluate, evaluate_workers
    from policy.rollout import PolicyPredictor
    from sim.objects import resolve_object

    specs = [resolve_object("rectangle")]
    cfg = EvalConfig(trials=2, controller="direct", seed=1)   # one move per trial: fast
    pol, _ = load_checkpoint(tiny_ckpt)
    rows1, tr1 = evaluate(specs, PolicyPredictor(pol, ddim_steps=2), cfg)
    rows2, tr2 = evaluate_workers(specs, PredictorSpec(str(tiny_ckpt), ddim_steps=2), cfg, workers=2)
    assert rows1 == rows2 and tr1 == tr2
    assert tr1[0]["delta_p_pred"] != tr1[1]["delta_p_pred"]


def _dataset_summary(root: Path) -> dict:
    from data.dataset import DeltaPoseDataset

    dones = {str(p.relative_to(root)): json.loads(p.read_text()) for p in sorted(root.glob("*/scene*/DONE.json"))}
    ds = DeltaPoseDataset([root])
    # the index lists episodes in the order they were written; compare the labels as a set
    return {"dones": dones, "n": len(ds),
            "delta_p": sorted(map(tuple, np.round(np.asarray(ds.all_delta_p()), 9).tolist()))}


RECIPE = ["--objects", "rectangle,round-1", "--scenes", "2", "--sweep", "30", "--wiggle", "10", "--seed", "4"]


@pytest.fixture(scope="module")
def ref_summary(tmp_path_factory) -> dict:
    """The uninterrupted one-worker build of RECIPE (what the CLI runs with --workers 1)."""
    from data.recipes import Recipe, build

    ref = tmp_path_factory.mktemp("ref")
    build(Recipe(objects=["rectangle", "round-1"], scenes_per_object=2, sweep_per_scene=30, wiggle_per_scene=10,
                 seed=4), ref, log=lambda m: None)
    return _dataset_summary(ref)


def test_collect_dataset_on_two_workers_killed_and_resumed_matches_one_uninterrupted_run(ray_address, tmp_path,
                                                                                      ref_summary):
    out = tmp_path / "par"
    cmd = [*STUDIO, "collect", "dataset", *RECIPE, "--out", str(out), "--workers", "2", "--ray-address", ray_address]
    proc = subprocess.Popen(cmd, env=ENV, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    t0 = time.time()
    while not list(out.glob("*/scene*/DONE.json")) and time.time() - t0 < 180 and proc.poll() is None:
        time.sleep(0.05)
    proc.send_signal(signal.SIGKILL)        # the driver, mid-build
    proc.wait()
    n_done = len(list(out.glob("*/scene*/DONE.json")))
    assert 1 <= n_done < 4, f"the kill should land mid-build ({n_done} units done)"
    time.sleep(2.0)                         # the cluster ends the dead driver's workers
    # (on a loaded machine the dead driver's actors may hold the CPUs a while: a generous bound)
    p = studio("collect", "dataset", *RECIPE, "--out", out, "--workers", "2", "--ray-address", ray_address,
               timeout=300)
    assert p.returncode == 0, p.stderr[-2000:]
    res = json.loads(p.stdout.strip().splitlines()[-1])
    assert res["done_samples"] == res["samples_target"] == 4 * 40
    assert _dataset_summary(out) == ref_summary
    assert not list(out.rglob("*.partial"))


def test_collect_dataset_stopped_by_sigterm_between_units_then_finished(tmp_path, ref_summary):
    """SIGTERM to `studio collect dataset --workers 2` (its own local cluster): it stops
    handing out units, lets those in flight end, says so and exits 3; no Ray stack dump
    (Ray's failure-signal handler would take the signal and abort); the same command
    again finishes the dataset as if it had never stopped."""
    out = tmp_path / "par"
    cmd = [*STUDIO, "collect", "dataset", *RECIPE, "--out", str(out), "--workers", "2"]
    proc = subprocess.Popen(cmd, env=ENV, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    t0 = time.time()
    while not list(out.glob("*/scene*/DONE.json")) and time.time() - t0 < 180 and proc.poll() is None:
        time.sleep(0.05)
    proc.send_signal(signal.SIGTERM)
    stdout, stderr = proc.communicate(timeout=180)
    assert proc.returncode == 3, stderr[-2000:]
    assert "stopped by a signal" in stderr and "SIGTERM received" not in stderr, stderr[-2000:]
    res = json.loads(stdout.strip().splitlines()[-1])
    assert res["stopped_by_signal"] and res["done_samples"] < res["samples_target"], res
    p = studio("collect", "dataset", *RECIPE, "--out", out)
    assert p.returncode == 0, p.stderr[-2000:]
    assert _dataset_summary(out) == ref_summary
    assert not list(out.rglob("*.partial"))


@pytest.fixture(scope="module")
def tiny_data(tmp_path_factory):
    from data.recipes import Recipe, build

    out = tmp_path_factory.mktemp("tiny_data")
    build(Recipe(objects=["rectangle"], scenes_per_object=1, sweep_per_scene=24, wiggle_per_scene=8, seed=2), out,
          log=lambda m: None)
    return out


def test_two_process_gloo_ddp_training_writes_a_checkpoint_eval_loads(tiny_data, tmp_path):
    ck = tmp_path / "ddp.safetensors"
    p = studio("train", "--data", tiny_data, "--out", ck, "--steps", "3", "--batch", "4", "--width", "8",
               "--val-every", "3", "--ckpt-every", "2", "--nproc", "2", timeout=180)
    assert p.returncode == 0, p.stderr[-3000:]
    summary = json.loads(p.stdout.strip().splitlines()[-1])
    assert summary["world_size"] == 2 and summary["steps"] == 3 and summary["device"] == "cpu"
    meta = json.loads(ck.with_suffix(".json").read_text())
    assert meta["train_summary"]["steps"] == 3 and "world_size" not in meta["train_summary"]  # one-process format
    assert not list(tmp_path.rglob("*.tmp"))
    p = studio("eval", "--checkpoint", ck, "--objects", "rectangle", "--trials", "1", "--controller", "direct",
               "--json", tmp_path / "e.json")
    assert p.returncode == 0, p.stderr[-2000:]
    assert json.loads((tmp_path / "e.json").read_text())["objects"][0]["trials"] == 1


# ------------------------------------------------------------------------- bad input
def test_bad_worker_flags_are_refused_before_anything_is_written(tmp_path):
    p = studio("eval", "--objects", "rectangle", "--trials", "1", "--controller", "oracle", "--workers", "0",
               "--json", tmp_path / "e.json")
    assert p.returncode == 2 and "--workers must be an integer >= 1, got 0" in p.stderr, p.stderr[-1000:]
    assert not (tmp_path / "e.json").exists()
    p = studio("collect", "dataset", "--objects", "rectangle", "--scenes", "1", "--sweep", "5", "--wiggle", "2",
               "--out", tmp_path / "d", "--ray-address", "not an address")
    assert p.returncode == 2 and "--ray-address must be 'auto', HOST:PORT or ray://HOST:PORT" in p.stderr
    assert not (tmp_path / "d").exists()


def test_an_unreachable_ray_address_is_a_clear_error():
    """In a fresh process (this one is connected to the module's cluster): a bounded wait
    and a WorkerError naming the address."""
    code = ("from data.workers import WorkerError, cluster\n"
            "try:\n    cluster(1, '127.0.0.1:9', connect_timeout_s=4).__enter__()\n"
            "except WorkerError as e:\n    print('ERR', e)\n")
    t0 = time.time()
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=ENV, cwd=ROOT, timeout=60, check=False)
    assert "ERR cannot connect to the Ray cluster at '127.0.0.1:9'" in p.stdout, (p.stdout, p.stderr[-1000:])
    assert time.time() - t0 < 40


def test_a_world_size_that_does_not_divide_the_batch_is_refused(tiny_data, tmp_path):
    ck = tmp_path / "x.safetensors"
    p = studio("train", "--data", tiny_data, "--out", ck, "--steps", "2", "--batch", "4", "--nproc", "3")
    assert p.returncode == 2 and "batch 4 is not divisible by the world size 3" in p.stderr, p.stderr[-1000:]
    # the same check inside a rank that torchrun started (its environment), before the data is read
    env = dict(ENV, WORLD_SIZE="3", RANK="0", LOCAL_RANK="0", LOCAL_WORLD_SIZE="3")
    p = subprocess.run([*STUDIO, "train", "--data", str(tiny_data), "--out", str(ck), "--steps", "2", "--batch", "4"],
                       capture_output=True, text=True, env=env, cwd=ROOT, timeout=120, check=False)
    assert p.returncode == 2 and "not divisible by the world size 3" in p.stderr, p.stderr[-1000:]
    assert not list(tmp_path.iterdir())


_HYBRID = r'''
import json, os, sys, threading, time
import ray
from data.workers import map_units, prestart

DRIVER = os.getpid()      # cloudpickle sends the functions of __main__ with this value

def setup(tag):
    if os.getpid() != DRIVER and MARK:
        open(MARK, "w").close()               # an actor is up
    return {"tag": tag, "pid": os.getpid()}

def unit(state, x):
    time.sleep(0.4)
    # WAIT: the driver's units after the first wait (up to 90 s) for an actor, so that on a
    # loaded machine, where Ray can take longer to start than the whole job, both still run
    # units and the sharing is what is tested
    end = time.monotonic() + 90
    while MARK and x > 0 and state["pid"] == DRIVER and not os.path.exists(MARK) and time.monotonic() < end:
        time.sleep(0.1)
    if x == FAIL:
        raise ValueError(f"bad unit {x}")
    return [x, x * x, state["pid"]]

FAIL = int(sys.argv[2])
MARK = sys.argv[3]
n = int(sys.argv[1])
seen = []
prestart(2)
try:
    out = map_units(setup, ("t",), unit, list(range(n)), workers=2, on_result=lambda i, r: seen.append(i),
                    label=lambda x: f"#{x}")
    print(json.dumps({"out": out, "seen": seen, "driver": os.getpid(), "ray_up": ray.is_initialized(),
                      "threads": sorted(t.name for t in threading.enumerate())}))
except Exception as e:
    print(json.dumps({"error": f"{type(e).__name__}: {e}", "ray_up": ray.is_initialized()}))
'''


def _hybrid(n: int, fail: int = -1, actor_mark: str = "") -> dict:
    """map_units over n units in a fresh driver; actor_mark: a file path that makes the
    driver's units (after the first) wait for an actor's set-up to create it."""
    p = subprocess.run([sys.executable, "-c", _HYBRID, str(n), str(fail), actor_mark], capture_output=True, text=True,
                       env=ENV, cwd=ROOT, timeout=120, check=False)
    assert p.returncode == 0, p.stderr[-2000:]
    return json.loads(p.stdout.strip().splitlines()[-1])


def test_a_local_run_shares_units_between_the_driver_and_a_ray_actor(tmp_path):
    """--workers 2 without an address: the driver runs units while Ray starts and one
    actor takes the rest; results in item order, reported in order, Ray down after."""
    r = _hybrid(16, actor_mark=str(tmp_path / "actor_up"))
    assert [o[:2] for o in r["out"]] == [[x, x * x] for x in range(16)]
    assert r["seen"] == list(range(16))
    pids = {o[2] for o in r["out"]}
    assert r["driver"] in pids and len(pids) == 2, pids      # both the driver and an actor ran units
    assert not r["ray_up"] and "ray-prestart" not in r["threads"] and "ray-dispatch" not in r["threads"]


def test_a_job_shorter_than_rays_start_up_finishes_in_the_driver():
    r = _hybrid(2)
    assert [o[:2] for o in r["out"]] == [[0, 0], [1, 1]] and {o[2] for o in r["out"]} == {r["driver"]}


def test_a_unit_failing_in_the_driver_or_an_actor_is_named():
    r = _hybrid(10, fail=0)         # unit 0 runs in the driver, first
    assert r["error"].startswith("WorkerError: unit #0 failed") and "bad unit 0" in r["error"], r
    assert not r["ray_up"]
    r = _hybrid(40, fail=39)        # the last unit: whichever worker takes it
    assert "unit #39 failed" in r["error"] and "bad unit 39" in r["error"], r


def test_a_local_cluster_that_will_not_start_leaves_every_unit_to_the_driver():
    """Ray's node start-up can time out on a loaded machine ("The current node timed out
    during startup", seen under a load of 9 on 2 cores): the driver, a worker itself, runs
    every unit and says why; the results are those of any other run."""
    code = ("import json, logging\nfrom data import workers\n"
            "def boom(ray, kw, timeout_s):\n    raise Exception('The current node timed out during startup.')\n"
            "workers._init_with_timeout = boom\n"
            "def setup():\n    return {}\n"
            "def sq(state, x):\n    return x * x\n"
            "print(json.dumps(workers.map_units(setup, (), sq, list(range(6)), workers=2)))\n")
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=ENV, cwd=ROOT, timeout=60,
                       check=False)
    assert p.returncode == 0, p.stderr[-2000:]
    assert json.loads(p.stdout.strip().splitlines()[-1]) == [x * x for x in range(6)]
    assert "cannot connect to a local Ray cluster: Exception: The current node timed out during startup" in p.stderr
    assert "running the remaining units in this process" in p.stderr


def test_a_local_cluster_is_refused_without_rays_token_authentication():
    """Ray binds its ports on every interface; without its token nothing may start."""
    p = subprocess.run([sys.executable, "-c", "from data.workers import cluster, WorkerError\n"
                        "try:\n    cluster(1).__enter__()\nexcept WorkerError as e:\n    print('ERR', e)\n"],
                       capture_output=True, text=True, env=dict(ENV, RAY_AUTH_MODE="disabled"), cwd=ROOT,
                       timeout=60, check=False)
    assert "ERR Ray token authentication is off (RAY_AUTH_MODE=disabled)" in p.stdout, (p.stdout, p.stderr[-800:])
