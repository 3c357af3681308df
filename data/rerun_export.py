"""Rerun recordings (``.rrd``): a dataset directory for inspection (`export_rerun`), and policy
rollouts trial by trial (`log_trial`, `record_trials`; `studio eval ... --rrd OUT.rrd`).

Rollouts, per trial under ``trials/<trial:03d>_<object>/`` (world frame z up, metres):
    world/tcp            Transform3D per controller iteration (the measured TCP before the move)
                         with axes; world/tcp_next: the commanded waypoint
    world/goal           static Transform3D + axes (the true goal the labels refer to)
    world/socket         static Transform3D (ground-truth socket top), when given
    world/trajectory     line strip of the measured TCP path
    world/samples        Points3D per iteration: each diffusion sample's predicted goal,
                         p_meas ⊕ Δp_k (so their spread shows the policy's uncertainty)
    wrist_a, wrist_b     the views the policy saw (Image, or EncodedImage when JPEG bytes)
    delta_p/pred/{dx_mm,dy_mm,dz_mm,dpsi_deg}, delta_p/true/{...}   Scalars: predicted (mean of
                         the samples) vs true Δp; delta_p/spread/... the samples' std
    phase                Scalars (0 direct, 1 coarse, 2 fine, 3 insert)
    success              Scalars per iteration (1 once inserted); summary: static TextDocument
Timelines: ``sim_time`` (simulated s since the trial start) and ``iteration``.
Each rollout file carries a rerun blueprint (`rollout_blueprint`, sent by `close_recording`):
per trial the 3D view of its ``world/`` (the wrist images are not under ``world/`` and are not
in it: they have no Pinhole, so a 3D view could not place them), one time-series view per Δp
component with pred / true / spread, the phase (and success), both wrist views and the summary;
with several trials one tab per trial (at most 24, failures first: `tabbed_trials`) and an
"all trials" tab (every trial's ``world/`` in one 3D view). The entities are named
explicitly: rerun 0.47's view queries accept ``/**`` only as a suffix, not a wildcard inside
a path (``/trials/*/delta_p/...``).

Per episode, under ``episodes/<object>_<id8>/`` (world frame z up, metres):
    world/tcp          Transform3D over time (TCP pose: translation + yaw quaternion),
                       with a point and axes as children
    world/goal         static Transform3D + point (the effective, possibly overridden goal)
    world/trajectory   static line strip of the TCP path
    wrist_a, wrist_b   EncodedImage (the stored JPEGs, not re-encoded)
    delta_p/{dx_mm,dy_mm,dz_mm,dpsi_deg}, contact   Scalars time series
    meta               static TextDocument (episode metadata JSON)
Timelines: ``sim_time`` (simulated seconds, as stored) and ``sample`` (index in episode).
A dataset file carries its own blueprint (`dataset_blueprint`): an "all episodes" tab (every
episode's ``world/`` in one 3D view), then per episode, for the first ``DATASET_TABS`` of
them, its 3D world, both wrist views, Δx Δy Δz Δψ and contact over time, and its metadata
(more tabs than that make rerun's layout slow to open; every episode stays in the overview
and in the blueprint panel's streams either way).

Uses rerun-sdk `RecordingStream.save` + columnar `send_columns`; no viewer, no network.
"""
from __future__ import annotations

import json
import uuid
import weakref
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from sim.pose import ominus, oplus, to_mm_deg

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
    logged: list[dict] = []
    try:
        rec.log("episodes", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        for row, r in readers:
            with r:
                n = len(r)
                base = f"episodes/{row.object}_{row.episode_id[:8]}"
                logged.append({"base": base, "cameras": list(r.meta.camera_names) if images and n else [],
                               "label": row.outcome})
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
        if logged:
            rec.send_blueprint(dataset_blueprint(logged), make_active=True, make_default=True)
        rec.flush()
    except BaseException:
        rec.disconnect()
        tmp.unlink(missing_ok=True)     # nothing half-written at out_rrd or beside it
        raise
    rec.disconnect()
    tmp.replace(out)
    return out


DATASET_TABS = 24       # per-episode tabs in a dataset blueprint (the overview holds them all)


def _episode_views(base: str, cameras: Sequence[str], label=None) -> rrb.Container:
    """One episode's layout: 3D world and the wrist views | Δx Δy Δz Δψ, contact | metadata."""
    dp = [rrb.TimeSeriesView(origin=base, name=_DP_TITLES[c], contents=[f"{base}/delta_p/{c}"],
                             plot_legend=rrb.PlotLegend(visible=False)) for c in _DP_NAMES]
    step = rr.components.InterpolationMode.StepAfter
    contact = rrb.TimeSeriesView(origin=base, name="contact", contents=[f"{base}/contact"],
                                 plot_legend=rrb.PlotLegend(visible=False),
                                 overrides={f"{base}/contact": rr.SeriesLines.from_fields(interpolation_mode=step)})
    world = rrb.Spatial3DView(origin=f"{base}/world", contents="$origin/**", name="world: TCP path, goal")
    name = base.rsplit("/", 1)[-1] + (f" ({label})" if label else "")
    return _tab(base, world, cameras, [*dp, contact], "meta", name)


def dataset_blueprint(episodes: Sequence[Mapping]) -> rrb.Blueprint:
    """The layout a dataset recording opens with: an "all N episodes" tab (every episode's
    ``world/`` in one 3D view), then one tab per episode for the first `DATASET_TABS`.

    episodes: per episode a mapping with ``base`` (its entity path), ``cameras`` (the wrist
    image entities logged under it; empty without images) and an optional ``label`` (the success / failure outcome)."""
    overview = rrb.Spatial3DView(origin="/episodes", contents=[f"{e['base']}/world/**" for e in episodes],
                                 name=f"all {len(episodes)} episodes: world")
    tabs = [_episode_views(e["base"], e.get("cameras") or [], e.get("label")) for e in episodes[:DATASET_TABS]]
    return _blueprint(rrb.Tabs(overview, *tabs, active_tab=1 if tabs else 0, name="episodes"))


# ---------------------------------------------------------------------------- rollouts
_DP_NAMES = ("dx_mm", "dy_mm", "dz_mm", "dpsi_deg")
TICK_KEYS = ("t_sim", "phase", "p_meas", "delta_p_pred", "delta_p_true", "samples")


def _field(tick, key, default=None):
    """A tick is a mapping (e.g. `dataclasses.asdict(Tick)`) or an object with attributes."""
    if isinstance(tick, Mapping):
        return tick.get(key, default)
    return getattr(tick, key, default)


def _log_images(rec, path: str, t: np.ndarray, images: list) -> None:
    """One camera's views over the iterations: JPEG bytes as EncodedImage (not re-encoded),
    arrays as RGB Image."""
    if isinstance(images[0], (bytes, bytearray, memoryview)):
        idx = [rr.TimeColumn("sim_time", duration=t), rr.TimeColumn("iteration", sequence=np.arange(len(t)))]
        rec.send_columns(path, indexes=idx, columns=rr.EncodedImage.columns(
            blob=[bytes(b) for b in images], media_type=["image/jpeg"] * len(images)))
        return
    for k, img in enumerate(images):
        rec.set_time("sim_time", duration=float(t[k]))
        rec.set_time("iteration", sequence=k)
        rec.log(path, rr.Image(np.asarray(img, dtype=np.uint8), color_model="RGB"))


def log_trial(rec: rr.RecordingStream, trial_index: int, ticks: Sequence, *, goal, symmetry: int = 1,
              object_name: str = "", images: Sequence | None = None, socket=None, success: bool | None = None,
              summary: Mapping | None = None, prefix: str = "trials") -> str:
    """Log one rollout trial into ``rec``. Returns its entity path.

    Args:
        rec: an open recording (e.g. from `open_recording`).
        trial_index: the trial number (entity ``trials/<trial:03d>_<object>``).
        ticks: one entry per controller iteration, a mapping or an object with the fields of
            `policy.rollout.Tick`: ``t_sim`` (s since the trial start), ``phase`` (int),
            ``p_meas`` (4,) measured TCP before the move, m / rad world, ``delta_p_pred`` (4,)
            and ``delta_p_true`` (4,) m / rad TCP yaw frame, ``samples`` (K, 4) the diffusion
            samples, m / rad; optional ``p_next`` (4,) the commanded waypoint, ``success``.
        goal: (4,) the true goal TCP pose, world, m / rad.
        symmetry: the object's symmetry order (yaw of the sample points wraps with it).
        images: per tick a pair (cam 0, cam 1) of (H, W, 3) uint8 RGB arrays or JPEG bytes.
        socket: (4,) ground-truth socket pose (x, y, z_top, yaw), optional.
        success / summary: the trial's outcome and its record (logged as a static document).
    """
    n = len(ticks)
    if n == 0:
        raise ValueError(f"trial {trial_index}: no ticks to log")
    missing = [k for k in TICK_KEYS if _field(ticks[0], k) is None]
    if missing:
        raise ValueError(f"trial {trial_index}: ticks need {list(TICK_KEYS)}; missing {missing}")
    if images is not None and len(images) != n:
        raise ValueError(f"trial {trial_index}: {len(images)} image pairs for {n} ticks")
    base = f"{prefix}/{int(trial_index):03d}" + (f"_{object_name}" if object_name else "")
    t = np.array([float(_field(k, "t_sim")) for k in ticks])
    it = np.arange(n)
    p = np.array([_field(k, "p_meas") for k in ticks], dtype=np.float64).reshape(n, 4)
    pred = np.array([_field(k, "delta_p_pred") for k in ticks], dtype=np.float64).reshape(n, 4)
    true = np.array([_field(k, "delta_p_true") for k in ticks], dtype=np.float64).reshape(n, 4)
    phase = np.array([int(_field(k, "phase")) for k in ticks], dtype=np.float64)
    idx = [rr.TimeColumn("sim_time", duration=t), rr.TimeColumn("iteration", sequence=it)]
    g = np.asarray(goal, dtype=np.float64).reshape(4)
    rec.log(f"{base}/world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
    rec.log(f"{base}/world/goal", rr.Transform3D(translation=g[:3], quaternion=_quat_xyzw(g[3:4])[0]), static=True)
    rec.log(f"{base}/world/goal/axes", rr.TransformAxes3D(0.03), static=True)
    if socket is not None:
        s_ = np.asarray(socket, dtype=np.float64).reshape(4)
        rec.log(f"{base}/world/socket", rr.Transform3D(translation=s_[:3], quaternion=_quat_xyzw(s_[3:4])[0]),
                static=True)
        rec.log(f"{base}/world/socket/axes", rr.TransformAxes3D(0.02), static=True)
    rec.log(f"{base}/world/trajectory", rr.LineStrips3D([p[:, :3]], radii=0.0008), static=True)
    rec.send_columns(f"{base}/world/tcp", indexes=idx,
                     columns=rr.Transform3D.columns(translation=p[:, :3], quaternion=_quat_xyzw(p[:, 3])))
    rec.log(f"{base}/world/tcp/axes", rr.TransformAxes3D(0.02), static=True)
    nxt = [_field(k, "p_next") for k in ticks]
    if all(v is not None for v in nxt):
        pn = np.asarray(nxt, dtype=np.float64).reshape(n, 4)
        rec.send_columns(f"{base}/world/tcp_next", indexes=idx, columns=rr.Points3D.columns(positions=pn[:, :3]))
    for k, tick in enumerate(ticks):  # a varying number of points per iteration: one row each
        smp = np.asarray(_field(tick, "samples"), dtype=np.float64).reshape(-1, 4)
        rec.set_time("sim_time", duration=float(t[k]))
        rec.set_time("iteration", sequence=k)
        rec.log(f"{base}/world/samples", rr.Points3D(oplus(p[k], smp)[:, :3], radii=0.0006,
                                                     colors=[[80, 140, 255]]))
    for name, arr in (("pred", pred), ("true", true)):
        d = to_mm_deg(arr)
        for c, comp in enumerate(_DP_NAMES):
            rec.send_columns(f"{base}/delta_p/{name}/{comp}", indexes=idx, columns=rr.Scalars.columns(scalars=d[:, c]))
    spread = [_field(k, "spread") for k in ticks]
    if all(v is not None for v in spread):
        d = to_mm_deg(np.asarray(spread, dtype=np.float64).reshape(n, 4))
        for c, comp in enumerate(_DP_NAMES):
            rec.send_columns(f"{base}/delta_p/spread/{comp}", indexes=idx,
                             columns=rr.Scalars.columns(scalars=np.abs(d[:, c])))
    rec.send_columns(f"{base}/phase", indexes=idx, columns=rr.Scalars.columns(scalars=phase))
    succ = [_field(k, "success") for k in ticks]
    if all(v is not None for v in succ):
        rec.send_columns(f"{base}/success", indexes=idx,
                         columns=rr.Scalars.columns(scalars=np.asarray(succ, dtype=np.float64)))
    if images is not None:
        for cam, name in enumerate(("wrist_a", "wrist_b")):
            _log_images(rec, f"{base}/{name}", t, [pair[cam] for pair in images])
    doc = {"trial": int(trial_index), "object": object_name, "success": success, "iterations": n,
           "symmetry": int(symmetry), "goal": g.tolist(), **({"summary": dict(summary)} if summary else {})}
    rec.log(f"{base}/summary", rr.TextDocument(json.dumps(doc, indent=1, default=str), media_type="text/plain"),
            static=True)
    _TRIALS.setdefault(rec, []).append({"base": base, "success": success, "images": images is not None,
                                        "start": p[0, :3].tolist(), "goal": g[:3].tolist()})
    return base


# the trials `log_trial` logged into each open recording, for the blueprint `close_recording` sends
_TRIALS: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()
_DP_TITLES = {"dx_mm": "Δx mm", "dy_mm": "Δy mm", "dz_mm": "Δz mm", "dpsi_deg": "Δψ deg"}
_SERIES_STYLE = {"pred": ([230, 80, 40], 2.0), "true": ([40, 170, 60], 2.0), "spread": ([120, 120, 200], 1.0)}


def _eye(start, goal) -> rrb.EyeControls3D | None:
    """An orbit camera on the middle of the approach (start TCP to goal), from the +x -y side
    and above, far enough back to hold the whole path: rerun's own framing of the scene
    bounds puts the goal at the bottom edge of the view."""
    if start is None or goal is None:
        return None
    s_, g_ = np.asarray(start, dtype=np.float64), np.asarray(goal, dtype=np.float64)
    target = 0.5 * (s_ + g_)
    d = max(0.05, 1.1 * float(np.linalg.norm(s_ - g_)))
    direction = np.array([0.75, -0.9, 0.55])
    return rrb.EyeControls3D(kind=rrb.Eye3DKind.Orbital, position=(target + d * direction / np.linalg.norm(direction)),
                             look_target=target, eye_up=[0.0, 0.0, 1.0])


def _trial_views(base: str, *, success=None, images: bool = True, start=None, goal=None) -> rrb.Container:
    """The layout of one trial: 3D world and the wrist views | Δx Δy Δz Δψ and phase | summary.
    Colours: pred red, true green, spread (the samples' σ) thin blue; the legend is on Δx only."""
    dp = []
    for c, comp in enumerate(_DP_NAMES):
        paths = {k: f"{base}/delta_p/{k}/{comp}" for k in ("pred", "true", "spread")}
        dp.append(rrb.TimeSeriesView(
            origin=base, name=f"{_DP_TITLES[comp]}: pred / true / spread σ", contents=list(paths.values()),
            plot_legend=rrb.PlotLegend(corner="RightBottom", visible=c == 0),
            overrides={p: rr.SeriesLines.from_fields(names="spread σ" if k == "spread" else k,
                                                     colors=_SERIES_STYLE[k][0], widths=_SERIES_STYLE[k][1])
                       for k, p in paths.items()}))
    step = rr.components.InterpolationMode.StepAfter
    phase = rrb.TimeSeriesView(
        origin=base, name="phase (0 direct 1 coarse 2 fine 3 insert), success",
        contents=[f"{base}/phase", f"{base}/success"], plot_legend=rrb.PlotLegend(corner="LeftTop"),
        overrides={f"{base}/phase": rr.SeriesLines.from_fields(names="phase", colors=[90, 90, 90], widths=2.0,
                                                               interpolation_mode=step),
                   f"{base}/success": rr.SeriesLines.from_fields(names="success", colors=[40, 170, 60],
                                                                 interpolation_mode=step)})
    world = rrb.Spatial3DView(origin=f"{base}/world", contents="$origin/**",
                              name="world: TCP path, goal, socket, samples", eye_controls=_eye(start, goal))
    name = base.rsplit("/", 1)[-1] + ("" if success is None else (" ✓" if success else " ✗"))
    return _tab(base, world, ("wrist_a", "wrist_b") if images else (), [*dp, phase], "summary", name)


def _tab(base: str, world: rrb.Spatial3DView, cameras: Sequence[str], series: Sequence, text: str,
         name: str) -> rrb.Container:
    """The layout of one trial or episode: the 3D world over the wrist views (`cameras`, none
    when no images were logged) | the time series | the text document ``base/text``."""
    left = [world]
    if cameras:
        left.append(rrb.Horizontal(*(rrb.Spatial2DView(origin=f"{base}/{cam}", contents="$origin", name=cam)
                                     for cam in cameras)))
    return rrb.Horizontal(rrb.Vertical(*left, row_shares=[3, 2][:len(left)]), rrb.Vertical(*series),
                          rrb.TextDocumentView(origin=f"{base}/{text}", contents="$origin", name=text),
                          column_shares=[5, 5, 2], name=name)


def _blueprint(root: rrb.Container) -> rrb.Blueprint:
    """A recording's blueprint: `root`, the side panels collapsed, the sim_time timeline."""
    return rrb.Blueprint(root, rrb.BlueprintPanel(state="collapsed"), rrb.SelectionPanel(state="collapsed"),
                         rrb.TimePanel(timeline="sim_time"), auto_layout=False, auto_views=False)


def rollout_blueprint(trials: Sequence[Mapping]) -> rrb.Blueprint:
    """The layout a rollout recording opens with: for one trial its views (`_trial_views`); for
    several, one tab per trial (`tabbed_trials`: at most `ROLLOUT_TABS`, failures first; the
    first active) after an "all trials" tab whose 3D view shows every trial's ``world/`` (the
    TCP paths, goals, sockets in the one world frame).

    trials: per trial a mapping with ``base`` (its entity path, as `log_trial` returns it),
    optional ``success``, ``images`` (whether wrist views were logged), ``start`` and ``goal``
    (TCP start and goal positions, m, world: where the 3D view's camera looks)."""
    def views(t):
        return _trial_views(t["base"], success=t.get("success"), images=t.get("images", True), start=t.get("start"),
                            goal=t.get("goal"))

    if len(trials) == 1:
        return _blueprint(views(trials[0]))
    overview = rrb.Spatial3DView(origin="/trials", contents=[f"{t['base']}/world/**" for t in trials],
                                 name=f"all {len(trials)} trials: world")
    tabs = [views(t) for t in tabbed_trials(trials)]
    return _blueprint(rrb.Tabs(overview, *tabs, active_tab=1, name="trials"))


ROLLOUT_TABS = 24       # per-trial tabs in a rollout blueprint (the overview holds them all)


def tabbed_trials(trials: Sequence[Mapping], limit: int | None = None) -> list[Mapping]:
    """The trials that get a tab of their own: every trial when there are at most `limit`,
    else the failed ones first, then the rest, each in trial order, `limit` in all. A 150-trial
    evaluation would otherwise open with 150 tabs of 9 views each; the failures are what a
    user opens it for, and every trial stays in the overview and the entity tree. `limit`
    defaults to `ROLLOUT_TABS`, read when called."""
    limit = ROLLOUT_TABS if limit is None else limit
    if len(trials) <= limit:
        return list(trials)
    failed = [t for t in trials if t.get("success") is False]
    rest = [t for t in trials if t.get("success") is not False]
    return (failed + rest)[:limit]


def blueprint_views(rrd) -> list[dict]:
    """The views of the (last) blueprint in ``rrd``, read back with rerun's own reader
    (`rerun.chunk.RrdReader(...).blueprints()`): per view ``class`` (rerun's class identifier:
    "3D", "2D", "TimeSeries", "TextDocument"), ``name``, ``origin`` and ``query`` (its
    view-contents expressions), sorted by origin, class, name. Empty without a blueprint."""
    from rerun.chunk import RrdReader

    r = RrdReader(rrd)
    bps = r.blueprints()
    if not bps:
        return []
    views: dict[str, dict] = {}
    for ch in r.stream(store=bps[-1]):
        path = ch.entity_path
        parts = path.strip("/").split("/")
        if parts[0] != "view" or len(parts) not in (2, 3) or (len(parts) == 3 and parts[2] != "ViewContents"):
            continue
        rb = ch.to_record_batch()
        v = views.setdefault(parts[1], {"id": parts[1], "class": None, "name": None, "origin": None, "query": []})
        cols = {c: rb.column(c).to_pylist()[-1] for c in rb.schema.names if ":" in c}
        for col, key in (("ViewBlueprint:class_identifier", "class"), ("ViewBlueprint:display_name", "name"),
                         ("ViewBlueprint:space_origin", "origin"), ("ViewContents:query", "query")):
            if cols.get(col) is not None:
                val = cols[col]
                v[key] = list(val) if key == "query" else val[0]
    return sorted(views.values(), key=lambda v: (str(v["origin"]), str(v["class"]), str(v["name"])))


def open_recording(out_rrd, application_id: str = "easyinsert_studio_rollouts") -> tuple[rr.RecordingStream, Path]:
    """A recording saving to ``out_rrd + ".tmp"``; `close_recording` renames it into place."""
    out = Path(out_rrd)
    out.parent.mkdir(parents=True, exist_ok=True)
    rec = rr.RecordingStream(application_id, recording_id=uuid.uuid4(), default_enabled=True)
    tmp = out.with_name(out.name + ".tmp")
    rec.save(tmp)
    rec.log("trials", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
    return rec, tmp


def close_recording(rec: rr.RecordingStream, tmp: Path, out_rrd) -> Path:
    """Send the layout of the trials logged (`rollout_blueprint`, as the default and active
    blueprint of the recording's application), flush, disconnect and move the finished
    recording to ``out_rrd`` (atomic rename)."""
    trials = _TRIALS.pop(rec, [])
    if trials:
        rec.send_blueprint(rollout_blueprint(trials), make_active=True, make_default=True)
    rec.flush()
    rec.disconnect()
    out = Path(out_rrd)
    Path(tmp).replace(out)
    return out


def record_trials(out_rrd, trials: Sequence[Mapping]) -> Path:
    """Write several trials to one ``.rrd``: each a mapping with ``trial`` and the keyword
    arguments of `log_trial` (``ticks``, ``goal``, optional ``object_name``, ``images``,
    ``symmetry``, ``socket``, ``success``, ``summary``). Nothing is left at ``out_rrd`` on error."""
    rec, tmp = open_recording(out_rrd)
    try:
        for tr in trials:
            kw = {k: v for k, v in tr.items() if k != "trial"}
            log_trial(rec, tr["trial"], **kw)
    except BaseException:
        rec.disconnect()
        Path(tmp).unlink(missing_ok=True)
        raise
    return close_recording(rec, tmp, out_rrd)
