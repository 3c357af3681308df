"""Export a dataset directory to one Rerun recording (``.rrd``) for inspection.

Per episode, under ``episodes/<object>_<id8>/`` (world frame z up, metres):
    world/tcp          Transform3D over time (TCP pose: translation + yaw quaternion),
                       with a point and axes as children
    world/goal         static Transform3D + point (the effective, possibly overridden goal)
    world/trajectory   static line strip of the TCP path
    wrist_a, wrist_b   EncodedImage (the stored JPEGs, not re-encoded)
    delta_p/{dx_mm,dy_mm,dz_mm,dpsi_deg}, contact   Scalars time series
    meta               static TextDocument (episode metadata JSON)
Timelines: ``sim_time`` (simulated seconds, as stored) and ``sample`` (index in episode).

Uses rerun-sdk 0.41 `RecordingStream.save` + columnar `send_columns`; no viewer, no network.
"""
from __future__ import annotations

import json
import uuid
from pathlib import Path

import numpy as np
import rerun as rr

from sim.pose import ominus, to_mm_deg

from .index import DatasetIndex


def _quat_xyzw(psi: np.ndarray) -> np.ndarray:
    """(N,) yaw (rad) -> (N, 4) quaternions (x, y, z, w) about world z."""
    q = np.zeros((psi.shape[0], 4), dtype=np.float32)
    q[:, 2] = np.sin(psi / 2.0)
    q[:, 3] = np.cos(psi / 2.0)
    return q


def export_rerun(dir, out_rrd, *, filter: dict | None = None, max_episodes: int | None = None,
                 every: int = 1, images: bool = True) -> Path:
    """Write the episodes of dataset ``dir`` to ``out_rrd``. Returns the output path.

    Args:
        dir: dataset directory (indexed/refreshed on the way).
        out_rrd: output ``.rrd`` path (parent dirs created; overwritten).
        filter: `DatasetIndex.episodes` filters (object, kind, split, tag).
        max_episodes: export at most this many episodes.
        every: keep every k-th sample (images and scalars).
        images: include the wrist images (the bulk of the file).
    """
    if every < 1:
        raise ValueError(f"every must be >= 1, got {every}")
    out = Path(out_rrd)
    out.parent.mkdir(parents=True, exist_ok=True)
    with DatasetIndex(dir) as ix:
        rows = ix.episodes(**(filter or {}))
        if max_episodes is not None:
            rows = rows[:max_episodes]
        readers = [(row, ix.reader(row.episode_id)) for row in rows]
    rec = rr.RecordingStream("easyinsert_studio_dataset", recording_id=uuid.uuid4(), default_enabled=True)
    tmp = out.with_name(out.name + ".tmp")
    rec.save(tmp)
    try:
        rec.log("episodes", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        for row, r in readers:
            with r:
                n = len(r)
                base = f"episodes/{row.object}_{row.episode_id[:8]}"
                rec.log(f"{base}/meta", rr.TextDocument(json.dumps(r.meta.to_dict() | {
                    "object_toml": "(omitted)", "p_goal_effective": row.p_goal.tolist()}, indent=1),
                    media_type="text/plain"), static=True)
                rec.log(f"{base}/world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
                g = row.p_goal
                rec.log(f"{base}/world/goal", rr.Transform3D(translation=g[:3], quaternion=_quat_xyzw(g[3:4])[0]),
                        static=True)
                rec.log(f"{base}/world/goal/point", rr.Points3D([[0, 0, 0]], radii=0.004, colors=[[40, 200, 60]]),
                        static=True)
                rec.log(f"{base}/world/goal/axes", rr.TransformAxes3D(0.03), static=True)
                if n == 0:
                    continue
                sel = np.arange(0, n, every)
                t = r.t_sim[sel]
                tcp = r.T_world_tcp[sel]
                idx = [rr.TimeColumn("sim_time", duration=t), rr.TimeColumn("sample", sequence=sel)]
                rec.log(f"{base}/world/trajectory", rr.LineStrips3D([r.T_world_tcp[:, :3]], radii=0.0008),
                        static=True)
                rec.send_columns(f"{base}/world/tcp", indexes=idx,
                                 columns=rr.Transform3D.columns(translation=tcp[:, :3], quaternion=_quat_xyzw(tcp[:, 3])))
                rec.log(f"{base}/world/tcp/point", rr.Points3D([[0, 0, 0]], radii=0.003, colors=[[230, 80, 40]]),
                        static=True)
                rec.log(f"{base}/world/tcp/axes", rr.TransformAxes3D(0.02), static=True)
                d = to_mm_deg(ominus(row.p_goal, tcp, row.symmetry))
                for k, name in enumerate(("dx_mm", "dy_mm", "dz_mm", "dpsi_deg")):
                    rec.send_columns(f"{base}/delta_p/{name}", indexes=idx, columns=rr.Scalars.columns(scalars=d[:, k]))
                rec.send_columns(f"{base}/contact", indexes=idx,
                                 columns=rr.Scalars.columns(scalars=r.contact[sel].astype(np.float64)))
                if images:
                    for cam, name in enumerate(r.meta.camera_names):
                        blobs = [r.jpeg(int(i), cam) for i in sel]
                        rec.send_columns(f"{base}/{name}", indexes=idx,
                                         columns=rr.EncodedImage.columns(blob=blobs, media_type=["image/jpeg"] * len(blobs)))
        rec.flush()
    finally:
        rec.disconnect()
    tmp.replace(out)
    return out
