"""The coarse-to-fine controller in the real workcell, the baselines, perturbation, and the
`studio eval` / `studio train` contracts."""
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from hypothesis import given, settings
from hypothesis import strategies as st

from policy.model import AGGREGATES
from policy.rollout import InsertionRollout, RolloutConfig, aggregate_delta, mean_delta
from sim.pose import wrap_angle
from sim.objects import resolve_object
from sim.workcell import Workcell

ROOT = Path(__file__).resolve().parents[1]
ENV = dict(os.environ, MUJOCO_GL="egl")


def _gt_predictor(box, wc):
    return lambda a, b: box["r"].true_delta(wc.tcp_pose())[None]


def test_c2f_with_true_delta_inserts_and_records_phases():
    wc = Workcell(resolve_object("rectangle"))
    ok = 0
    for seed in range(5):
        box = {}
        r = InsertionRollout(wc, _gt_predictor(box, wc), RolloutConfig(controller="c2f"), seed=seed)
        box["r"] = r
        s = r.run()
        ok += s["success"]
        assert s["phases"][0] == 1, "starts 3-6 cm away: coarse alignment first"
        assert set(s["phases"]) <= {1, 2, 3}
        assert len(s["delta_p_pred"]) == len(s["phases"]) == s["steps"]
        off = np.array(s["start"]) - wc.goal_true()
        assert 0.03 - 1e-6 <= np.hypot(off[0], off[1]) <= 0.06 + 1e-6 and 0.06 <= off[2] <= 0.10
    assert ok >= 4


def _biased_predictor(box, wc, bias_m):
    """True Δp with a constant error of bias_m along the TCP's x axis (an estimate that
    is off by more than the 0.5 mm clearance, as every learned one sometimes is)."""
    return lambda a, b: (box["r"].true_delta(wc.tcp_pose()) + np.array([bias_m, 0.0, 0.0, 0.0]))[None]


def test_direct_motion_misses_on_an_estimate_c2f_recovers_from():
    """The paper's motion-planner ablation: moving straight to an estimate 2.5 mm off (beyond the 1 mm chamfer)
    leaves the plug on the top face; c2f's contact wiggle finds the hole from the same one."""
    wc = Workcell(resolve_object("rectangle"))
    ok = {"direct": 0, "c2f": 0}
    for ctrl in ok:
        for seed in range(3):
            box = {}
            r = InsertionRollout(wc, _biased_predictor(box, wc, 0.0025), RolloutConfig(controller=ctrl), seed=seed)
            box["r"] = r
            ok[ctrl] += r.run()["success"]
    assert ok["direct"] == 0 and ok["c2f"] >= 2, ok


def test_perturbation_moves_socket_once():
    wc = Workcell(resolve_object("type-c"))
    box = {}
    r = InsertionRollout(wc, _gt_predictor(box, wc), RolloutConfig(controller="c2f", perturb=True), seed=3)
    box["r"] = r
    s0 = wc.socket_pose.copy()
    s = r.run()
    assert s["perturbed_at"] is not None
    moved = np.hypot(*(wc.socket_pose[:2] - s0[:2]))
    assert 0.009 <= moved <= 0.031


def test_eval_at_a_fixed_socket_keeps_it_there():
    """Fine-tuning is judged at the registered socket: every trial keeps that socket pose
    while the start pose still changes; without socket_pose each trial draws a new one."""
    from policy.evaluate import run_eval

    pose = np.array([0.52, 0.03, 0.02, 0.4])
    spec = resolve_object("round-1")
    _, fixed = run_eval([spec], 2, controller="oracle", predictor=None, seed=5, socket_pose=pose)
    assert all(np.allclose(t["socket_pose"], pose, atol=1e-5) for t in fixed)
    assert not np.allclose(fixed[0]["start"], fixed[1]["start"])
    _, moved = run_eval([spec], 2, controller="oracle", predictor=None, seed=5)
    assert not np.allclose(moved[0]["socket_pose"], moved[1]["socket_pose"])


def test_mean_delta_wraps_yaw_on_symmetry_circle():
    s = np.array([[0, 0, 0, np.pi / 2 - 0.05], [0, 0, 0, -np.pi / 2 + 0.05]])
    assert abs(abs(mean_delta(s, 2)[3]) - np.pi / 2) < 0.06   # not 0: both are near ±90°
    assert mean_delta(s, 0)[3] == 0.0


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 8), st.integers(3, 40), st.integers(0, 2 ** 31 - 1), st.floats(-np.pi, np.pi))
def test_aggregates_agree_on_tight_samples_and_resist_an_outlier_mode(symmetry, k, seed, yaw0):
    """Samples tightly around one Δp: every aggregate is that Δp (yaw on its symmetry circle,
    also across the ±π/n seam). A third of the samples in a second mode 8 mm away: the median
    and the trimmed mean stay within 1 mm of the main mode, where the mean moves ~2.7 mm."""
    rng = np.random.default_rng(seed)
    n = max(symmetry, 1)
    true = np.array([0.004, -0.002, -0.010, float(wrap_angle(yaw0, n)) if symmetry else 0.0])
    s = true + rng.normal(0, [1e-5, 1e-5, 1e-5, 1e-4], size=(k, 4))
    for how in AGGREGATES:
        got = aggregate_delta(s, symmetry, how)
        assert np.allclose(got[:3], true[:3], atol=5e-5), (how, got)
        assert abs(float(wrap_angle(got[3] - true[3], n))) < 1e-3, (how, got, true)
        if symmetry == 0:
            assert got[3] == 0.0
    if k >= 6:
        s2 = s.copy()
        s2[: k // 3, 0] += 0.008
        assert abs(aggregate_delta(s2, symmetry, "mean")[0] - true[0]) > 0.0015
        for how in ("median", "trimmed"):
            assert abs(aggregate_delta(s2, symmetry, how)[0] - true[0]) < 0.001, how


def test_aggregate_is_a_checkpoint_setting_with_the_mean_for_old_ones():
    from policy.model import PolicyConfig

    assert PolicyConfig().aggregate == "mean"
    assert PolicyConfig.from_dict({**PolicyConfig().to_dict(), "aggregate": "median"}).aggregate == "median"
    old = PolicyConfig().to_dict()
    old.pop("aggregate")            # a sidecar written before the field existed
    assert PolicyConfig.from_dict(old).aggregate == "mean"
    with pytest.raises(ValueError, match="aggregate"):
        PolicyConfig(aggregate="mode")
    with pytest.raises(ValueError, match="aggregate"):
        aggregate_delta(np.zeros((4, 4)), 1, "mode")


def test_an_ensemble_pools_each_members_samples_with_its_own_noise(tiny_ckpt):
    from policy.checkpoint import load_checkpoint
    from policy.evaluate import PredictorSpec
    from policy.rollout import EnsemblePredictor, PolicyPredictor

    img = np.random.default_rng(0).integers(0, 255, (96, 96, 3), np.uint8)
    ens = PredictorSpec(str(tiny_ckpt), n_samples=3, ensemble=(str(tiny_ckpt),)).build()
    assert isinstance(ens, EnsemblePredictor) and len(ens.members) == 2
    ens.reseed(7)
    a = ens(img, img)
    assert a.shape == (6, 4)
    # same weights, each member its own stream: the halves differ, and a reseed repeats both
    assert not np.allclose(a[:3], a[3:])
    ens.reseed(7)
    assert np.array_equal(ens(img, img), a)
    one = PolicyPredictor(load_checkpoint(tiny_ckpt)[0], n_samples=3)
    one.reseed(7)
    assert np.array_equal(one(img, img), a[:3])          # the first member is the checkpoint alone
    assert not isinstance(PredictorSpec(str(tiny_ckpt)).build(), EnsemblePredictor)
    other = PolicyPredictor(load_checkpoint(tiny_ckpt)[0])
    other.policy.cfg.image_size = 128                    # trained on other views: refused
    with pytest.raises(ValueError, match="different wrist views"):
        EnsemblePredictor([one, other])
    with pytest.raises(ValueError, match="at least two"):
        EnsemblePredictor([one])


def test_eval_cli_json_shape(tiny_ckpt, tmp_path):
    out = tmp_path / "e.json"
    p = subprocess.run([sys.executable, "-m", "studio.cli", "eval", "--checkpoint", str(tiny_ckpt), "--objects",
                        f"rectangle,{ROOT / 'tests/data/hex-12.toml'}", "--trials", "1", "--seed", "2", "--json", str(out),
                        "--c2f", "noise_m=0.002", "--aggregate", "median", "--ensemble", str(tiny_ckpt)],
                       capture_output=True, text=True, env=ENV, timeout=600)
    assert p.returncode == 0, p.stderr
    d = json.loads(out.read_text())
    assert [r["object"] for r in d["objects"]] == ["rectangle", "hex-12"]
    for r in d["objects"]:
        assert {"object", "split", "trials", "successes", "within_1cm", "within_5mm", "mean_steps"} <= set(r)
    assert d["config"]["controller"] == "c2f" and len(d["trials"]) == 2
    assert d["config"]["c2f"] == {"noise_m": 0.002} and d["config"]["aggregate"] == "median"
    assert d["config"]["ensemble"] == [str(tiny_ckpt)]
    assert {"phases", "delta_p_pred", "delta_p_true"} <= set(d["trials"][0])
    assert "| rectangle |" in p.stdout


def test_eval_oracle_needs_no_checkpoint(tmp_path):
    out = tmp_path / "o.json"
    p = subprocess.run([sys.executable, "-m", "studio.cli", "eval", "--controller", "oracle", "--checkpoint",
                        "/nonexistent.safetensors", "--objects", "round-1", "--trials", "2", "--json", str(out)],
                       capture_output=True, text=True, env=ENV, timeout=600)
    assert p.returncode == 0, p.stderr
    assert json.loads(out.read_text())["objects"][0]["trials"] == 2


def test_c2f_overrides_are_typed_by_the_params_and_refuse_bad_input():
    from policy.controller import c2f_overrides

    assert c2f_overrides(["noise_m=0.001", "max_steps=30", "noise_shared_xy=true",
                          "max_push_below_goal_m=none"]) == {
        "noise_m": 0.001, "max_steps": 30, "noise_shared_xy": True, "max_push_below_goal_m": None}
    for bad, says in [("noise=1", "KEY one of"), ("noise_m", "KEY=VALUE"), ("noise_m=abc", "not a number"),
                      ("noise_m=nan", "finite"), ("dz_m=-0.001", ">= 0"), ("max_steps=2.5", "not an integer"),
                      ("stall_to_contact=maybe", "not true or false")]:
        with pytest.raises(ValueError, match=says):
            c2f_overrides([bad])


def test_eval_cli_refuses_an_unknown_c2f_key_before_loading_anything():
    p = subprocess.run([sys.executable, "-m", "studio.cli", "eval", "--objects", "round-1", "--trials", "1",
                        "--c2f", "wiggle=1"], capture_output=True, text=True, env=ENV, timeout=120)
    assert p.returncode == 2 and "--c2f 'wiggle=1'" in p.stderr and "noise_m" in p.stderr


def test_eval_bad_checkpoint_names_it():
    p = subprocess.run([sys.executable, "-m", "studio.cli", "eval", "--checkpoint", "/nope/x.safetensors",
                        "--objects", "round-1", "--trials", "1"], capture_output=True, text=True, env=ENV, timeout=300)
    assert p.returncode != 0 and "/nope/x.safetensors" in p.stderr


def test_train_cli_tiny_run_and_resume(tmp_path):
    d = tmp_path / "ds"
    p = subprocess.run([sys.executable, "-m", "studio.cli", "collect", "dataset", "--objects", "usb-3", "--scenes", "1",
                        "--sweep", "40", "--wiggle", "10", "--out", str(d), "--fov", "60", "--msaa", "4"],
                       capture_output=True, text=True, env=ENV, timeout=600)
    assert p.returncode == 0, p.stderr
    recipe = json.loads((d / "RECIPE.json").read_text())
    assert recipe["cam_fovy_deg"] == 60.0 and recipe["cam_offsamples"] == 4
    ck = tmp_path / "m.safetensors"
    cmd = [sys.executable, "-m", "studio.cli", "train", "--data", str(d), "--out", str(ck), "--steps", "4",
           "--batch", "4", "--width", "8", "--ckpt-every", "2", "--val-every", "4", "--device", "cpu"]
    p = subprocess.run(cmd, capture_output=True, text=True, env=ENV, timeout=600)
    assert p.returncode == 0, p.stderr
    s = json.loads(p.stdout.splitlines()[-1])
    assert s["steps"] == 4 and ck.exists() and ck.with_suffix(".json").exists()
    meta = json.loads(ck.with_suffix(".json").read_text())
    assert meta["data_recipe"]["by_kind"] == {"sweep": 40, "wiggle": 10}
    # The policy carries the cameras of its data, and evaluation builds them.
    assert meta["config"]["cam_fovy_deg"] == 60.0 and meta["config"]["cam_offsamples"] == 4
    from policy.checkpoint import load_checkpoint
    from policy.rollout import PolicyPredictor
    from policy.evaluate import run_eval

    rows, _ = run_eval([resolve_object("usb-3")], 1, controller="c2f",
                       predictor=PolicyPredictor(load_checkpoint(ck)[0]), seed=0)
    assert rows[0]["camera"] == {"image_size": 96, "cam_fovy_deg": 60.0, "cam_offsamples": 4}
    p = subprocess.run([*cmd[:-6], "--steps", "6", *cmd[-4:]], capture_output=True, text=True, env=ENV, timeout=600)
    assert p.returncode == 0, p.stderr
    s = json.loads(p.stdout.splitlines()[-1])
    assert s["resumed"] and s["start_step"] == 4 and s["steps"] == 6


def test_finetune_table_reuses_only_a_matching_finished_object(tmp_path):
    """A restarted Table III skips an object whose result used the same init weights,
    config and simulator/policy sources, and redoes it when any differs or the result is
    incomplete."""
    from policy.checkpoint import source_digest
    from policy.finetune import FinetuneConfig
    from studio.experiments import _finished_finetune

    cfg = FinetuneConfig(steps=400, eval_trials=10, eval_random_socket=True)
    pcfg = {"head": "diffusion", "n_samples": 32}
    res = {"init_sha256": "abc", "init_config": pcfg, "config": cfg.to_dict(),
           "after": {"successes": 3, "trials": 10}, "source_sha256": source_digest()}
    (tmp_path / "finetune.json").write_text(json.dumps(res))
    assert _finished_finetune(tmp_path, "abc", cfg, pcfg)["after"]["successes"] == 3
    assert _finished_finetune(tmp_path, "other-weights", cfg, pcfg) is None
    # the same weights with another sidecar sampler setting (n_samples 8 -> 32) are not the same init
    assert _finished_finetune(tmp_path, "abc", cfg, {**pcfg, "n_samples": 8}) is None
    (tmp_path / "finetune.json").write_text(json.dumps({k: v for k, v in res.items() if k != "init_config"}))
    assert _finished_finetune(tmp_path, "abc", cfg, pcfg) is None
    pcfg = None         # the remaining cases: results and calls without a policy config
    res.pop("init_config")
    (tmp_path / "finetune.json").write_text(json.dumps({**res, "source_sha256": "older-physics"}))
    assert _finished_finetune(tmp_path, "abc", cfg) is None
    (tmp_path / "finetune.json").write_text(json.dumps({k: v for k, v in res.items() if k != "source_sha256"}))
    assert _finished_finetune(tmp_path, "abc", cfg) is None
    (tmp_path / "finetune.json").write_text(json.dumps(res))
    assert _finished_finetune(tmp_path, "abc", FinetuneConfig(steps=800, eval_trials=10, eval_random_socket=True)) is None
    (tmp_path / "finetune.json").write_text(json.dumps({**res, "after": None}))
    assert _finished_finetune(tmp_path, "abc", cfg) is None
    (tmp_path / "finetune.json").write_text('{"truncated')
    assert _finished_finetune(tmp_path, "abc", cfg) is None
    assert _finished_finetune(tmp_path / "missing", "abc", cfg) is None


def test_collect_rollouts_cli_writes_resumable_rollout_units(tiny_ckpt, tmp_path):
    """`studio collect rollouts`: one unit per (object, scene) marked done atomically; a rerun
    skips it; the frames are "rollout" episodes labelled from that unit's registered goal."""
    from data.episode import EpisodeReader
    from data.goal import GoalRecord
    from sim.pose import ominus

    out = tmp_path / "ro"
    cmd = [sys.executable, "-m", "studio.cli", "collect", "rollouts", "--checkpoint", str(tiny_ckpt),
           "--objects", "rectangle", "--scenes", "1", "--samples", "25", "--max-iters", "4", "--out", str(out)]
    p = subprocess.run(cmd, capture_output=True, text=True, env=ENV, timeout=600)
    assert p.returncode == 0, p.stderr
    res = json.loads(p.stdout.strip().splitlines()[-1])
    assert res["done_samples"] == 25 and res["failures"] == []
    unit = out / "rectangle" / "scene00"
    done = json.loads((unit / "DONE.json").read_text())
    assert done["rollout"] == 25 and done["attempts"] >= 1
    recipe = json.loads((out / "RECIPE.json").read_text())
    assert recipe["kind"] == "rollout" and len(recipe["checkpoint_sha256"]) == 64
    goal = GoalRecord.load(unit / "goal.json")
    readers = [EpisodeReader(f) for f in sorted(unit.glob("*.mcap"))]
    assert {r.meta.kind for r in readers} == {"rollout"}
    tcp = np.concatenate([r.T_world_tcp for r in readers])
    dp = np.concatenate([r.delta_p() for r in readers])
    assert len(tcp) == 25
    assert np.allclose(dp, ominus(goal.p_goal, tcp, 2), atol=1e-6)
    mtime = (unit / "DONE.json").stat().st_mtime_ns
    p = subprocess.run(cmd, capture_output=True, text=True, env=ENV, timeout=600)
    assert p.returncode == 0, p.stderr
    assert (unit / "DONE.json").stat().st_mtime_ns == mtime, "a done unit is not redone"
    p = subprocess.run([*cmd[:-2], "--out", str(out), "--max-iters", "5"], capture_output=True, text=True,
                       env=ENV, timeout=600)
    assert p.returncode != 0 and "max_iters" in p.stderr, "resuming with another recipe is refused"
    p = subprocess.run([*cmd[:-2], "--samples", "0", "--out", str(tmp_path / "bad")], capture_output=True,
                       text=True, env=ENV, timeout=120)
    assert p.returncode != 0 and "samples_per_scene" in p.stderr and not (tmp_path / "bad").exists()


def test_finetune_config_refuses_fractions_over_one_and_zero_rounds():
    from policy.finetune import FinetuneConfig

    with pytest.raises(ValueError, match="rollout_fraction"):
        FinetuneConfig(wiggle_fraction=0.2, rollout_fraction=0.9)
    with pytest.raises(ValueError, match="rollout_rounds"):
        FinetuneConfig(rollout_rounds=0)
    with pytest.raises(ValueError, match="rollout_rounds"):
        FinetuneConfig(steps=1, rollout_rounds=2)
    from policy.finetune import ROLLOUT_SEED_BASE, rollout_seed
    with pytest.raises(ValueError, match="eval_seed"):
        FinetuneConfig(eval_seed=ROLLOUT_SEED_BASE)
    # Rollout attempts (trial seed 1000 * rollout_seed + k) never replay an evaluation trial
    # (1000 * eval_seed + t with eval_seed < the base), whatever the scene seed.
    assert all(rollout_seed(s, r) >= ROLLOUT_SEED_BASE for s in (0, 98, 99, 10**6) for r in range(3))
    assert len({rollout_seed(s, r) for s in range(5) for r in range(3)}) == 15
    p = subprocess.run([sys.executable, "-m", "studio.cli", "finetune", "--object", "rectangle", "--out",
                        "/nonexistent/x.safetensors", "--rollout-fraction", "0.9"],
                       capture_output=True, text=True, env=ENV, timeout=120)
    assert p.returncode == 2 and "rollout_fraction" in p.stderr


def test_finetune_with_the_sweep_in_a_second_process(tiny_ckpt, tmp_path):
    """parallel_collect: the sweep's frames come from the spawned process, the wiggle's and
    the rollouts' from this one, all into one dataset the training reads; the wall time
    counts the before-evaluation once, inside the collection phase."""
    from policy.finetune import FinetuneConfig, finetune
    from sim.objects import resolve_object

    cfg = FinetuneConfig(sim_minutes=0.1, steps=2, batch=4, eval_trials=1, rollout_max_iters=3,
                         parallel_collect=True, threads=1)
    stages = []
    res = finetune(resolve_object("rectangle"), tiny_ckpt, tmp_path / "ft.safetensors", tmp_path / "work", cfg,
                   progress=lambda st, d, t, i: stages.append(st))
    n = res["samples_by_kind"]
    assert n == {"sweep": 50, "wiggle": 18, "rollout": 22}, n
    t = res["stage_wall_s"]
    assert {"sweep_wait_s", "collect_s", "eval_before_s", "train_s", "eval_after_s"} <= set(t)
    assert t["total_s"] >= t["collect_s"] + t["eval_before_s"] + t["train_s"] - 0.5
    assert {"collect", "rollouts", "eval_before", "train", "eval_after"} <= set(stages)
    assert res["before"]["trials"] == res["after"]["trials"] == 1
    kinds = sorted(p.name.split("_")[1] for p in (tmp_path / "work" / "data").glob("*.mcap"))
    assert kinds == ["rollout", "rollout", "sweep", "wiggle"], kinds
