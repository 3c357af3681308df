"""Quality flags (data/quality.py) on a dataset seeded with one defect per episode, written
with the real EpisodeWriter (the out-of-order timestamps, which the writer refuses, with the
raw mcap writer), and the curation commands the flags name, run through the real CLI."""
from __future__ import annotations

import json
import math
import os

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
          times=None, object_name="usb-a", symmetry=2):
    meta = EpisodeMeta(object_name=object_name, symmetry=symmetry, kind=kind, p_goal=GOAL, T_world_socket=SOCKET, hz=hz,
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
    m = make_meta(hz=10.0, p_goal=[0.5, 0.0, 0.04, 0.0], T_world_socket=[0.5, 0.0, 0.03, 0.0], symmetry=0, object_name="round-5",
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


def test_one_objects_episodes_with_different_symmetries_are_flagged(tmp_path):
    """Two usb-a episodes at symmetry 2, one at 4 (its file edited between collections):
    the odd one is flagged, naming both orders; a tie flags both; other objects are not."""
    write(tmp_path, "a", 30)
    write(tmp_path, "b", 30)
    odd = write(tmp_path, "c", 30, symmetry=4)
    write(tmp_path, "d", 30, object_name="hex", symmetry=6)
    fs = [f for f in check_dataset(tmp_path) if f.check == "mixed_symmetry"]
    assert [f.episode_id for f in fs] == [odd], [str(f) for f in fs]
    assert "symmetry 2 (2 episodes), 4 (1 episode)" in fs[0].detail and "90 deg" in fs[0].detail
    write(tmp_path, "e", 30, symmetry=4)
    assert len([f for f in check_dataset(tmp_path) if f.check == "mixed_symmetry"]) == 4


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


@pytest.fixture(scope="module")
def collected(tmp_path_factory):
    """A sweep and a wiggle episode collected on the real rectangle workcell, and its scene."""
    from data.collect import CollectConfig, collect_sweep, collect_wiggle
    from data.goal import register_auto
    from sim.objects import resolve_object
    from sim.workcell import Workcell

    root = tmp_path_factory.mktemp("collected")
    wc = Workcell(resolve_object("rectangle"))
    goal = register_auto(wc, np.random.default_rng(0))
    cfg = CollectConfig()
    collect_sweep(wc, root, 45, goal, seed=1, cfg=cfg)
    collect_wiggle(wc, root, 60, goal, seed=1, cfg=cfg)
    return root, wc, goal


def test_real_collected_episodes_raise_no_flags(collected):
    """The checks' thresholds against real data: a sweep and a wiggle from the simulator."""
    root = collected[0]
    flags = check_dataset(root)
    assert flags == [], format_flags(flags)
    with DatasetIndex(root) as ix:
        assert sorted(r.kind for r in ix.episodes()) == ["sweep", "wiggle"]
        with EpisodeReader(ix.episodes()[0].path) as r:
            assert len(r) > 0


def test_a_long_real_sweep_is_not_flagged_for_the_arms_overshoot(tmp_path):
    """900 sweep samples on the real workcell: the arm overshoots the box between targets
    (9 mm past a face in this one), which is not a labelling defect; the same episodes
    labelled against a goal 4 cm away are flagged."""
    from data.collect import collect_sweep
    from data.goal import register_auto
    from sim.objects import resolve_object
    from sim.workcell import Workcell

    wc = Workcell(resolve_object("rectangle"))
    rng = np.random.default_rng(0)
    wc.randomize(rng)
    goal = register_auto(wc, rng)
    collect_sweep(wc, tmp_path, 900, goal, seed=0)
    wc.close()
    assert check_dataset(tmp_path) == [], format_flags(check_dataset(tmp_path))
    with DatasetIndex(tmp_path) as ix:
        assert len(ix) == 2
        ids = [row.episode_id for row in ix.episodes()]
        ix.set_goal(ids, (np.asarray(goal.p_goal, dtype=float) + [0.04, 0.0, 0.0, 0.0]).tolist())
    flagged = {f.episode_id for f in check_dataset(tmp_path) if f.check == "outside_region"}
    assert flagged == set(ids)


def _cli_json(capsys, *argv):
    from studio.cli import main

    capsys.readouterr()
    assert main(list(argv)) == 0
    return json.loads(capsys.readouterr().out.strip().splitlines()[-1])


def test_cli_browse_filters_a_real_dataset(collected, tmp_path, capsys):
    """`studio dataset browse` on real collected episodes plus a real 3-sample sweep (too short):
    one row per episode with its flags and Δp start→end, and every filter of the panel."""
    import shutil

    from data.collect import collect_sweep
    from sim.pose import ominus
    from studio.cli import main

    src, wc, goal = collected
    root = tmp_path / "ds"
    shutil.copytree(src, root, ignore=shutil.ignore_patterns("index.sqlite*"))
    collect_sweep(wc, root, 3, goal, seed=2)
    with DatasetIndex(root) as ix:
        rows = ix.episodes()
        sweep, wiggle = (next(r for r in rows if r.kind == k and r.samples > 3) for k in ("sweep", "wiggle"))
        short = next(r for r in rows if r.samples == 3)
    d = str(root)
    main(["dataset", "tag", d, sweep.episode_id, "--add", "good"])
    main(["dataset", "label", d, wiggle.episode_id[:8], "--outcome", "success"])

    def ids(*flt):
        out = _cli_json(capsys, "dataset", "browse", d, "--json", *flt)
        assert out["total"] == 3 and out["matching"] == len(out["episodes"])
        return [e["id"] for e in out["episodes"]]

    every = _cli_json(capsys, "dataset", "browse", d, "--json")["episodes"]
    assert sorted(e["id"] for e in every) == sorted(r.episode_id for r in rows)
    for e in every:       # the row's Δp summary is the stored poses against the goal (SPEC §1)
        with EpisodeReader(root / e["file"]) as r:
            dp = ominus(r.p_goal, r.T_world_tcp, r.symmetry)
            assert e["samples"] == len(r)
        assert e["delta_p"]["dxy_mm"] == [round(float(np.hypot(*dp[k, :2]) * 1e3), 1) for k in (0, -1)]
        assert e["delta_p"]["dz_mm"] == [round(float(dp[k, 2] * 1e3), 1) for k in (0, -1)]
        assert e["delta_p"]["dpsi_deg"] == [round(math.degrees(dp[k, 3]), 1) for k in (0, -1)]
        assert e["flags"] is not None
    assert {c["check"] for e in every for c in e["flags"]} == {"too_short"}
    assert ids("--kind", "wiggle") == [wiggle.episode_id]
    assert ids("--label", "success") == [wiggle.episode_id]
    assert sorted(ids("--label", "none")) == sorted([sweep.episode_id, short.episode_id])
    assert ids("--tag", "good") == [sweep.episode_id]
    assert ids("--flagged") == [short.episode_id]
    assert ids("--flag", "too_short", "--kind", "sweep") == [short.episode_id]
    assert ids("--flag", "none", "--kind", "sweep") == [sweep.episode_id]
    assert ids("--flagged", "--kind", "wiggle") == []
    # the table: a header and one line per episode, its id, flags and Δp
    capsys.readouterr()
    assert main(["dataset", "browse", d, "--kind", "sweep"]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert len(lines) == 3 and lines[0].split()[:3] == ["id", "kind", "samples"]
    line = next(ln for ln in lines if ln.startswith(short.episode_id[:8]))
    assert "too_short" in line and "|Δxy|" in line and " 3 " in line
    assert "good" in next(ln for ln in lines if ln.startswith(sweep.episode_id[:8]))
    for bad in (["--label", "maybe"], ["--kind", "teleop"], ["--flagged", "--flag", "too_short"],
                ["--flagged", "--no-flags"]):
        with pytest.raises(SystemExit) as e:
            main(["dataset", "browse", d, *bad])
        assert e.value.code == 2
    with pytest.raises(SystemExit):
        main(["dataset", "browse", str(root / "missing")])


def test_tag_flagged_tags_every_flagged_episode_and_undo_restores(seeded, capsys):
    """`studio dataset check --tag-flagged bad` on the seeded defects: each flagged episode
    tagged, the clean one not; `undo --tags` puts back exactly the tags before (an episode
    already tagged bad keeps it), and each earlier tag change can be undone in turn."""
    from data.curation import checks_by_episode
    from studio.cli import main

    root, ids = seeded
    with DatasetIndex(root) as ix:
        ix.tag(ids["dup"], "bad")
        ix.tag(ids["clean"], "good")
        before = {r.episode_id: r.tags for r in ix.episodes()}
    flagged = set(checks_by_episode(check_dataset(root)))
    assert flagged == set(ids.values()) - {ids["clean"]}
    out = _cli_json(capsys, "dataset", "check", str(root), "--tag-flagged", "bad", "--json")
    got = out["tag_flagged"]
    assert set(got["flagged"]) == flagged and set(got["added"]) == flagged - {ids["dup"]}
    assert {f["episode_id"] for f in out["flags"]} == flagged
    with DatasetIndex(root) as ix:
        after = {r.episode_id: r.tags for r in ix.episodes()}
    assert all("bad" in after[e] for e in flagged) and after[ids["clean"]] == ["good"]
    # the same flags through the REST / panel path's function: nothing new to add
    from data.curation import tag_flagged
    with DatasetIndex(root) as ix:
        again = tag_flagged(ix, check_dataset(root))
        assert again["added"] == [] and set(again["flagged"]) == flagged
        ix.undo_tags()
    assert _cli_json(capsys, "dataset", "undo", str(root), "--tags")["tags_restored"] == got["flagged"]
    with DatasetIndex(root) as ix:
        assert {r.episode_id: r.tags for r in ix.episodes()} == before
    # earlier tag changes undo in turn: "good" on clean, then "bad" on dup
    _cli_json(capsys, "dataset", "undo", str(root), "--tags")
    assert _cli_json(capsys, "dataset", "undo", str(root), "--tags")["tags_restored"] == [ids["dup"]]
    with DatasetIndex(root) as ix:
        assert all(r.tags == [] for r in ix.episodes())
        assert ix.undo_tags() == {}
    for bad in (["--tag-flagged", " "], ["--tag-flagged", "x" * 65]):
        with pytest.raises(SystemExit) as e:
            main(["dataset", "check", str(root), *bad])
        assert e.value.code == 2


def test_undo_tags_restores_a_removed_file_tag(tmp_path):
    """A tag written in the file, removed in the index, comes back with undo as the file's
    (it then follows the file again across a rescan)."""
    meta = EpisodeMeta(object_name="usb-a", symmetry=2, kind="sweep", p_goal=GOAL, T_world_socket=SOCKET, hz=10.0,
                       image_size=(H, W), tags=["day1"])
    with EpisodeWriter(tmp_path / "a.mcap", meta) as w:
        for i in range(3):
            w.add(Sample(t_sim=i / 10, T_world_tcp=sweep_pose(i), images=(img(i, 0), img(i, 1)), contact=False))
    eid = meta.episode_id
    with DatasetIndex(tmp_path) as ix:
        ix.edit_tags(eid, add=["bad"], remove=["day1"])
        assert ix.get(eid).tags == ["bad"]
        ix.tag(eid, "day1")                     # put back by hand, then undone: off again, also after a rescan
        ix.undo_tags()
        st = (tmp_path / "a.mcap").stat()
        os.utime(tmp_path / "a.mcap", ns=(st.st_atime_ns, st.st_mtime_ns + 10**9))   # the file "changed"
        assert ix.refresh().changed == ["a.mcap"]
        assert ix.get(eid).tags == ["bad"]
        assert ix.undo_tags()["episodes"] == [eid]
        assert ix.get(eid).tags == ["day1"]
        with pytest.raises(ValueError, match="both added and removed"):
            ix.edit_tags(eid, add=["x"], remove=["x"])
        with pytest.raises(ValueError, match="unknown episode"):
            ix.edit_tags("f" * 32, add=["x"])
    with DatasetIndex(tmp_path) as ix:          # reopened: the file's tag, from the file
        assert ix.get(eid).tags == ["day1"]
        ix.refresh()
        assert ix.get(eid).tags == ["day1"]
