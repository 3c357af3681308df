"""Data format layer: episodes (MCAP), recovery, index, dataset, stats, rerun export."""
from __future__ import annotations

import json
import os
import pickle
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as hst

from data.dataset import DeltaPoseDataset
from data.episode import (SIM_EPOCH_NS, TOPIC_CALIBRATIONS, TOPIC_EPISODE, TOPIC_IMAGES, TOPIC_LABEL, TOPIC_TCP,
                          TOPIC_TF, EpisodeReader, EpisodeWriter, _metadata_record, _pose_msg, encode_jpeg, pose_from_msg, recover, t_to_ns)
from data.index import DatasetIndex
from data.sample import EpisodeMeta, Sample
from data.stats import dataset_stats
from sim.pose import ominus

ROOT = Path(__file__).resolve().parents[1]
GOLDEN_DIR = Path(__file__).parent / "golden"
H = W = 32


# ---------------------------------------------------------------------------- helpers
def make_meta(**kw) -> EpisodeMeta:
    d = dict(object_name="usb-a", symmetry=2, kind="sweep", split="train", p_goal=[0.55, 0.01, 0.03, 0.2],
             T_world_socket=[0.55, 0.01, 0.02, 0.2], hz=10.0, image_size=(H, W), seed=3,
             object_toml='name = "usb-a"\n', config={"table_rgba": [1, 1, 1, 1]})
    d.update(kw)
    return EpisodeMeta(**d)


def pattern(i: int, cam: int, h: int = H, w: int = W) -> np.ndarray:
    """Smooth RGB pattern (JPEG-friendly), distinct per sample and camera."""
    y, x = np.mgrid[0:h, 0:w].astype(np.float64)
    r = 127 + 100 * np.sin(x / 5.0 + 0.3 * i)
    g = 127 + 100 * np.cos(y / 6.0 - 0.2 * i)
    b = np.full_like(x, 40.0 + 80 * cam + (i % 7) * 10)
    return np.stack([r, g, b], axis=-1).astype(np.uint8)


def make_samples(n: int, hz: float = 10.0, t0: float = 0.0, seed: int = 0) -> list[Sample]:
    rng = np.random.default_rng(seed)
    out = []
    for i in range(n):
        p = np.array([0.5 + rng.uniform(-0.08, 0.08), rng.uniform(-0.08, 0.08), rng.uniform(0.04, 0.15),
                      rng.uniform(-0.7, 0.7)])
        out.append(Sample(t_sim=t0 + i / hz, T_world_tcp=p, images=(pattern(i, 0), pattern(i, 1)),
                          contact=bool(i % 4 == 0)))
    return out


def write_episode(path: Path, n: int = 12, meta: EpisodeMeta | None = None, **wkw) -> tuple[Path, list[Sample]]:
    meta = meta or make_meta()
    samples = make_samples(n, hz=meta.hz)
    with EpisodeWriter(path, meta, **wkw) as w:
        for s in samples:
            w.add(s)
    return w.path, samples


def write_raw_episode(path: Path, meta: EpisodeMeta, log_times_s: list[float], drop_image_b: set[int] = frozenset()):
    """An episode written with the raw mcap Writer, with chosen log times / missing messages."""
    from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
    from foxglove_schemas_protobuf.PoseInFrame_pb2 import PoseInFrame
    from mcap.writer import Writer
    from mcap_protobuf.schema import build_file_descriptor_set

    with open(path, "wb") as f:
        w = Writer(f)
        w.start()
        w.add_metadata("episode", _metadata_record(meta))
        si = w.register_schema("foxglove.CompressedImage", "protobuf",
                               build_file_descriptor_set(CompressedImage).SerializeToString())
        sp = w.register_schema("foxglove.PoseInFrame", "protobuf",
                               build_file_descriptor_set(PoseInFrame).SerializeToString())
        sj = w.register_schema("easyinsert.Label", "jsonschema", b"{}")
        ca = w.register_channel(TOPIC_IMAGES[0], "protobuf", si)
        cb = w.register_channel(TOPIC_IMAGES[1], "protobuf", si)
        ct = w.register_channel(TOPIC_TCP, "protobuf", sp)
        cl = w.register_channel(TOPIC_LABEL, "json", sj)
        ce = w.register_channel(TOPIC_EPISODE, "json", sj)
        w.add_message(ce, SIM_EPOCH_NS, meta.to_json().encode(), SIM_EPOCH_NS)
        for i, t in enumerate(log_times_s):
            ns = t_to_ns(t)
            pose = [0.5, 0.0, 0.1, 0.1 * i]
            img = CompressedImage(data=encode_jpeg(pattern(i, 0)), format="jpeg").SerializeToString()
            w.add_message(ca, ns, img, ns)
            if i not in drop_image_b:
                w.add_message(cb, ns, img, ns)
            w.add_message(ct, ns, _pose_msg(pose, ns), ns)
            w.add_message(cl, ns, json.dumps({"t_sim": t, "T_world_tcp": pose, "contact": False}).encode(), ns)
        w.finish()


# ---------------------------------------------------------------------------- sample / meta
def test_meta_json_round_trip_and_validation():
    m = make_meta(tags=["a", "b"])
    m2 = EpisodeMeta.from_json(m.to_json())
    assert m2 == m and isinstance(m2.image_size, tuple) and len(m.episode_id) == 32
    with pytest.raises(ValueError, match="kind"):
        make_meta(kind="teleop")
    with pytest.raises(ValueError, match="p_goal"):
        make_meta(p_goal=[1, 2, 3])
    with pytest.raises(ValueError, match="missing"):
        EpisodeMeta.from_dict({"object_name": "x"})


@settings(max_examples=60, deadline=None)
@given(hst.lists(hst.floats(-2, 2, allow_nan=False), min_size=3, max_size=3), hst.floats(-3.14159, 3.14159))
def test_pose_message_round_trip(xyz, psi):
    p = np.array(xyz + [psi])
    np.testing.assert_allclose(pose_from_msg(_pose_msg(p, SIM_EPOCH_NS)), p, atol=1e-12)


# ---------------------------------------------------------------------------- writer / reader
def test_round_trip(tmp_path):
    meta = make_meta()
    path, samples = write_episode(tmp_path / "ep.mcap", n=15, meta=meta)
    assert path.exists() and not (tmp_path / "ep.mcap.partial").exists()
    with EpisodeReader(path) as r:
        assert len(r) == 15 and r.complete and not r.recovered
        assert r.meta == meta
        np.testing.assert_array_equal(r.t_sim, [s.t_sim for s in samples])
        np.testing.assert_array_equal(r.T_world_tcp, np.stack([s.T_world_tcp for s in samples]))
        np.testing.assert_array_equal(r.contact, [s.contact for s in samples])
        np.testing.assert_allclose(r.delta_p(), ominus(meta.p_goal, r.T_world_tcp, 2))
        for i in (0, 7, -1):
            s = r[i]
            for cam in (0, 1):
                img = s.images[cam]
                assert img.shape == (H, W, 3) and img.dtype == np.uint8
                err = np.abs(img.astype(int) - samples[i].images[cam].astype(int)).mean()
                assert err < 6, err  # JPEG q90 on a smooth pattern; an RGB/BGR swap gives ~60
        assert [e.index for e in r][:3] == [0, 1, 2]
        with pytest.raises(IndexError):
            r[15]


def test_standard_mcap_tools_read_it(tmp_path):
    from mcap.reader import make_reader
    from mcap_protobuf.decoder import DecoderFactory

    meta = make_meta()
    path, samples = write_episode(tmp_path / "ep.mcap", n=5, meta=meta)
    with open(path, "rb") as f:
        rd = make_reader(f, decoder_factories=[DecoderFactory()])
        summary = rd.get_summary()
        names = {c.topic: summary.schemas[c.schema_id].name for c in summary.channels.values()}
        assert names["/wrist_a/image"] == names["/wrist_b/image"] == "foxglove.CompressedImage"
        assert names["/tcp"] == names["/goal"] == "foxglove.PoseInFrame"
        # 5 samples x (2 images, /tcp, /label, /tf) + /episode, /goal, 2 calibrations, the start /tf (format v2)
        assert summary.statistics.channel_message_counts and summary.statistics.message_count == 5 * 5 + 2 + 2 + 1
        md = {m.name: m.metadata for m in rd.iter_metadata()}
        assert EpisodeMeta.from_json(md["episode"]["meta"]) == meta
        tcp, imgs, labels = [], [], []
        for schema, channel, message, dec in rd.iter_decoded_messages(topics=["/tcp", "/wrist_a/image"]):
            if channel.topic == "/tcp":
                assert dec.frame_id == "world"
                tcp.append(pose_from_msg(message.data))
            else:
                assert dec.format == "jpeg" and dec.frame_id == "wrist_a"
                imgs.append(dec.data)
        for schema, channel, message in rd.iter_messages(topics=["/label"]):
            assert schema.encoding == "jsonschema" and channel.message_encoding == "json"
            labels.append(json.loads(message.data))
        assert len(imgs) == 5 and len(labels) == 5
        np.testing.assert_allclose(np.stack(tcp), np.stack([s.T_world_tcp for s in samples]), atol=1e-12)
        assert labels[0]["t_sim"] == samples[0].t_sim
        np.testing.assert_allclose(labels[1]["delta_p"], ominus(meta.p_goal, samples[1].T_world_tcp, 2))


def test_pre_encoded_jpegs_stored_verbatim(tmp_path):
    jpa, jpb = encode_jpeg(pattern(0, 0), 50), encode_jpeg(pattern(0, 1), 50)
    with EpisodeWriter(tmp_path / "e.mcap", make_meta()) as w:
        w.add(Sample(t_sim=0.0, T_world_tcp=np.zeros(4), images=None, contact=False, jpegs=(jpa, jpb)))
    with EpisodeReader(tmp_path / "e.mcap") as r:
        assert r.jpeg(0, 0) == jpa and r.jpeg(0, 1) == jpb


def test_writer_errors_and_partial_lifecycle(tmp_path):
    meta = make_meta()
    w = EpisodeWriter(tmp_path / "e.mcap", meta)
    assert w.partial_path.exists() and not w.path.exists()
    with pytest.raises(ValueError, match="image_size"):
        w.add(Sample(0.0, np.zeros(4), (np.zeros((8, 8, 3), np.uint8),) * 2, False))
    with pytest.raises(ValueError, match="T_world_tcp"):
        w.add(Sample(0.0, np.zeros(3), (pattern(0, 0), pattern(0, 1)), False))
    w.add(make_samples(1)[0])
    with pytest.raises(ValueError, match="strictly increase"):
        w.add(make_samples(1)[0])
    with pytest.raises(FileExistsError, match="partial"):
        EpisodeWriter(tmp_path / "e.mcap", make_meta())
    with EpisodeReader(w.partial_path) as live:  # a live partial is readable up to the last flush
        assert not live.complete and len(live) == 0 and live.meta == meta
    w._flush()
    with EpisodeReader(w.partial_path) as live:
        assert len(live) == 1
    w.close()
    assert w.path.exists() and not w.partial_path.exists()
    with pytest.raises(ValueError, match="closed"):
        w.add(make_samples(2)[1])
    with pytest.raises(FileExistsError):
        EpisodeWriter(tmp_path / "e.mcap", make_meta())
    with pytest.raises(ValueError, match=".mcap"):
        EpisodeWriter(tmp_path / "e.bag", make_meta())


def test_goal_reregistration_in_file(tmp_path):
    meta = make_meta()
    new_goal = [0.551, 0.012, 0.029, 0.21]
    with EpisodeWriter(tmp_path / "e.mcap", meta) as w:
        for s in make_samples(3):
            w.add(s)
        w.set_goal(new_goal)
    with EpisodeReader(tmp_path / "e.mcap") as r:
        np.testing.assert_allclose(r.p_goal, new_goal, atol=1e-12)
        np.testing.assert_allclose(r.delta_p(), ominus(new_goal, r.T_world_tcp, 2), atol=1e-12)


def test_golden_file_still_reads():
    sys.path.insert(0, str(GOLDEN_DIR))
    try:
        import make_golden as g
    finally:
        sys.path.remove(str(GOLDEN_DIR))
    path = GOLDEN_DIR / "episode_v1.mcap"
    assert path.stat().st_size < 20_000
    with EpisodeReader(path) as r:
        assert r.meta.episode_id == g.EPISODE_ID and r.meta.object_name == "usb-a" and r.meta.symmetry == 2
        assert r.meta.image_size == (16, 16) and r.meta.tags == ["golden"] and r.complete
        assert len(r) == 2
        np.testing.assert_array_equal(r.T_world_tcp, g.POSES)
        np.testing.assert_array_equal(r.t_sim, g.T_SIM)
        assert list(r.contact) == g.CONTACT
        np.testing.assert_array_equal(r.p_goal, g.P_GOAL)
        for k in range(2):
            for cam in range(2):
                img = r.image(k, cam)
                assert img.shape == (16, 16, 3)
                assert np.abs(img.astype(int) - g.pattern(k, cam).astype(int)).mean() < 6


def _golden(name: str):
    sys.path.insert(0, str(GOLDEN_DIR))
    try:
        import make_golden as g
    finally:
        sys.path.remove(str(GOLDEN_DIR))
    return g, GOLDEN_DIR / name


def test_golden_v2_file_reads_with_frames_and_outcome():
    g, path = _golden("episode_v2.mcap")
    assert path.stat().st_size < 20_000
    with EpisodeReader(path) as r:
        assert r.meta.episode_id == g.EPISODE_ID_V2 and r.meta.object_name == g.OBJECT_V2 and r.complete
        assert len(r) == 2 and r.outcome == "success"
        np.testing.assert_array_equal(r.T_world_tcp, g.POSES)
        np.testing.assert_array_equal(r.t_sim, g.T_SIM)
        np.testing.assert_array_equal(r.p_goal, g.P_GOAL)
        assert r.topic_counts[TOPIC_TF] == 3 and r.topic_counts[TOPIC_CALIBRATIONS[1]] == 1
        for k in range(2):
            assert np.abs(r.image(k, 1).astype(int) - g.pattern(k, 1).astype(int)).mean() < 6
    with EpisodeReader(GOLDEN_DIR / "episode_v1.mcap") as r:  # format 1: no frames, no label
        assert r.outcome is None and TOPIC_TF not in r.topic_counts and len(r) == 2


def _decoded(path: Path, topics: list[str]) -> dict[str, list]:
    """{topic: [(log_time, decoded protobuf)]} decoded with foxglove-schemas-protobuf's own
    descriptors through the mcap protobuf decoder (what Foxglove reads)."""
    from mcap.reader import make_reader
    from mcap_protobuf.decoder import DecoderFactory

    out: dict[str, list] = {t: [] for t in topics}
    with open(path, "rb") as f:
        rd = make_reader(f, decoder_factories=[DecoderFactory()])
        for schema, channel, message, dec in rd.iter_decoded_messages(topics=topics):
            out[channel.topic].append((message.log_time, schema.name, dec))
    return out


def _tree(tfs) -> dict[str, tuple[str, np.ndarray]]:
    from data.episode.frames import matrix_from_transform
    return {tf.child_frame_id: (tf.parent_frame_id, matrix_from_transform(tf)) for tf in tfs.transforms}


def _chain(tree, frame: str) -> np.ndarray:
    """T_world_frame by walking parent links up to "world"."""
    T = np.eye(4)
    while frame != "world":
        parent, T_pf = tree[frame]
        T = T_pf @ T
        frame = parent
    return T


def test_foxglove_frames_chain_to_the_simulated_cameras(tmp_path):
    """The /tf tree of an episode written like the collector does (meta from a real workcell)
    puts each camera where MuJoCo rendered it, and tcp / goal / socket at the stored poses."""
    from data.episode.frames import intrinsics
    from sim.objects import resolve_object
    from sim.scene import CAMERA_NAMES
    from sim.workcell import Workcell

    import mujoco

    from sim.scene import WorkcellConfig

    wc = Workcell(resolve_object("type-c"), WorkcellConfig(cam_jitter_mm=3.0, cam_jitter_deg=3.0))
    wc.set_socket_pose(np.array([0.52, 0.04, wc.spec.socket.outer_mm[2] / 1000.0, 0.3]))
    jitter = wc.jitter_cameras(np.random.default_rng(5))  # a scene's camera mount jitter, recorded
    mujoco.mj_forward(wc.model, wc.data)
    tcp = wc.tcp_pose()
    cams = {}
    for name in CAMERA_NAMES:
        cid = wc.model.camera(name).id
        T = np.eye(4)
        T[:3, :3] = wc.data.cam_xmat[cid].reshape(3, 3) @ np.diag([1.0, -1.0, -1.0])  # -> optical
        T[:3, 3] = wc.data.cam_xpos[cid]
        cams[name] = T
    fovy = float(wc.model.cam_fovy[wc.model.camera(CAMERA_NAMES[0]).id])
    meta = make_meta(object_name=wc.spec.name, object_toml=wc.spec_file.source, symmetry=wc.spec.symmetry,
                     T_world_socket=[float(v) for v in wc.socket_pose], image_size=(48, 64),
                     config={"workcell": wc.cfg.to_dict(), "camera_jitter": jitter})
    poses = [tcp, tcp + np.array([0.01, -0.02, 0.03, 0.4])]
    path = tmp_path / "fx.mcap"
    with EpisodeWriter(path, meta) as w:
        for k, p in enumerate(poses):
            w.add(Sample(t_sim=k / 10, T_world_tcp=p, images=(pattern(k, 0, 48, 64), pattern(k, 1, 48, 64)),
                         contact=False))
    topics = [TOPIC_TF, *TOPIC_CALIBRATIONS, *TOPIC_IMAGES]
    dec = _decoded(path, topics)
    assert {name for _, name, _ in dec[TOPIC_TF]} == {"foxglove.FrameTransforms"}
    assert len(dec[TOPIC_TF]) == 1 + len(poses)  # the start tree, then one per sample
    with EpisodeReader(path) as r:
        sample_times = list(r.table.log_time)
    for k, (lt, _, tfs) in enumerate(dec[TOPIC_TF][1:]):
        assert lt == sample_times[k]
        tree = _tree(tfs)
        assert set(tree) == {"tcp", "goal", "socket", *meta.camera_names}
        T_tcp = _chain(tree, "tcp")
        np.testing.assert_allclose(T_tcp[:3, 3], poses[k][:3], atol=1e-12)
        assert abs(np.arctan2(T_tcp[1, 0], T_tcp[0, 0]) - poses[k][3]) < 1e-9
        for key, want in (("goal", meta.p_goal), ("socket", meta.T_world_socket)):
            T = _chain(tree, key)
            np.testing.assert_allclose([*T[:3, 3], np.arctan2(T[1, 0], T[0, 0])], want, atol=1e-9)
        if k == 0:  # the arm is where MuJoCo rendered it: cameras chained through tcp match MuJoCo's
            for name, want in cams.items():
                T = _chain(tree, name)
                ang = np.degrees(np.arccos(np.clip((np.trace(T[:3, :3].T @ want[:3, :3]) - 1) / 2, -1, 1)))
                print(f"{name}: {np.abs(T[:3, 3] - want[:3, 3]).max() * 1e3:.3f} mm, {ang:.3f} deg from MuJoCo")
                assert np.abs(T[:3, 3] - want[:3, 3]).max() < 1e-4, (name, T[:3, 3], want[:3, 3])
                assert ang < 0.05, (name, ang)
    from data.episode.frames import camera_mounts
    nominal = camera_mounts(make_meta(object_name=meta.object_name, object_toml=meta.object_toml))
    T0 = _chain(_tree(dec[TOPIC_TF][1][2]), "tcp")
    for name, want in cams.items():  # without the recorded jitter the mount would be mm off
        assert np.abs((T0 @ nominal[name])[:3, 3] - want[:3, 3]).max() > 5e-4
    for cam, topic in enumerate(TOPIC_CALIBRATIONS):
        ((lt, schema, cal),) = dec[topic]
        assert schema == "foxglove.CameraCalibration" and lt == SIM_EPOCH_NS
        assert cal.frame_id == meta.camera_names[cam] == dec[TOPIC_IMAGES[cam]][0][2].frame_id
        assert (cal.width, cal.height) == (64, 48)
        K = np.array(cal.K).reshape(3, 3)
        np.testing.assert_allclose(K, intrinsics((48, 64), fovy))
        assert abs(2 * np.degrees(np.arctan(24 / K[1, 1])) - fovy) < 1e-9  # vertical fov of MuJoCo's camera
        np.testing.assert_allclose(np.array(cal.P).reshape(3, 4)[:, :3], K)


def test_foxglove_layout_shipped_and_its_topics_exist():
    from mcap.reader import make_reader

    from data.foxglove import foxglove_layout, layout_json

    assert (ROOT / "docs" / "foxglove_layout.json").read_text() == layout_json()  # the shipped file is current
    lay = foxglove_layout()
    kinds = sorted(k.split("!")[0] for k in lay["configById"])
    assert kinds == ["3D", "Image", "Image", "Plot"]

    def leaves(node):
        return [node] if isinstance(node, str) else leaves(node["first"]) + leaves(node["second"])
    assert sorted(leaves(lay["layout"])) == sorted(lay["configById"])
    with open(GOLDEN_DIR / "episode_v2.mcap", "rb") as f:
        summary = make_reader(f).get_summary()
    topics = {c.topic: summary.schemas[c.schema_id].name for c in summary.channels.values()}
    cfg = lay["configById"]
    for t in cfg["3D!easyinsert"]["topics"]:
        assert t in topics, t
    for pid in ("Image!wrist_a", "Image!wrist_b"):
        im = cfg[pid]["imageMode"]
        assert topics[im["imageTopic"]] == "foxglove.CompressedImage"
        assert topics[im["calibrationTopic"]] == "foxglove.CameraCalibration"
    paths = [p["value"] for p in cfg["Plot!delta_p"]["paths"]]
    assert paths == [f"/label.delta_p[{k}]" for k in range(4)] and topics["/label"] == "easyinsert.Label"


def test_outcome_label_in_file(tmp_path):
    meta = make_meta()
    w = EpisodeWriter(tmp_path / "o.mcap", meta)
    for s in make_samples(3):
        w.add(s)
    with pytest.raises(ValueError, match="outcome must be one of"):
        w.set_outcome("maybe")
    w.set_outcome("failure")
    w.set_outcome("Success", note="operator pressed S")  # the last label wins
    partial = w.partial_path.read_bytes()
    w.close()
    with EpisodeReader(tmp_path / "o.mcap") as r:
        assert r.outcome == "success" and r.metadata["outcome"]["note"] == "operator pressed S"
    (tmp_path / "c.mcap.partial").write_bytes(partial)  # a crash right after labelling keeps the label
    (rep,) = recover(tmp_path)
    assert rep.action == "recovered"
    with EpisodeReader(tmp_path / "c.mcap") as r:
        assert r.outcome == "success" and len(r) == 3


# ---------------------------------------------------------------------------- crash safety
CHILD = textwrap.dedent("""
    import sys, time
    import numpy as np
    sys.path.insert(0, {root!r})
    from data.episode import EpisodeWriter
    from data.sample import EpisodeMeta, Sample
    hz = {hz}
    meta = EpisodeMeta(object_name="usb-a", symmetry=2, kind="sweep", p_goal=[0.5, 0, 0.03, 0],
                       T_world_socket=[0.5, 0, 0.02, 0], hz=hz, image_size=(32, 32))
    img = np.full((32, 32, 3), 128, np.uint8)
    w = EpisodeWriter({path!r}, meta, flush_every_s=1.0)
    for i in range(100000):
        w.add(Sample(t_sim=i / hz, T_world_tcp=np.array([0.5, 0.0, 0.1, 0.0]) + 1e-3 * i,
                     images=(img, img), contact=False))
        print(i + 1, flush=True)
        time.sleep(0.002)
""")


def test_sigkill_loses_at_most_one_second(tmp_path):
    hz, n_kill = 10.0, 37
    path = tmp_path / "crash.mcap"
    proc = subprocess.Popen([sys.executable, "-c", CHILD.format(root=str(ROOT), hz=hz, path=str(path))],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT)
    written = 0
    for line in proc.stdout:
        written = int(line)
        if written >= n_kill:
            proc.send_signal(signal.SIGKILL)
            break
    rest = proc.stdout.read()
    proc.wait(timeout=10)
    assert proc.returncode == -signal.SIGKILL, proc.stderr.read()
    written = max([written] + [int(x) for x in rest.split()])  # samples the child reported as added
    assert (tmp_path / "crash.mcap.partial").exists() and not path.exists()
    reports = recover(tmp_path)
    assert len(reports) == 1 and reports[0].action == "recovered", reports
    kept = reports[0].samples_kept
    lost = written - kept
    print(f"SIGKILL after {written} samples at {hz:g} Hz: recovered {kept}, lost {lost} ({lost / hz:.2f} s)")
    assert kept >= written - hz * 1.0, (written, kept)
    assert not (tmp_path / "crash.mcap.partial").exists() and path.exists()
    with EpisodeReader(path) as r:
        assert r.complete and r.recovered and len(r) == kept
        np.testing.assert_allclose(r.t_sim, np.arange(kept) / hz)
        assert r.metadata["episode"]["recovered_samples"] == str(kept)
        r.image(kept - 1, 1)
    from mcap.reader import make_reader
    with open(path, "rb") as f:
        assert make_reader(f).get_summary().statistics.channel_message_counts


def test_recover_truncated_partial_keeps_flushed_chunks(tmp_path):
    """Deterministic version: a writer 'dies' (its partial is copied) mid-chunk."""
    meta = make_meta(hz=10.0)
    w = EpisodeWriter(tmp_path / "live.mcap", meta, flush_every_s=1.0)
    sizes = {}
    for s in make_samples(25, hz=10.0):  # flushes after t=1.0 (11 samples) and t=2.0 (21)
        w.add(s)
        sizes[w.n_flushed] = w.partial_path.stat().st_size
    assert w.n_flushed == 21 and sorted(sizes) == [0, 11, 21]
    data = w.partial_path.read_bytes()
    w.discard()
    (tmp_path / "a.mcap.partial").write_bytes(data)
    torn = (sizes[11] + sizes[21]) // 2  # inside the second chunk
    (tmp_path / "b.mcap.partial").write_bytes(data[:torn])
    reps = {r.partial.name: r for r in recover(tmp_path)}
    assert reps["a.mcap.partial"].samples_kept == 21
    assert reps["b.mcap.partial"].samples_kept == 11, reps["b.mcap.partial"]
    with EpisodeReader(tmp_path / "b.mcap") as r:
        assert len(r) == 11 and r.recovered and r.meta == meta


def test_recover_quarantines_garbage_and_skips_live_writer(tmp_path):
    (tmp_path / "junk.mcap.partial").write_bytes(os.urandom(3000))
    w = EpisodeWriter(tmp_path / "live.mcap", make_meta())
    w.add(make_samples(1)[0])
    reps = {r.partial.name: r for r in recover(tmp_path)}
    assert reps["junk.mcap.partial"].action == "quarantined"
    assert "nothing readable" in reps["junk.mcap.partial"].detail
    assert (tmp_path / "quarantine" / "junk.mcap.partial").exists() and not (tmp_path / "junk.mcap.partial").exists()
    assert reps["live.mcap.partial"].action == "skipped" and w.partial_path.exists()
    w.close()
    assert recover(tmp_path) == []
    # header-only partial (killed before the first sample): metadata but no sample -> quarantined
    w2 = EpisodeWriter(tmp_path / "empty.mcap", make_meta())
    data = w2.partial_path.read_bytes()
    w2.discard()
    (tmp_path / "empty.mcap.partial").write_bytes(data)
    (rep,) = recover(tmp_path)
    assert rep.action == "quarantined" and "no complete sample" in rep.detail
    with pytest.raises(ValueError, match="does not exist"):
        recover(tmp_path / "nope")


# ---------------------------------------------------------------------------- index
def _three_episodes(root: Path):
    a, _ = write_episode(root / "a.mcap", 6, make_meta(object_name="usb-a", kind="sweep", tags=["day1"]))
    b, _ = write_episode(root / "sub" / "b.mcap", 4, make_meta(object_name="usb-a", kind="wiggle"))
    c, _ = write_episode(root / "c.mcap", 5, make_meta(object_name="round-8", kind="sweep", symmetry=0,
                                                       split="heldout"))
    return [EpisodeReader(p).meta.episode_id for p in (a, b, c)]


def test_index_filters_tags_delete_undo_and_goal_override(tmp_path):
    ea, eb, ec = _three_episodes(tmp_path)
    ix = DatasetIndex(tmp_path)
    rep = ix.last_report
    assert sorted(rep.added) == ["a.mcap", "c.mcap", "sub/b.mcap"] and rep.episodes == 3
    assert (tmp_path / "index.sqlite").exists()
    assert ix._db.execute("PRAGMA journal_mode").fetchone()[0] == "wal"
    assert {r.episode_id for r in ix.episodes(object="usb-a")} == {ea, eb}
    assert [r.episode_id for r in ix.episodes(kind="wiggle")] == [eb]
    assert [r.episode_id for r in ix.episodes(split="heldout")] == [ec]
    assert [r.episode_id for r in ix.episodes(tag="day1")] == [ea]
    assert ix.get(eb).samples == 4 and ix.summary()["by_kind"] == {"sweep": 11, "wiggle": 4}
    # tags
    ix.tag([eb, ec], "good")
    assert {r.episode_id for r in ix.episodes(tag="good")} == {eb, ec}
    assert [r.episode_id for r in ix.episodes(tag=["good", "day1"])] == []
    ix.untag(ec, "good")
    ix.untag(ea, "day1")  # a file tag: stays removed across refresh
    ix.refresh()
    assert [r.episode_id for r in ix.episodes(tag="good")] == [eb] and ix.episodes(tag="day1") == []
    with pytest.raises(ValueError, match="unknown episode id"):
        ix.tag("f" * 32, "x")
    # soft delete / undo
    ix.delete(eb)
    assert not (tmp_path / "sub" / "b.mcap").exists() and (tmp_path / ".trash" / "sub" / "b.mcap").exists()
    assert eb not in {r.episode_id for r in ix.episodes()}
    assert ix.refresh().removed == [] and len(ix) == 2
    assert [r.episode_id for r in ix.episodes(deleted_only=True)] == [eb]
    assert ix.undo() == [eb]
    assert (tmp_path / "sub" / "b.mcap").exists() and len(ix) == 3 and ix.refresh().unchanged == 3
    # goal override relabels without touching files
    g = ix.get(ea).p_goal_file + np.array([0.01, -0.005, 0.002, 0.1])
    before = DeltaPoseDataset(tmp_path, filter={"object": "usb-a", "kind": "sweep"}).delta_p_array()
    ix.set_goal(ea, g, note="re-registered")
    with ix.reader(ea) as r:
        np.testing.assert_allclose(r.p_goal, g)
        after = DeltaPoseDataset(tmp_path, filter={"object": "usb-a", "kind": "sweep"}).delta_p_array()
        np.testing.assert_allclose(after, ominus(g, r.T_world_tcp, 2).astype(np.float32), atol=1e-7)
    assert not np.allclose(before, after)
    ix.clear_goal(ea)
    np.testing.assert_allclose(ix.get(ea).p_goal, ix.get(ea).p_goal_file)
    # removed and moved files
    (tmp_path / "c.mcap").unlink()
    os.replace(tmp_path / "a.mcap", tmp_path / "sub" / "a2.mcap")
    rep = ix.refresh()
    assert rep.removed == ["c.mcap"] and rep.moved == ["sub/a2.mcap"] and len(ix) == 2
    assert ix.get(ea).tags == []  # the untag survived the move
    ix.close()


def test_outcome_round_trip_through_index_and_file(tmp_path):
    a, _ = write_episode(tmp_path / "a.mcap", 4)
    with EpisodeWriter(tmp_path / "b.mcap", make_meta()) as w:
        for s in make_samples(4):
            w.add(s)
        w.set_outcome("failure")  # given when the teleop episode ended
    c, _ = write_episode(tmp_path / "c.mcap", 4)
    ea, eb, ec = (EpisodeReader(p).meta.episode_id for p in (a, tmp_path / "b.mcap", c))
    with DatasetIndex(tmp_path) as ix:
        assert ix.get(eb).outcome == ix.get(eb).outcome_file == "failure" and ix.outcome(ea) is None
        ix.set_outcome(ea, "success", note="pressed S")
        ix.set_outcome(eb, "success")           # overrides the file's label
        ix.set_outcome(ec, None)                # explicitly unlabelled
        assert (ix.outcome(ea), ix.outcome(eb), ix.outcome(ec)) == ("success", "success", None)
        assert ix.get(eb).outcome_file == "failure"
        assert {r.episode_id for r in ix.episodes(outcome="success")} == {ea, eb}
        assert [r.episode_id for r in ix.episodes(outcome="unlabelled")] == [ec]
        assert ix.summary()["by_outcome"] == {"success": 2, "failure": 0, "unlabelled": 1}
        ix.clear_outcome(eb)
        assert ix.outcome(eb) == "failure" and [r.episode_id for r in ix.episodes(outcome="failure")] == [eb]
        with pytest.raises(ValueError, match="outcome must be one of"):
            ix.set_outcome(ea, "great")
        with pytest.raises(ValueError, match="outcome filter"):
            ix.episodes(outcome="great")
        with pytest.raises(ValueError, match="unknown episode id"):
            ix.set_outcome("f" * 32, "success")
    with DatasetIndex(tmp_path) as ix:  # persisted
        assert ix.outcome(ea) == "success" and ix.get(ea).tags == []


def test_index_schema_1_file_still_opens(tmp_path):
    """An index written by schema-1 code (no outcome column or table) is migrated in place,
    keeping the user's edits, and then reads the file labels."""
    import sqlite3

    with EpisodeWriter(tmp_path / "b.mcap", make_meta()) as w:
        for s in make_samples(4):
            w.add(s)
        w.set_outcome("success")
    a, _ = write_episode(tmp_path / "a.mcap", 4)
    ea = EpisodeReader(a).meta.episode_id
    with DatasetIndex(tmp_path) as ix:
        ix.tag(ea, "keep")
        ix.set_goal(ea, [0.5, 0.0, 0.03, 0.1])
    db = sqlite3.connect(tmp_path / "index.sqlite")  # make it exactly what schema 1 wrote
    db.executescript("ALTER TABLE episodes DROP COLUMN outcome; DROP TABLE outcome_overrides; "
                     "UPDATE info SET value='1' WHERE key='schema_version';")
    db.close()
    with DatasetIndex(tmp_path) as ix:
        rep = ix.last_report
        assert sorted(rep.changed) == ["a.mcap", "b.mcap"]  # rescanned once for the labels
        assert ix.get(ea).tags == ["keep"] and ix.get(ea).goal_override is not None
        eb = next(r.episode_id for r in ix.episodes() if r.relpath == "b.mcap")
        assert ix.outcome(eb) == "success" and ix.outcome(ea) is None
        assert ix._db.execute("SELECT value FROM info WHERE key='schema_version'").fetchone()[0] == "2"
    with DatasetIndex(tmp_path) as ix:
        assert ix.last_report.unchanged == 2
    db = sqlite3.connect(tmp_path / "index.sqlite")
    db.execute("UPDATE info SET value='9' WHERE key='schema_version'")
    db.commit()
    db.close()
    with pytest.raises(ValueError, match="newer than this code"):
        DatasetIndex(tmp_path)


def test_index_bad_paths(tmp_path):
    with pytest.raises(ValueError, match="does not exist"):
        DatasetIndex(tmp_path / "missing")
    (tmp_path / "f.txt").write_text("x")
    with pytest.raises(ValueError, match="is a file"):
        DatasetIndex(tmp_path / "f.txt")
    (tmp_path / "empty").mkdir()
    with DatasetIndex(tmp_path / "empty") as ix:
        assert ix.last_report.empty and "empty" in str(ix.last_report) and ix.episodes() == []
    (tmp_path / "empty" / "bad.mcap").write_bytes(b"not an mcap")
    with DatasetIndex(tmp_path / "empty") as ix:
        assert "bad.mcap: unreadable" in ix.last_report.problems[0]


# ---------------------------------------------------------------------------- dataset
def test_dataset_items_and_labels(tmp_path):
    _three_episodes(tmp_path)
    ds = DeltaPoseDataset(tmp_path)
    assert len(ds) == 15 and len(ds.episodes) == 3
    item = ds[0]
    assert set(item) == {"images", "delta_p", "contact", "kind", "yaw_observable"}
    assert item["images"].dtype == torch.uint8 and item["images"].shape == (2, 3, H, W)
    assert item["delta_p"].dtype == torch.float32 and item["delta_p"].shape == (4,)
    assert isinstance(item["contact"], bool) and item["kind"] in ("sweep", "wiggle")
    labels = ds.delta_p_array()
    assert labels.shape == (15, 4) and labels.dtype == np.float32
    for k, row in enumerate(ds.episodes):
        with EpisodeReader(row.path) as r:
            sel = ds.episode_of == k
            np.testing.assert_allclose(labels[sel], ominus(row.p_goal, r.T_world_tcp, row.symmetry), atol=1e-6)
            i = int(np.flatnonzero(sel)[1])
            np.testing.assert_array_equal(ds[i]["images"].numpy().transpose(0, 2, 3, 1), np.stack(r[1].images))
            assert ds[i]["contact"] == bool(r.contact[1]) and ds[i]["kind"] == row.kind
            assert ds[i]["yaw_observable"] is (row.symmetry != 0)
    round_rows = ds.episode_of == [i for i, r in enumerate(ds.episodes) if r.symmetry == 0][0]
    assert np.all(labels[round_rows, 3] == 0)  # round: no yaw label
    # filters, resize, preload
    assert len(DeltaPoseDataset(tmp_path, filter={"kind": "wiggle"})) == 4
    assert len(DeltaPoseDataset(tmp_path, filter=lambda r: r.object == "round-8")) == 5
    small = DeltaPoseDataset(tmp_path, image_size=16)
    assert small[3]["images"].shape == (2, 3, 16, 16)
    pre = DeltaPoseDataset(tmp_path, preload=True)
    assert pre.preloaded and torch.equal(pre[7]["images"], ds[7]["images"])


def test_dataset_pickles_and_works_with_workers(tmp_path):
    _three_episodes(tmp_path)
    ds = DeltaPoseDataset(tmp_path)
    ds[0]  # opens a mapping
    ds2 = pickle.loads(pickle.dumps(ds))
    assert torch.equal(ds2[0]["images"], ds[0]["images"])
    loader = torch.utils.data.DataLoader(ds, batch_size=4, num_workers=2, shuffle=False)
    batches = list(loader)
    assert sum(b["images"].shape[0] for b in batches) == 15
    assert torch.allclose(torch.cat([b["delta_p"] for b in batches]), torch.from_numpy(ds.delta_p_array()))


# ---------------------------------------------------------------------------- stats
STATS_KEYS = {"episodes", "samples", "by_kind", "delta_p_min", "delta_p_max", "integrity_ok", "problems"}


def test_stats_ok(tmp_path):
    _three_episodes(tmp_path)
    st = dataset_stats(tmp_path)
    assert STATS_KEYS <= set(st)
    assert st["integrity_ok"], st["problems"]
    assert st["episodes"] == 3 and st["samples"] == 15 and st["by_kind"] == {"sweep": 11, "wiggle": 4}
    assert len(st["delta_p_min"]) == 4 and all(a <= b for a, b in zip(st["delta_p_min"], st["delta_p_max"]))
    assert max(abs(v) for v in st["delta_p_max"][:2]) > 5  # mm, not m
    assert all(abs(d["rate_hz"] - 10.0) < 1e-6 for d in st["episode_details"])
    json.dumps(st)


def test_stats_catches_broken_files(tmp_path):
    meta = make_meta(hz=10.0)
    write_raw_episode(tmp_path / "decreasing.mcap", meta, [0.0, 0.1, 0.2, 0.15, 0.3])
    write_raw_episode(tmp_path / "mismatch.mcap", make_meta(hz=10.0), [0.0, 0.1, 0.2, 0.3], drop_image_b={2})
    write_raw_episode(tmp_path / "rate.mcap", make_meta(hz=15.0), [0.0, 0.1, 0.2, 0.3])
    write_raw_episode(tmp_path / "size.mcap", make_meta(hz=10.0, image_size=(24, 24)), [0.0, 0.1, 0.2])
    (tmp_path / "x.mcap.partial").write_bytes(b"\x89MCAP0\r\n")
    st = dataset_stats(tmp_path)
    assert not st["integrity_ok"]
    probs = "\n".join(st["problems"])
    assert "decreasing.mcap: /wrist_a/image timestamps do not strictly increase" in probs
    assert "mismatch.mcap: channel message counts differ" in probs
    assert "rate.mcap: capture rate 10.00 Hz is outside" in probs
    assert "size.mcap: sample 0 cam 0: image is 32x32, meta.image_size says 24x24" in probs
    assert "x.mcap.partial: partial file present" in probs
    ok = [d["path"] for d in st["episode_details"] if d["ok"]]
    assert ok == []


# ---------------------------------------------------------------------------- rerun
def test_rerun_export(tmp_path):
    from data.rerun_export import export_rerun

    data = tmp_path / "data"
    data.mkdir()
    _three_episodes(data)
    out = export_rerun(data, tmp_path / "out" / "ds.rrd")
    assert out.exists() and out.stat().st_size > 5000
    assert not (tmp_path / "out" / "ds.rrd.tmp").exists()
    from rerun.chunk import RrdReader
    summary = RrdReader(out).store().summary()
    for needle in ("wrist_a rows=6", "wrist_b rows=6", "world/tcp rows=6", "delta_p/dx_mm rows=6",
                   "Transform3D:translation", "EncodedImage:blob", "sim_time"):
        assert needle in summary, needle
    # its blueprint, read back with rerun's own reader: an overview of every episode's world,
    # then per episode its world (no image in a 3D view: they have no Pinhole), both wrist
    # views, the four Δp series, contact and the metadata
    from rrd_blueprint import recording_entities, view_entities

    from data.rerun_export import blueprint_views

    views = blueprint_views(out)
    paths, images, _ = recording_entities(out)
    bases = sorted({"/".join(p.strip("/").split("/")[:2]) for p in paths if p.startswith("/episodes/")})
    assert len(bases) == 3, bases
    sel = [(v, view_entities(v, paths)) for v in views]
    overview = [e for v, e in sel if v["class"] == "3D" and v["origin"].strip("/") == "episodes"]
    assert len(overview) == 1 and {f"/{b}/world/tcp" for b in bases} <= overview[0]
    for v, ents in sel:
        assert not (v["class"] == "3D" and ents & images), v
    for b in bases:
        b = "/" + b
        assert [e for v, e in sel if v["class"] == "3D" and "/" + v["origin"].strip("/") == f"{b}/world"
                and {f"{b}/world/tcp", f"{b}/world/goal", f"{b}/world/trajectory"} <= e]
        for leaf, cls in [("wrist_a", "2D"), ("wrist_b", "2D"), ("meta", "TextDocument"), ("contact", "TimeSeries")] \
                + [(f"delta_p/{c}", "TimeSeries") for c in ("dx_mm", "dy_mm", "dz_mm", "dpsi_deg")]:
            assert [1 for v, e in sel if v["class"] == cls and e == {f"{b}/{leaf}"}], (b, leaf)


def test_rerun_export_refuses_bad_every_and_leaves_nothing_on_error(tmp_path, monkeypatch):
    import data.rerun_export as rx

    data = tmp_path / "data"
    data.mkdir()
    _three_episodes(data)
    with pytest.raises(ValueError, match="every"):
        rx.export_rerun(data, tmp_path / "x.rrd", every=0)

    def boom(*a, **k):
        raise RuntimeError("disk gone")
    monkeypatch.setattr(rx, "dataset_blueprint", boom)
    with pytest.raises(RuntimeError, match="disk gone"):
        rx.export_rerun(data, tmp_path / "y.rrd")
    assert not (tmp_path / "y.rrd").exists() and not (tmp_path / "y.rrd.tmp").exists()


def test_rerun_log_trial_of_a_real_rollout(tmp_path):
    """A c2f rollout in the workcell with a noisy ground-truth predictor (8 samples per call),
    logged with log_trial from policy.evaluate's per-tick hook, then read back with rerun's
    own reader: both views, the TCP / goal transforms, predicted vs true Δp, the phase and
    the samples are there, one row per iteration."""
    from dataclasses import asdict

    from rerun.chunk import RrdReader

    from data.rerun_export import log_trial, open_recording, close_recording
    from policy.evaluate import EvalConfig, make_workcell, run_trial
    from sim.objects import resolve_object

    cfg = EvalConfig(trials=1, controller="c2f", seed=0)
    rng = np.random.default_rng(0)
    box = {}

    def predictor(a, b):  # Δp from the true goal, with diffusion-like spread
        wc = box["wc"]
        d = ominus(wc.goal_true(), wc.tcp_pose(), wc.symmetry)
        return d + rng.normal(0, [0.002, 0.002, 0.001, 0.02], size=(8, 4))

    spec = resolve_object("rectangle")
    wc = box["wc"] = make_workcell(spec, cfg, predictor)
    ticks, views = [], []

    def on_tick(t):
        ticks.append(asdict(t))
        views.append(wc.render())
    try:
        rec_trial = run_trial(wc, predictor, cfg, 0, on_tick=on_tick)
        goal, socket = wc.goal_true(), wc.socket_pose
    finally:
        wc.close()
    assert len(ticks) >= 2 and {t["phase"] for t in ticks} & {1, 2}
    rec, tmp = open_recording(tmp_path / "eval.rrd")
    base = log_trial(rec, 0, ticks, goal=goal, symmetry=spec.symmetry, object_name=spec.name, images=views,
                     socket=socket, success=rec_trial["success"], summary=rec_trial)
    out = close_recording(rec, tmp, tmp_path / "eval.rrd")
    assert base == "trials/000_rectangle" and out.exists() and not tmp.exists()
    summary = RrdReader(out).store().summary()
    n = len(ticks)
    for needle in (f"{base}/wrist_a", f"{base}/wrist_b", f"{base}/world/tcp rows={n}", f"{base}/world/goal",
                   f"{base}/delta_p/pred/dx_mm rows={n}", f"{base}/delta_p/true/dpsi_deg rows={n}",
                   f"{base}/phase rows={n}", f"{base}/world/samples", f"{base}/summary",
                   "Transform3D:translation", "Image:buffer", "Points3D:positions", "Scalars:scalars",
                   "sim_time", "iteration"):
        assert needle in summary, needle
    entities = sorted({line.split()[0] for line in summary.splitlines() if line.strip()})
    print("\n".join(entities))
    with pytest.raises(ValueError, match="missing"):
        log_trial(rec, 1, [{"t_sim": 0.0}], goal=goal)


def test_reader_accepts_compressed_chunks(tmp_path):
    """Files re-chunked by other tools (zstd) still read, images included."""
    from mcap.reader import make_reader
    from mcap.writer import CompressionType, Writer

    src, samples = write_episode(tmp_path / "src.mcap", 8)
    dst = tmp_path / "zstd.mcap"
    with open(src, "rb") as f, open(dst, "wb") as g:
        rd = make_reader(f)
        summ = rd.get_summary()
        w = Writer(g, compression=CompressionType.ZSTD, chunk_size=3000)
        w.start()
        for m in rd.iter_metadata():
            w.add_metadata(m.name, m.metadata)
        for sc in summ.schemas.values():
            w.register_schema(sc.name, sc.encoding, sc.data)
        for ch in summ.channels.values():
            w.register_channel(ch.topic, ch.message_encoding, ch.schema_id, ch.metadata)
        for _s, _c, m in rd.iter_messages(log_time_order=False):
            w.add_message(m.channel_id, m.log_time, m.data, m.publish_time, m.sequence)
        w.finish()
    with EpisodeReader(src) as a, EpisodeReader(dst) as b:
        assert len(b) == 8 and b.table.chunks.shape[0] > 1
        np.testing.assert_array_equal(a.T_world_tcp, b.T_world_tcp)
        for i in (0, 5, 7):
            assert a.jpeg(i, 1) == b.jpeg(i, 1)
    with DatasetIndex(tmp_path) as ix:  # same episode_id twice: the copy is reported, not indexed
        assert "duplicate episode_id" in " ".join(ix.last_report.problems) and len(ix) == 1
    src.unlink()
    ds = DeltaPoseDataset(tmp_path)
    assert len(ds) == 8 and ds.episodes[0].relpath == "zstd.mcap" and ds[7]["images"].shape == (2, 3, H, W)
