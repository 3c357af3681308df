"""Data collection with the real workcell: labels, directions, coverage, contact, and a
real SIGKILL of a collecting process."""
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import mujoco
import numpy as np
import pytest
from mcap.reader import make_reader

from data.collect import CollectConfig, collect_sweep, collect_wiggle
from data.episode import EpisodeReader, recover
from data.goal import register_auto, register_current
from data.stats import dataset_stats
from sim.objects import resolve_object
from sim.pose import ominus
from sim.regions import SweepBox
from sim.workcell import Workcell

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def scene():
    wc = Workcell(resolve_object("rectangle"))
    rng = np.random.default_rng(3)
    wc.randomize(rng)
    goal = register_auto(wc, rng)
    return wc, goal


@pytest.mark.parametrize("name", ["rectangle", "key", "round-1"])
def test_scripted_registration_is_centred_in_the_clearance(name):
    """Pressed down, the compliant arm leans the plug onto a wall of its 0.5 mm clearance;
    the registration centres it first, so the goal is the hole's axis, seated."""
    wc = Workcell(resolve_object(name))
    rng = np.random.default_rng(11)
    wc.randomize(rng)
    goal = register_auto(wc, rng)
    g_true = np.asarray(goal.p_goal_true)
    assert goal.error_mm < 0.2, goal          # was 0.47-0.67 mm before the centring
    assert abs(goal.p_goal[2] - g_true[2]) < 1e-4, "registered at the seated height"
    assert wc.success(), "left seated"


def test_registration_tries_again_where_a_tight_fit_jams():
    """A 0.05 mm cross (wide-tight universe) jams 14 mm into its 26 mm hole from the first
    start in scene 1 and seats from the next: one try raises, naming the depth and the
    clearance; the default tries register it, seated."""
    from sim.objects import parse_object
    from sim.procedural import draw_object

    spec = parse_object(draw_object(9200, 12, 0, None, "wide-tight").text)
    assert spec.socket.clearance_mm == 0.05

    def scene():
        wc = Workcell(spec, seed=1)
        rng = np.random.default_rng(1)
        wc.randomize(rng)
        return wc, rng

    wc, rng = scene()
    with pytest.raises(RuntimeError, match=r"in 1 tries \(depths \d+\.\d+ mm of 26\.2\).*0\.05 mm"):
        register_auto(wc, rng, attempts=1)
    wc.close()
    wc, rng = scene()
    goal = register_auto(wc, rng)
    assert goal.inserted and wc.success()
    wc.close()


def test_background_sweep_collects_in_its_own_process_and_refuses_another_scene(tmp_path):
    """The sweep of fine-tuning's parallel collection: a spawned process rebuilds the
    caller's scene from its seeds, collects there and reports; a socket pose that its scene
    does not reproduce is refused with both poses named, and nothing is written."""
    from data.collect import BackgroundSweep
    from data.index import DatasetIndex

    spec = resolve_object("rectangle")
    wc = Workcell(spec, seed=3)
    rng = np.random.default_rng(3)
    wc.randomize(rng)
    goal = register_auto(wc, rng)
    cfg = CollectConfig(shuffle_appearance=True, shuffle_every=4)
    bg = BackgroundSweep(spec, wc.cfg, 3, 3, wc.socket_pose, tmp_path / "d", 40, goal, seed=5, cfg=cfg)
    seen = []
    r = bg.result(progress=lambda d, tot, i: seen.append(d))
    bg.close()
    assert r["kind"] == "sweep" and r["samples"] == 40 and bg.samples == 40
    with DatasetIndex(tmp_path / "d") as ix:
        rows = ix.episodes()
        assert [x.kind for x in rows] == ["sweep"] and rows[0].samples == 40
        assert np.allclose(rows[0].p_goal, goal.p_goal)
    moved = wc.socket_pose + np.array([0.01, 0.0, 0.0, 0.0])
    bad = BackgroundSweep(spec, wc.cfg, 3, 3, moved, tmp_path / "e", 40, goal, seed=5, cfg=cfg)
    with pytest.raises(RuntimeError, match=r"the scene of seed 3 puts the socket at .* not at the caller's"):
        bad.result()
    bad.close()
    assert not (tmp_path / "e").exists() or not any((tmp_path / "e").iterdir())
    wc.close()


def _record_captures(wc):
    """Wrap render() to log the simulator's TCP pose at every capture."""
    log = []
    orig = wc.render

    def render(*a, **k):
        log.append((float(wc.data.time), wc.tcp_pose().copy(), wc.in_contact()))
        return orig(*a, **k)

    wc.render = render
    return log, lambda: setattr(wc, "render", orig)


def _read_all(d):
    out = []
    for f in sorted(Path(d).glob("*.mcap")):
        out.append(EpisodeReader(f))
    return out


def test_goal_registration_error_small(scene):
    wc, goal = scene
    assert goal.mode == "auto" and goal.inserted
    assert goal.error_mm < 1.0 and goal.error_deg < 1.0
    cur = register_current(wc)
    # The current pose is the plug pressed down, leaning on a wall of its clearance.
    assert cur.mode == "current" and cur.error_mm < 1.0


def test_sweep_labels_coverage_and_no_contact(scene, tmp_path):
    wc, goal = scene
    log, restore = _record_captures(wc)
    try:
        res = collect_sweep(wc, tmp_path, 300, goal, seed=5)
    finally:
        restore()
    assert res["samples"] == 300 and res["rejected_in_contact"] == 0
    readers = _read_all(tmp_path)
    t = np.concatenate([r.t_sim for r in readers])
    tcp = np.concatenate([r.T_world_tcp for r in readers])
    dp = np.concatenate([r.delta_p() for r in readers])
    contact = np.concatenate([r.contact for r in readers])
    assert len(t) == 300 and not contact.any()
    # Every stored label equals Δp recomputed from the simulator state at capture time.
    by_t = {round(tt, 9): (p, c) for tt, p, c in log}
    for i in range(len(t)):
        p_sim, c_sim = by_t[round(float(t[i]), 9)]
        assert not c_sim
        assert np.allclose(tcp[i], p_sim, atol=1e-9)
        assert np.allclose(dp[i], ominus(goal.p_goal, p_sim, wc.symmetry), atol=1e-9)
    # Capture rate is 15 Hz of simulated time.
    assert np.allclose(np.diff(readers[0].t_sim), 1 / 15, atol=0.0021)
    # Samples cover the box: every quarter of x, y and the height range is visited.
    off = tcp - np.asarray(goal.p_goal)
    box = SweepBox()
    for k, (lo, hi) in enumerate([(-box.xy_m, box.xy_m), (-box.xy_m, box.xy_m), (box.z_lo_m, box.z_hi_m)]):
        h, _ = np.histogram(off[:, k], bins=4, range=(lo, hi))
        assert (h > 0.05 * len(off)).all(), (k, h)
        assert off[:, k].min() >= lo - 0.006 and off[:, k].max() <= hi + 0.006
    assert np.abs(off[:, 3]).max() <= box.yaw_rad + 0.02


def test_wiggle_stays_close_and_in_contact(scene, tmp_path):
    wc, goal = scene
    res = collect_wiggle(wc, tmp_path, 150, goal, seed=2)
    assert res["samples"] == 150
    readers = _read_all(tmp_path)
    tcp = np.concatenate([r.T_world_tcp for r in readers])
    contact = np.concatenate([r.contact for r in readers])
    off = tcp - np.asarray(goal.p_goal)
    assert np.abs(off[:, :2]).max() <= 0.01
    assert contact.mean() > 0.6, contact.mean()
    assert off[:, 2].min() < 0.004, "some frames are inside the hole"
    st = dataset_stats(tmp_path)
    assert st["integrity_ok"], st["problems"]


def test_wiggle_lift_and_rub_power_put_more_frames_on_the_top_face(scene, tmp_path):
    """An operator who lifts before an off-hole gesture and aims evenly out to 9 mm
    (--wiggle-lift-to-move --wiggle-rub-power 1) records more frames of the plug well off
    the hole than the default one, from the same seed; a bad power is refused up front."""
    wc, goal = scene
    far = {}
    for name, cfg in (("default", CollectConfig()),
                      ("lift, power 1", CollectConfig(wiggle_rub_power=1.0, wiggle_lift_to_move=True))):
        out = tmp_path / name.replace(", ", "_").replace(" ", "")
        collect_wiggle(wc, out, 300, goal, seed=5, cfg=cfg)
        tcp = np.concatenate([r.T_world_tcp for r in _read_all(out)])
        far[name] = float((np.hypot(*(tcp[:, :2] - np.asarray(goal.p_goal)[:2]).T) > 0.003).mean())
    assert far["lift, power 1"] > far["default"] + 0.1, far
    with pytest.raises(ValueError, match="wiggle_rub_power"):
        CollectConfig(wiggle_rub_power=9.0)


def test_round_plug_wiggles_at_the_yaw_offsets_the_controller_brings_it_in_at(scene, tmp_path):
    """A round plug's Δψ is 0, so the controller never turns it: it reaches the socket at
    its start's yaw offset (up to 40 deg). Its wiggle, into the hole too, spans that range;
    a keyed plug's stays within +-15 deg of the goal."""
    wc_round = Workcell(resolve_object("round-1"))
    rng = np.random.default_rng(4)
    wc_round.randomize(rng)
    goal_round = register_auto(wc_round, rng)
    yaw_deg = {}
    for name, (wc, goal) in (("round-1", (wc_round, goal_round)), ("rectangle", scene)):
        out = tmp_path / name
        collect_wiggle(wc, out, 300, goal, seed=6)
        tcp = np.concatenate([r.T_world_tcp for r in _read_all(out)])
        off = tcp - np.asarray(goal.p_goal)
        in_hole = off[:, 2] < float(wc.socket_pose[2]) - goal.p_goal[2] - 0.002
        yaw_deg[name] = (np.degrees(np.abs(off[:, 3])), in_hole)
    y, in_hole = yaw_deg["round-1"]
    assert y.max() > 30.0 and y.max() < 47.0, y.max()
    assert (y[in_hole] > 20.0).sum() > 10, "the round plug goes into the hole at large yaw offsets too"
    y, _ = yaw_deg["rectangle"]
    assert y.max() < 16.5, y.max()


def _socket_centroid(wc, cam):
    r = mujoco.Renderer(wc.model, 96, 96)
    r.enable_segmentation_rendering()
    r.update_scene(wc.data, camera=cam, scene_option=wc._scene_option())
    seg = r.render()
    r.close()
    mask = np.isin(seg[..., 0], wc.ids.socket_geoms) & (seg[..., 1] == int(mujoco.mjtObj.mjOBJ_GEOM))
    ys, xs = np.nonzero(mask)
    return np.array([xs.mean(), ys.mean()]), mask.sum()


def _project(wc, cam, point):
    """Pixel (u, v) of a world point in a wrist camera (pinhole, MuJoCo conventions)."""
    cid = mujoco.mj_name2id(wc.model, mujoco.mjtObj.mjOBJ_CAMERA, cam)
    R = wc.data.cam_xmat[cid].reshape(3, 3)
    pc = R.T @ (point - wc.data.cam_xpos[cid])
    f = 48 / np.tan(np.radians(wc.model.cam_fovy[cid]) / 2)
    return np.array([48 + f * pc[0] / -pc[2], 48 - f * pc[1] / -pc[2]])


def test_direction_nudge_plus_x_moves_socket_as_projected(scene):
    """Moving the gripper +x (its own frame) must move the socket the way the camera
    geometry predicts, in both views; and Δx must drop by the nudge."""
    wc, goal = scene
    g = np.asarray(goal.p_goal)
    p0 = g + np.array([0.0, 0.0, 0.06, 0.0])
    for cam in ("wrist_a", "wrist_b"):
        wc.teleport(p0)
        c0, n0 = _socket_centroid(wc, cam)
        u0 = _project(wc, cam, wc.socket_pose[:3])
        d0 = ominus(g, wc.tcp_pose(), wc.symmetry)
        psi = wc.tcp_pose()[3]
        wc.teleport(p0 + np.array([0.01 * np.cos(psi), 0.01 * np.sin(psi), 0, 0]))
        c1, n1 = _socket_centroid(wc, cam)
        u1 = _project(wc, cam, wc.socket_pose[:3])
        d1 = ominus(g, wc.tcp_pose(), wc.symmetry)
        assert n0 > 30 and n1 > 30
        shift, pred = c1 - c0, u1 - u0
        assert np.linalg.norm(pred) > 2
        assert shift @ pred / (np.linalg.norm(shift) * np.linalg.norm(pred)) > 0.9, (cam, shift, pred)
        assert abs((d0[0] - d1[0]) - 0.01) < 5e-4


def test_cli_collect_and_foxglove_schema(tmp_path):
    env = dict(os.environ, MUJOCO_GL="egl")
    cmd = [sys.executable, "-m", "studio.cli"]
    p = subprocess.run([*cmd, "collect", "sweep", "--object", "hdmi", "--samples", "60", "--out",
                        str(tmp_path), "--seed", "1"], capture_output=True, text=True, env=env, timeout=300)
    assert p.returncode == 0, p.stderr
    assert json.loads(p.stdout.splitlines()[-1])["samples"] == 60
    p = subprocess.run([*cmd, "dataset", "stats", str(tmp_path), "--json"], capture_output=True, text=True,
                       env=env, timeout=300)
    st = json.loads(p.stdout.splitlines()[-1])
    assert st["samples"] == 60 and st["integrity_ok"] and st["by_kind"] == {"sweep": 60}
    n = 0
    for f in tmp_path.glob("*.mcap"):
        with open(f, "rb") as fh:
            for schema, _, _ in make_reader(fh).iter_messages():
                n += schema is not None and schema.name == "foxglove.CompressedImage"
    assert n == 120
    rrd = tmp_path / "x.rrd"
    p = subprocess.run([*cmd, "dataset", "export-rerun", str(tmp_path), "--out", str(rrd)],
                       capture_output=True, text=True, env=env, timeout=300)
    assert p.returncode == 0 and rrd.stat().st_size > 10000


def test_sigkill_mid_collection_loses_at_most_1s(tmp_path):
    env = dict(os.environ, MUJOCO_GL="egl")
    proc = subprocess.Popen([sys.executable, "-m", "studio.cli", "collect", "sweep", "--object", "rectangle",
                             "--samples", "100000", "--out", str(tmp_path), "--seed", "4"],
                            stderr=subprocess.PIPE, stdout=subprocess.DEVNULL, text=True, env=env)
    reported = 0
    t0 = time.time()
    while time.time() - t0 < 120:
        line = proc.stderr.readline()
        if line.startswith("progress "):
            reported = int(line.split()[1].split("/")[0])
            # Kill mid-episode (episodes rotate every 450 samples): a kill within the first
            # second after a rotation leaves only a header-only partial, which is quarantined
            # and proves nothing about recovery.
            if reported >= 200 and 100 <= reported % 450 <= 400:
                break
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    assert reported >= 200
    assert list(tmp_path.glob("*.mcap.partial")), "the live episode is left as a partial file"
    reports = recover(tmp_path)
    # The live episode is recovered; an episode opened just before the kill (header only,
    # no sample yet) is quarantined with nothing lost.
    assert reports and all(r.action == "recovered" or (r.action == "quarantined" and r.samples_kept == 0)
                           for r in reports), reports
    assert any(r.action == "recovered" for r in reports)
    kept = sum(len(EpisodeReader(f)) for f in tmp_path.glob("*.mcap"))
    assert kept >= reported - 15, (kept, reported)   # 15 samples = 1 s at 15 Hz
    st = dataset_stats(tmp_path)
    assert st["integrity_ok"], st["problems"]


def test_rollout_episodes_record_the_policys_attempts_labelled_from_the_registered_goal(scene, tmp_path):
    from policy.rollout_data import collect_rollouts

    wc, goal = scene
    socket_before = wc.socket_pose.copy()
    # Stand-in policy: the Δp to the registered goal from the measured pose, 2 mm off in x
    # (a systematic error the c2f wiggle must overcome).
    calls = []

    def predictor(img_a, img_b):
        calls.append(img_a.shape)
        d = ominus(goal.p_goal, wc.tcp_pose(), wc.symmetry)
        d[0] += 0.002
        return d[None]

    log, restore = _record_captures(wc)
    try:
        res = collect_rollouts(wc, tmp_path, 120, goal, predictor, seed=7)
    finally:
        restore()
    assert res["kind"] == "rollout" and res["samples"] == 120
    assert res["attempts"] >= 2 and res["successes"] >= 1, res
    assert np.allclose(wc.socket_pose, socket_before), "rollouts never move the socket"
    readers = _read_all(tmp_path)
    assert {r.meta.kind for r in readers} == {"rollout"}
    tcp = np.concatenate([r.T_world_tcp for r in readers])
    dp = np.concatenate([r.delta_p() for r in readers])
    t = np.concatenate([r.t_sim for r in readers])
    assert len(tcp) == 120 and len(calls) > 0
    by_t = {round(tt, 9): p for tt, p, _ in log}
    for i in range(len(t)):
        assert np.allclose(dp[i], ominus(goal.p_goal, by_t[round(float(t[i]), 9)], wc.symmetry), atol=1e-9)
    off = tcp - np.asarray(goal.p_goal)
    # From the SPEC §7 start region (6-10 cm above) down into the hole.
    assert off[:, 2].max() > 0.05 and off[:, 2].min() < 0.005
    assert dataset_stats(tmp_path)["integrity_ok"]
