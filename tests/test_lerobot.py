"""LeRobot v3.0 export (data/lerobot_export.py), loaded back by LeRobot's own reader.

The reader runs in its own venv (tools/lerobot_venv.sh builds and caches .venv-lerobot:
lerobot-dataset pins opencv < 4.13, the project uses opencv 5) through tests/lerobot_reader.py,
which prints JSON and saves the decoded frames; this file compares them with the MCAP source.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from data.episode import EpisodeReader, EpisodeWriter
from data.index import DatasetIndex
from data.lerobot_export import export_lerobot, task_for
from data.sample import EpisodeMeta, Sample
from sim.pose import ominus

ROOT = Path(__file__).resolve().parents[1]
H = W = 64


def pattern(i: int, cam: int) -> np.ndarray:
    """(H, W, 3) uint8: a disc whose position moves with i (so neighbouring frames differ),
    on a gradient that differs per camera."""
    y, x = np.mgrid[0:H, 0:W].astype(np.float64)
    cx, cy = 10 + 7 * (i % 7), 12 + 9 * (i % 5)
    disc = ((x - cx) ** 2 + (y - cy) ** 2) < 100
    img = np.stack([60 + 2.5 * x, 40 + 2 * y + 60 * cam, np.full_like(x, 120.0)], axis=-1)
    img[disc] = (230, 230 - 150 * cam, 30)
    return img.clip(0, 255).astype(np.uint8)


def write(path: Path, n: int, *, object_name="usb-a", symmetry=2, hz=15.0, tags=(), outcome=None, seed=0):
    rng = np.random.default_rng(seed)
    meta = EpisodeMeta(object_name=object_name, symmetry=symmetry, kind="sweep", p_goal=[0.55, 0.01, 0.03, 0.2],
                       T_world_socket=[0.55, 0.01, 0.02, 0.2], hz=hz, image_size=(H, W), tags=list(tags),
                       seed=seed)
    with EpisodeWriter(path, meta) as w:
        for i in range(n):
            p = np.array([0.5, 0.0, 0.05, 0.0]) + rng.uniform(-0.03, 0.03, 4)
            w.add(Sample(t_sim=i / hz, T_world_tcp=p, images=(pattern(i, 0), pattern(i, 1)), contact=i % 3 == 0))
        if outcome:
            w.set_outcome(outcome)
    return meta.episode_id


@pytest.fixture(scope="session")
def lerobot_python(lerobot_background_build) -> str:
    """The python of .venv-lerobot, built (first time: ~2.5 min) or reused by the script.
    conftest.py starts the build in the background when the run begins: wait for it, then the
    script (a no-op once built) names the python."""
    t0 = time.time()
    bg = lerobot_background_build(timeout=1200)
    assert bg is None or bg[0] == 0, f"tools/lerobot_venv.sh (background) failed:\n{bg[1][-4000:]}"
    r = subprocess.run(["bash", str(ROOT / "tools" / "lerobot_venv.sh")], capture_output=True, text=True,
                       timeout=1200, cwd=ROOT)
    assert r.returncode == 0, f"tools/lerobot_venv.sh failed:\n{r.stderr[-4000:]}"
    print(f"lerobot venv ready in {time.time() - t0:.1f} s")
    return str(ROOT / r.stdout.strip().splitlines()[-1])


def read_with_lerobot(py: str, root: Path, tmp: Path, indices: list[int]) -> dict:
    env = {k: v for k, v in os.environ.items() if not k.startswith("PYTHON")}
    env.update(HF_HUB_OFFLINE="1", HF_DATASETS_OFFLINE="1", HF_HOME=str(tmp / "hf"))
    r = subprocess.run([py, str(ROOT / "tests" / "lerobot_reader.py"), str(root), str(tmp), *map(str, indices)],
                       capture_output=True, text=True, timeout=300, env=env)
    assert r.returncode == 0, r.stderr[-4000:]
    return json.loads(r.stdout.strip().splitlines()[-1])


def test_export_loads_in_lerobot_and_matches_the_mcap_source(tmp_path, lerobot_python):
    src = tmp_path / "ds"
    e_ok = write(src / "a.mcap", 12, outcome="success", seed=1)
    e_round = write(src / "b.mcap", 9, object_name="round-8", symmetry=0, seed=2)
    e_fast = write(src / "c.mcap", 14, hz=30.0, seed=3)          # exported at every 2nd sample
    e_bad = write(src / "d.mcap", 5, tags=["bad"], seed=4)
    e_del = write(src / "e.mcap", 6, seed=5)
    with DatasetIndex(src) as ix:
        ix.delete(e_del)
        ix.set_outcome(e_round, "failure")                       # a label given after the fact
        g_over = np.array([0.552, 0.008, 0.031, 0.25])
        ix.set_goal(e_fast, g_over)
    out = tmp_path / "lr"
    t0 = time.time()
    rep = export_lerobot(src, out, fps=15)
    print(f"export of {rep['frames']} frames: {time.time() - t0:.2f} s")
    assert rep["episodes"] == 3 and rep["frames"] == 12 + 9 + 7 and rep["skipped_bad"] == 1
    for rel in ("meta/info.json", "meta/stats.json", "meta/tasks.parquet", "meta/episodes/chunk-000/file-000.parquet",
                "data/chunk-000/file-000.parquet", "videos/observation.images.wrist_a/chunk-000/file-000.mp4",
                "videos/observation.images.wrist_b/chunk-000/file-000.mp4"):
        assert (out / rel).is_file(), rel
    info = json.loads((out / "meta/info.json").read_text())
    assert info["codebase_version"] == "v3.0" and info["total_frames"] == 28 and info["fps"] == 15

    picks = [0, 11, 12, 20, 21, 27]  # first / last frame of each episode
    got = read_with_lerobot(lerobot_python, out, tmp_path, picks)
    assert got["len"] == 28 and got["num_episodes"] == 3 and got["codebase_version"] == "v3.0"
    assert got["decoder"] == "torchcodec" and got["video_keys"] == ["observation.images.wrist_a",
                                                                     "observation.images.wrist_b"]
    assert {"observation.state", "action", "observation.images.wrist_a"} <= set(got["stats_keys"])
    eps = {e["source_episode_id"]: e for e in got["episodes"]}
    assert set(eps) == {e_ok, e_round, e_fast}  # deleted and "bad" ones left out
    assert eps[e_ok]["success"] is True and eps[e_round]["success"] is False and eps[e_fast]["success"] is None
    assert eps[e_round]["object"] == "round-8" and eps[e_round]["tasks"] == [task_for("round-8")]
    np.testing.assert_allclose(eps[e_fast]["goal"], g_over)
    order = [e["source_episode_id"] for e in sorted(got["episodes"], key=lambda e: e["episode_index"])]
    src_rows = {}
    for eid in order:
        with DatasetIndex(src, refresh=False) as ix:
            r = ix.reader(eid)
        step = 2 if eid == e_fast else 1
        src_rows[eid] = (r, step)
    offsets = np.cumsum([0] + [eps[e]["length"] for e in order])
    for i in picks:
        rec = got["frames"][str(i)]
        e = int(np.searchsorted(offsets, i, side="right") - 1)
        eid = order[e]
        r, step = src_rows[eid]
        j = (i - offsets[e]) * step  # the source sample behind this frame
        assert rec["episode_index"] == e and rec["frame_index"] == i - offsets[e] and rec["index"] == i
        assert abs(rec["timestamp"] - (i - offsets[e]) / 15) < 1e-6
        assert rec["task"] == task_for(r.meta.object_name)
        np.testing.assert_allclose(rec["observation.state"], r.T_world_tcp[j], atol=1e-6)
        np.testing.assert_allclose(rec["action"], ominus(r.p_goal, r.T_world_tcp[j], r.symmetry), atol=1e-6)
        assert rec["observation.contact"] == float(r.contact[j])
        for cam in (0, 1):
            dec = np.load(tmp_path / f"frame_{i}_{cam}.npy")
            assert dec.shape == (H, W, 3)
            own = np.abs(dec.astype(int) - r.image(j, cam).astype(int)).mean()
            other = np.abs(dec.astype(int) - r.image(j + step if j + step < len(r) else j - step, cam)
                           .astype(int)).mean()
            assert own < 4.0 and own < other / 2, (i, cam, own, other)  # the right frame, decoded well
    for r, _ in src_rows.values():
        r.close()


def test_include_bad_and_bad_input(tmp_path):
    src = tmp_path / "ds"
    write(src / "a.mcap", 4, tags=["bad"])
    with pytest.raises(ValueError, match="does not exist"):
        export_lerobot(tmp_path / "nope", tmp_path / "o1")
    (tmp_path / "empty").mkdir()
    with pytest.raises(ValueError, match="nothing to export"):
        export_lerobot(tmp_path / "empty", tmp_path / "o2")
    with pytest.raises(ValueError, match="1 tagged 'bad', use --include-bad"):
        export_lerobot(src, tmp_path / "o3")
    (tmp_path / "taken").mkdir()
    with pytest.raises(FileExistsError, match="already exists"):
        export_lerobot(src, tmp_path / "taken", include_bad=True)
    with pytest.raises(ValueError, match="fps"):
        export_lerobot(src, tmp_path / "o4", fps=0)
    with pytest.raises(ValueError, match="not --fps 10"):
        export_lerobot(src, tmp_path / "o5", fps=10, include_bad=True)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ds", "empty", "taken"]  # nothing half-written
    assert list((tmp_path / "taken").iterdir()) == []
    rep = export_lerobot(src, tmp_path / "o6", include_bad=True)
    assert rep["episodes"] == 1 and rep["frames"] == 4
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ds", "empty", "o6", "taken"]


def test_failure_mid_export_leaves_nothing(tmp_path, monkeypatch):
    import data.lerobot_export as lx

    src = tmp_path / "ds"
    write(src / "a.mcap", 4)

    def boom(*a, **k):
        raise OSError("disk full (simulated)")
    monkeypatch.setattr(lx, "_card", boom)  # the last step before the rename
    with pytest.raises(OSError, match="disk full"):
        export_lerobot(src, tmp_path / "out")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ds"]
    with EpisodeReader(src / "a.mcap") as r:
        assert len(r) == 4


if __name__ == "__main__":
    sys.exit(pytest.main([__file__, "-q", "-s"]))
