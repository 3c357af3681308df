"""The workcell with real MuJoCo and pinocchio: kinematics, IK, insertion, collisions,
divergence recovery, camera visibility and seeded randomisation."""
import math

import mujoco
import numpy as np
import pytest

from sim import panda
from sim.guided import guided_insertion
from sim.objects import parse_object, resolve_object
from sim.regions import SweepBox
from sim.scene import WorkcellConfig
from sim.workcell import SimulationDiverged, Workcell


@pytest.fixture(scope="module")
def wc_rect():
    return Workcell(resolve_object("rectangle"))


def test_pinocchio_matches_mujoco_1000_configs(wc_rect):
    wc = wc_rect
    rng = np.random.default_rng(0)
    m, d = wc.model, mujoco.MjData(wc.model)
    worst_pos = worst_rot = 0.0
    for _ in range(1000):
        q = rng.uniform(panda.Q_LOWER, panda.Q_UPPER)
        d.qpos[wc.ids.arm_qadr] = q
        mujoco.mj_kinematics(m, d)
        M = wc.kin.fk(q)
        worst_pos = max(worst_pos, np.linalg.norm(M.translation - d.xpos[wc.ids.tcp_body]))
        R_mj = d.xmat[wc.ids.tcp_body].reshape(3, 3)
        worst_rot = max(worst_rot, np.linalg.norm(mujoco_log(R_mj.T @ M.rotation)))
    assert worst_pos < 1e-4, f"TCP position disagrees by {worst_pos * 1000:.4f} mm"
    assert worst_rot < 1e-4


def mujoco_log(R):
    c = np.clip((np.trace(R) - 1) / 2, -1, 1)
    return np.array([math.acos(c)])


def test_ik_reaches_workspace_with_limits(wc_rect):
    rng = np.random.default_rng(1)
    box = SweepBox()
    for _ in range(100):
        goal = np.array([rng.uniform(0.45, 0.65), rng.uniform(-0.15, 0.15), 0.008, rng.uniform(-1.57, 1.57)])
        p = box.sample(goal, rng)
        res = wc_rect.kin.solve(p, panda.Q_NOMINAL)
        assert res.ok, (p, res)
        assert np.all(res.q >= panda.Q_LOWER - 1e-9) and np.all(res.q <= panda.Q_UPPER + 1e-9)
        assert np.allclose(wc_rect.kin.fk_pose4(res.q), p, atol=1e-4)


def test_measured_pose_follows_motion(wc_rect):
    wc = wc_rect
    wc.set_socket_pose([0.55, 0.0, 0.02, 0.0])
    g = wc.goal_true()
    wc.teleport(g + [0.04, -0.03, 0.08, 0.3])
    res = wc.move_to(g + [0.0, 0.0, 0.03, 0.0], timeout_s=3.0)
    assert res.reached
    assert np.allclose(wc.tcp_pose(), g + [0, 0, 0.03, 0], atol=[1e-3, 1e-3, 1e-3, 0.01])


def _drops_in_from_top_face(wc: Workcell, off_m: float, ang: float) -> bool:
    """Plug lowered onto the socket's top face off_m from the hole, then one 0.4 s move to
    the true goal pressing 5 mm down (a c2f phase-3 move): did the tip enter the hole?"""
    g = wc.goal_true()
    p = g.copy()
    p[:2] += off_m * np.array([math.cos(ang), math.sin(ang)])
    p[2] += 0.02
    wc.teleport(p)
    wc.move_to(np.r_[p[:2], g[2] + 0.005, p[3]], timeout_s=1.0)
    assert wc.tcp_pose()[2] - g[2] > wc.depth_m - 0.0005, "start must rest on the top face"
    wc.move_to(np.array([g[0], g[1], wc.tcp_pose()[2] - 0.005, g[3]]), timeout_s=0.4)
    return bool(wc.tcp_pose()[2] - g[2] < wc.depth_m - 0.002)


def test_tracking_takes_a_pressed_plug_where_it_is_sent():
    """The bare joint servo leans a pressed tip ~3 mm sideways (it stays on the top face);
    the default arm integrates that error away and the plug drops into the hole."""
    starts = [(0.003, 0.3), (0.004, 1.9), (0.005, 3.4), (0.006, 5.0)]
    out = {}
    for gain in (0.0, WorkcellConfig.track_gain):
        wc = Workcell(resolve_object("key"), WorkcellConfig(track_gain=gain))
        wc.randomize(np.random.default_rng(3))
        out[gain] = [_drops_in_from_top_face(wc, off, ang) for off, ang in starts]
    assert WorkcellConfig.track_gain > 0
    assert all(out[WorkcellConfig.track_gain]), out
    assert sum(out[0.0]) <= 1, out


def test_tracking_dead_band_leaves_the_arm_compliant_near_its_command():
    """Pressed onto the top face away from the hole, the bare servo leans ~3 mm off its
    command; exact tracking removes all of it; the default dead band removes the lean down
    to the band (1.5 mm), inside which the tip stays as compliant as the bare servo."""
    def lean_mm(**kw):
        wc = Workcell(resolve_object("key"), WorkcellConfig(**kw))
        wc.randomize(np.random.default_rng(3))
        g = wc.goal_true()
        p = g + np.array([0.0, 0.0, 0.02, 0.0])
        p[:2] += 0.009 * np.array([math.cos(1.0), math.sin(1.0)])   # on the face, clear of the hole
        wc.teleport(p)
        target = np.r_[p[:2], g[2] + wc.depth_m - 0.005, p[3]]
        wc.move_to(target, timeout_s=1.5)
        assert wc.tcp_pose()[2] - g[2] > wc.depth_m - 0.0005, "must rest on the top face"
        return 1000 * math.hypot(*(wc.tcp_pose()[:2] - target[:2]))

    bare, exact, banded = lean_mm(track_gain=0.0), lean_mm(track_deadband_m=0.0), lean_mm()
    band_mm = 1000 * WorkcellConfig.track_deadband_m
    assert bare > 2.0, bare
    assert exact < 0.3, exact
    assert band_mm - 0.3 < banded < band_mm + 0.2, (banded, band_mm)


@pytest.mark.parametrize("name", ["rectangle", "round-1", "key", "ethernet", "type-c", "automate-00417"])
def test_guided_insertion_succeeds(name):
    wc = Workcell(resolve_object(name))
    for seed in range(2):
        rng = np.random.default_rng(seed)
        wc.randomize(rng)
        r = guided_insertion(wc, rng)
        assert r.inserted, (name, seed, r)
        assert r.depth_mm > 0.8 * wc.spec.socket.depth_mm
        assert r.divergences == 0


def _cross_and_slot():
    cross = resolve_object("automate-00417")   # arms 16 x 5 mm
    slot = parse_object(cross.source.replace(
        'profile = { kind = "union", parts = [{ kind = "rect", w_mm = 16, h_mm = 5 }, { kind = "rect", w_mm = 5, h_mm = 16 }] }',
        'profile = { kind = "rect", w_mm = 16, h_mm = 5 }').replace("symmetry = 4", "symmetry = 2")
        .replace('name = "automate-00417"', 'name = "slot"'))
    return cross, slot


def test_collision_is_real_cross_does_not_enter_slot():
    cross, slot = _cross_and_slot()
    assert slot.plug.profile.kind == "rect"
    wc = Workcell(cross, socket_spec=slot)
    for seed in range(2):
        rng = np.random.default_rng(seed)
        wc.randomize(rng)
        r = guided_insertion(wc, rng)
        assert not r.inserted and r.depth_mm < 2.0, r


def test_oversized_plug_jams_at_the_mouth():
    wc = Workcell(resolve_object("round-1"), WorkcellConfig(clearance_mm=-0.1))
    rng = np.random.default_rng(0)
    wc.randomize(rng)
    r = guided_insertion(wc, rng)
    assert not r.inserted and r.depth_mm < 2.0


def test_tight_fit_inserts_at_0p2mm():
    for name in ["usb-2", "round-peg-10"]:
        wc = Workcell(resolve_object(name), WorkcellConfig(clearance_mm=0.2))
        rng = np.random.default_rng(4)
        wc.randomize(rng)
        assert guided_insertion(wc, rng).inserted


def test_divergence_is_detected_and_recovered_not_silent(wc_rect):
    wc = wc_rect
    wc.set_socket_pose([0.55, 0.0, 0.02, 0.0])
    wc.teleport(wc.goal_true() + [0, 0, 0.05, 0])
    wc.step(wc.tcp_pose())
    before = wc.tcp_pose()
    n0 = len(wc.divergences)
    wc.data.qvel[3] = np.nan           # a blow-up
    wc.step(before)
    assert len(wc.divergences) == n0 + 1
    assert "non-finite" in wc.divergences[-1].reason
    assert np.all(np.isfinite(wc.data.qpos))
    assert np.allclose(wc.tcp_pose()[:3], before[:3], atol=2e-3)
    with pytest.raises(SimulationDiverged):
        for _ in range(5):
            wc.data.qvel[3] = 1e9
            wc.step(before)
    wc.divergences.clear()


def test_socket_visible_from_evaluation_starts_and_most_of_the_sweep_box():
    """Segmentation render: >= 1 wrist view sees the socket (>= 20 px) from every
    evaluation start pose and from nearly all sweep-box poses.

    The 60 deg cameras trade the box's far, low corners (8 cm off in x and y, 1 cm above
    the goal: 15-18 of 48 unseen) for 1.7x the pixels per mm at contact; the controller
    never goes there (it lifts to 6 cm above the goal to realign), and about 1 % of sweep
    poses see no socket (measured 9/900 here)."""
    from sim.regions import StartRegion

    box, region = SweepBox(), StartRegion()
    unseen_sweep = n_sweep = 0
    for name in ["rectangle", "stick", "doughnut"]:
        wc = Workcell(resolve_object(name))
        rng = np.random.default_rng(3)
        for trial in range(3):
            wc.randomize(rng)
            g = wc.goal_true()
            for _ in range(10):
                p = region.sample(g, rng, wc.symmetry)
                wc.teleport(p)
                a, b = wc.socket_pixels()
                assert max(a, b) >= 20, (name, p - g, a, b)
            for _ in range(30):
                wc.teleport(box.sample(g, rng))
                unseen_sweep += max(wc.socket_pixels()) < 20
                n_sweep += 1
    assert unseen_sweep <= 0.04 * n_sweep, (unseen_sweep, n_sweep)


def test_randomisation_is_seeded():
    a = Workcell(resolve_object("hdmi"))
    b = Workcell(resolve_object("hdmi"))
    ia = a.randomize(np.random.default_rng(5))
    ib = b.randomize(np.random.default_rng(5))
    assert ia == ib
    assert np.array_equal(a.render()[0], b.render()[0])
    ic = b.randomize(np.random.default_rng(6))
    assert ic["socket_pose"] != ia["socket_pose"]


def test_training_randomisation_jitters_cameras_and_colours_and_leaves_defaults_alone():
    spec = resolve_object("rectangle")
    plain = Workcell(spec, WorkcellConfig(), seed=0)
    wide = Workcell(spec, WorkcellConfig(object_colors="random", cam_jitter_mm=1.0, cam_jitter_deg=1.0), seed=0)
    a = plain.randomize(np.random.default_rng(3))
    b = wide.randomize(np.random.default_rng(3))
    # The defaults draw nothing more: the scene is the one every earlier table used.
    assert plain.scene_extras == {} and "camera_jitter" not in a
    assert np.allclose(plain.model.cam_pos, plain._base["cam_pos"])
    assert a["socket_pose"] == b["socket_pose"]
    jit = b["camera_jitter"]
    for name, c in zip(("wrist_a", "wrist_b"), wide._cam_ids):
        d_mm = (wide.model.cam_pos[c] - wide._base["cam_pos"][c]) * 1000
        assert np.allclose(d_mm, jit[name]["dpos_mm"], atol=1e-3) and np.all(np.abs(d_mm) <= 1.0)
        dot = abs(float(np.dot(wide.model.cam_quat[c], wide._base["cam_quat"][c])))
        assert math.degrees(2 * math.acos(min(1.0, dot))) == pytest.approx(jit[name]["rot_deg"], abs=1e-2)
        assert jit[name]["rot_deg"] <= 1.0
    plug_rgb = wide.model.geom_rgba[wide.ids.plug_geoms[0], :3]
    assert np.allclose(plug_rgb, b["object_colors"]["plug_rgb"], atol=1e-3)
    with pytest.raises(ValueError, match="object_colors"):
        WorkcellConfig(object_colors="rainbow")
    plain.close()
    wide.close()
