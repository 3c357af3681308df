"""Quality flags (data/quality.py) on a dataset seeded with one defect per episode, written
with the real EpisodeWriter (the out-of-order timestamps, which the writer refuses, with the
raw mcap writer), and the curation commands the flags name, run through the real CLI."""
from __future__ import annotations

import json
import math

import numpy as np
import pytest

from data.episode import EpisodeReader, EpisodeWriter
from data.index import DatasetIndex
from data.quality import check_dataset, format_flags, ranges
from data.sample import EpisodeMeta, Sample

H = W = 32
GOAL = np.array([0.55, 0.01, 0.03, 0.2])
SOCKET = [0.55, 0.01, 0.045, 0.2]  # top face 15 mm above the goal (the tip on the hole floor)


def img(i: int, cam: int) -> np.ndarray:
    """A distinct picture per index i (a bright square that moves), per camera."""
    a = np.full((H, W, 3), 40 + 60 * cam, np.uint8)
    x, y = (3 * i) % (W - 8), (5 * i) % (H - 8)
    a[y:y + 8, x:x + 8] = (250, 200, 50)
    return a


def sweep_pose(i: int) -> np.ndarray:
    """Inside the sweep box: 4-10 cm above the goal, moving ~5 mm per sample."""
    return GOAL + np.array([0.02 * math.sin(0.3 * i), 0.02 * math.cos(0.3 * i), 0.07 + 0.02 * math.sin(0.2 * i),
                            0.2 * math.sin(0.25 * i)])


def write(root, name, n, *, kind="sweep", hz=10.0, pose=sweep_pose, image=img, contact=lambda i: False,
          times=None):
    meta = EpisodeMeta(object_name="usb-a", symmetry=2, kind=kind, p_goal=GOAL, T_world_socket=SOCKET, hz=hz,
                       image_size=(H, W))
    with EpisodeWriter(root / f"{name}.mcap", meta) as w:
        for i in range(n):
            t = times(i) if times else i / hz
            w.add(Sample(t_sim=t, T_world_tcp=pose(i), images=(image(i, 0), image(i, 1)), contact=contact(i)))
    return meta.episode_id


@pytest.fixture
def seeded(tmp_path):
    ids = {}
    ids["clean"] = write(tmp_path, "clean", 30)
    # frames 10 and 11 repeat frame 9 (same pose, same images)
    ids["dup"] = write(tmp_path, "dup", 20, pose=lambda i: sweep_pose(9 if i in (10, 11) else i),
                       image=lambda i, c: img(9 if i in (10, 11) else i, c))
    # cam 1 frozen at frame 5's picture for frames 6-9 while the arm moves
    ids["frozen"] = write(tmp_path, "frozen", 20, image=lambda i, c: img(5 if c == 1 and 6 <= i <= 9 else i, c))
    # frames 12-13 jump 20 cm sideways: outside the sweep box
    ids["outside"] = write(tmp_path, "outside", 20,
                           pose=lambda i: sweep_pose(i) + (np.array([0.2, 0, 0, 0]) if i in (12, 13) else 0))
    # a wiggle episode whose frames 4-6 lie 3 cm above the socket top (wiggle stays within 1 cm)
    ids["wiggle_high"] = write(tmp_path, "wiggle_high", 15, kind="wiggle",
                               pose=lambda i: GOAL + np.array([0.002 * math.sin(i), 0.002, 0.03 if 4 <= i <= 6 else
                                                               0.004, 0.01 * i]),
                               contact=lambda i: i % 2 == 0)
    # a 1.5 s hole after frame 7
    ids["gap"] = write(tmp_path, "gap", 20, times=lambda i: i / 10 + (1.5 if i >= 8 else 0.0))
    # in contact and still for frames 10-34 (2.5 s at 10 Hz); the picture keeps changing
    ids["stuck"] = write(tmp_path, "stuck", 45, kind="wiggle",
                         pose=lambda i: GOAL + (np.array([0.0, 0.0, 0.002, 0.0]) if 10 <= i <= 34 else
                                                np.array([0.003 * math.sin(i), 0.003 * math.cos(i), 0.004, 0.0])),
                         contact=lambda i: True)
    ids["short"] = write(tmp_path, "short", 3)
    # t_sim going back at message 3 (the writer refuses this; a raw mcap writer does not)
    from test_data_format import make_meta, write_raw_episode
    m = make_meta(hz=10.0, p_goal=[0.5, 0.0, 0.04, 0.0], T_world_socket=[0.5, 0.0, 0.03, 0.0], symmetry=0,
                  image_size=(H, W))
    write_raw_episode(tmp_path / "backwards.mcap", m, [0.0, 0.1, 0.2, 0.15, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 1.0])
    ids["backwards"] = m.episode_id
    return tmp_path, ids


def by_episode(flags):
    out = {}
    for f in flags:
        out.setdefault(f.episode_id, []).append(f)
    return out


def test_each_seeded_defect_is_flagged_with_its_frames(seeded):
    root, ids = seeded
    flags = check_dataset(root)
    print(format_flags(flags))
    got = by_episode(flags)
    assert ids["clean"] not in got, got.get(ids["clean"])

    def only(name, check):
        fs = got[ids[name]]
        assert {f.check for f in fs} == {check}, [str(f) for f in fs]
        return fs[0]

    assert only("dup", "duplicate_frames").frames == [10, 11]
    f = only("frozen", "frozen_frames")
    assert f.frames == [6, 7, 8, 9] and "wrist_b" in f.detail
    assert only("outside", "outside_region").frames == [12, 13]
    assert only("wiggle_high", "outside_region").frames == [4, 5, 6]
    assert only("gap", "timestamps_out_of_order").frames == [8]
    f = only("stuck", "contact_without_motion")
    assert f.frames == list(range(10, 35))
    f = only("short", "too_short")
    assert f.frames == [] and "3 samples" in f.detail
    f = only("backwards", "timestamps_out_of_order")
    assert f.frames == [3] and "t_sim does not increase" in f.detail and "/wrist_a/image" in f.detail
    for f in flags:  # every flag names its episode, its file and the commands that curate it
        assert f.relpath.endswith(".mcap") and len(f.episode_id) == 32
        assert f.commands == [f"studio dataset tag {root} {f.episode_id} --add bad",
                              f"studio dataset delete {root} {f.episode_id}"]
    json.dumps([f.to_dict() for f in flags])
    assert ranges([1, 2, 3, 7, 9, 10]) == "1-3, 7, 9-10"


def test_flag_commands_run_and_deleted_episodes_are_not_checked(seeded, capsys):
    from studio.cli import main

    root, ids = seeded
    flags = check_dataset(root)
    short = next(f for f in flags if f.check == "too_short")
    dup = next(f for f in flags if f.check == "duplicate_frames")
    # the very commands printed by the flags
    assert main(short.commands[1].split()[1:]) == 0
    assert main(dup.commands[0].split()[1:]) == 0
    with DatasetIndex(root) as ix:
        assert "bad" in ix.get(ids["dup"]).tags and ix.get(ids["short"]).deleted
    assert ids["short"] not in by_episode(check_dataset(root))
    assert main(["dataset", "undo", str(root)]) == 0
    assert ids["short"] in by_episode(check_dataset(root))
    capsys.readouterr()
    assert main(["dataset", "check", str(root), "--json"]) == 0
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert {f["check"] for f in out} >= {"duplicate_frames", "frozen_frames", "outside_region",
                                         "timestamps_out_of_order", "contact_without_motion", "too_short"}
    # a wrong or too short id never deletes anything
    for bad in (["0" * 32], ["abc"]):
        with pytest.raises(SystemExit) as e:
            main(["dataset", "delete", str(root), *bad])
        assert e.value.code == 2
    with DatasetIndex(root) as ix:
        assert len(ix) == 9
    with pytest.raises(SystemExit):
        main(["dataset", "check", str(root / "missing")])


def test_real_collected_episodes_raise_no_flags(tmp_path):
    """The checks' thresholds against real data: a sweep and a wiggle from the simulator."""
    from data.collect import CollectConfig, collect_sweep, collect_wiggle
    from data.goal import register_auto
    from sim.objects import resolve_object
    from sim.workcell import Workcell

    wc = Workcell(resolve_object("rectangle"))
    goal = register_auto(wc, np.random.default_rng(0))
    cfg = CollectConfig()
    collect_sweep(wc, tmp_path, 45, goal, seed=1, cfg=cfg)
    collect_wiggle(wc, tmp_path, 60, goal, seed=1, cfg=cfg)
    flags = check_dataset(tmp_path)
    assert flags == [], format_flags(flags)
    with DatasetIndex(tmp_path) as ix:
        assert sorted(r.kind for r in ix.episodes()) == ["sweep", "wiggle"]
        with EpisodeReader(ix.episodes()[0].path) as r:
            assert len(r) > 0
