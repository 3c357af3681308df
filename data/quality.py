"""Automatic quality flags for a dataset (`studio dataset check DIR [--json]`).

`check_dataset(dir)` reads every live (not soft-deleted) episode from disk (a fresh scan,
with the index's goal override) and returns a list of `Flag`, each naming the episode, the
sample indices ("frames") concerned and the CLI commands that would tag the episode "bad"
(the LeRobot export then leaves it out) or soft-delete it (undoable). Files are never
rewritten, so single frames cannot be removed: the unit of curation is the episode.

Checks (thresholds in `QualityConfig`):
    duplicate_frames        both images byte-identical to the previous sample's and the TCP
                            did not move: a repeated frame
    frozen_frames           a camera's image (nearly) unchanged while the TCP moved: a frozen
                            camera stream (the label no longer matches the picture)
    outside_region          the label (TCP relative to the goal) outside the region the
                            episode's kind samples (sim/regions.py): sweep -> SweepBox,
                            wiggle -> WiggleRegion near the socket top, rollout -> the sweep
                            box's extent down to the goal
    timestamps_out_of_order t_sim not strictly increasing, a channel's log times going back,
                            /label t_sim disagreeing with the log time, or gaps over
                            `max_gap_periods` capture periods
    contact_without_motion  contact for at least `stuck_s` while the TCP moved less than
                            `stuck_mm` / `stuck_deg`: a plug pressed still (no information)
    too_short               fewer than max(`min_samples`, `min_duration_s` * hz) samples
    mixed_symmetry          (across episodes) one object's episodes recorded with different
                            symmetry orders: their Δψ labels are folded with different periods,
                            so one set contradicts the other (e.g. an object file edited between
                            collections); the episodes of the less common order(s) are flagged
"""
from __future__ import annotations

import hashlib
import math
import shlex
from dataclasses import asdict, dataclass, field

import cv2
import numpy as np

from sim.pose import wrap_angle
from sim.regions import SweepBox, WiggleRegion

from .episode import SAMPLE_TOPICS, EpisodeReader, t_to_ns
from .index import DatasetIndex, check_dataset_dir

CHECKS = ("duplicate_frames", "frozen_frames", "outside_region", "timestamps_out_of_order",
          "contact_without_motion", "too_short", "mixed_symmetry")


@dataclass(frozen=True)
class QualityConfig:
    """Thresholds of the checks (m, rad, s unless named otherwise)."""

    moved_mm: float = 1.0            # the TCP moved between two samples when beyond this ...
    moved_deg: float = 1.0           # ... or this
    # mean |difference| (0-255 grey, full size) below which a picture counts as unchanged: a
    # frozen stream repeats its frame (0, or JPEG noise when re-encoded); real wrist views of a
    # TCP that moved 1 mm / 1 deg differ by 1.5-4 levels
    frozen_level: float = 0.25
    region_slack_mm: float = 3.0     # measured-vs-commanded tolerance on region bounds
    region_slack_deg: float = 3.0
    # The sweep's arm overshoots its box between targets (the compliant tracking at sweep
    # speed; measured up to 11 mm past a face, docs/RESULTS.md "Sweep overshoot"): real
    # sweeps are not flagged for it; a label of another goal (centimetres off) still is.
    sweep_overshoot_mm: float = 15.0
    wiggle_above_top_m: float = 0.01  # wiggle frames lie at most this above the socket top (collect.py)
    max_gap_periods: float = 3.0     # a time gap longer than this many capture periods
    stuck_s: float = 2.0             # the scripted wiggle holds a plug pressed still for up to ~1.5 s
    stuck_mm: float = 0.2
    stuck_deg: float = 0.2
    min_samples: int = 5
    min_duration_s: float = 1.0


@dataclass
class Flag:
    """One problem found. frames: sample indices in the episode ([] = the whole episode)."""

    check: str
    episode_id: str
    relpath: str
    frames: list[int]
    detail: str
    commands: list[str] = field(default_factory=list)

    def to_dict(self) -> dict:
        return asdict(self)

    def __str__(self) -> str:
        where = f" frames {ranges(self.frames)}" if self.frames else ""
        cmds = "".join(f"\n    $ {c}" for c in self.commands)
        return f"[{self.check}] {self.relpath} ({self.episode_id[:8]}){where}: {self.detail}{cmds}"


def ranges(idx: list[int]) -> str:
    """[1, 2, 3, 7, 9, 10] -> "1-3, 7, 9-10"."""
    out, i = [], 0
    idx = sorted(idx)
    while i < len(idx):
        j = i
        while j + 1 < len(idx) and idx[j + 1] == idx[j] + 1:
            j += 1
        out.append(str(idx[i]) if i == j else f"{idx[i]}-{idx[j]}")
        i = j + 1
    return ", ".join(out)


def curation_commands(dir, episode_id: str) -> list[str]:
    """The CLI commands that tag an episode "bad" or soft-delete it (undo: `studio dataset undo`)."""
    d = shlex.quote(str(dir))
    return [f"studio dataset tag {d} {episode_id} --add bad", f"studio dataset delete {d} {episode_id}"]


def _moved(T: np.ndarray, cfg: QualityConfig) -> np.ndarray:
    """(N, 4) poses -> (N,) bool: sample k moved since k-1 (k = 0: False)."""
    d = np.zeros(T.shape[0], dtype=bool)
    if T.shape[0] > 1:
        dp = np.diff(T, axis=0)
        lin = np.linalg.norm(dp[:, :3], axis=1) * 1000.0
        ang = np.degrees(np.abs(wrap_angle(dp[:, 3], 1)))
        d[1:] = (lin > cfg.moved_mm) | (ang > cfg.moved_deg)
    return d


def _region_bounds(kind: str, goal: np.ndarray, socket_top_z: float, cfg: QualityConfig):
    """(lo, hi) of (x, y, z, |yaw|) offsets from the goal allowed for an episode kind."""
    s = cfg.region_slack_mm / 1000.0
    sy = math.radians(cfg.region_slack_deg)
    box, wig = SweepBox(), WiggleRegion()
    if kind == "sweep":
        s += cfg.sweep_overshoot_mm / 1000.0
        return (-box.xy_m - s, -box.xy_m - s, box.z_lo_m - s), (box.xy_m + s, box.xy_m + s, box.z_hi_m + s), \
            box.yaw_rad + sy
    if kind == "wiggle":
        z_hi = socket_top_z - goal[2] + cfg.wiggle_above_top_m + s
        return (-wig.xy_m - s, -wig.xy_m - s, -s), (wig.xy_m + s, wig.xy_m + s, z_hi), wig.yaw_rad + sy
    # rollout: starts inside the evaluation start region, which the sweep box contains; then heads
    # down to the goal
    return (-box.xy_m - s, -box.xy_m - s, -s), (box.xy_m + s, box.xy_m + s, box.z_hi_m + s), box.yaw_rad + sy


def _check_episode(r: EpisodeReader, row, cfg: QualityConfig, dir) -> list[Flag]:
    flags: list[Flag] = []
    cmds = curation_commands(dir, row.episode_id)

    def flag(check, frames, detail):
        flags.append(Flag(check, row.episode_id, row.relpath, [int(f) for f in frames], detail, cmds))

    n = len(r)
    hz = float(r.meta.hz)
    need = max(cfg.min_samples, int(math.ceil(cfg.min_duration_s * hz)))
    if n < need:
        flag("too_short", [], f"{n} samples ({n / hz:.2f} s at {hz:g} Hz); at least {need} expected")
    if n == 0:
        return flags
    T = r.T_world_tcp
    # timestamps: one flag per episode, every finding in its detail
    t_frames: set[int] = set()
    t_why: list[str] = []
    bad_t = np.flatnonzero(np.diff(r.t_sim) <= 0) + 1
    if bad_t.size:
        t_frames.update(bad_t.tolist())
        t_why.append(f"t_sim does not increase at {bad_t.size} sample(s) (first: {r.t_sim[bad_t[0]]:.4f} s "
                     f"after {r.t_sim[bad_t[0] - 1]:.4f} s)")
    back = []
    for t in SAMPLE_TOPICS:
        lt = r.topic_log_times.get(t)
        if lt is not None and lt.size > 1 and not np.all(np.diff(lt) > 0):
            k = np.flatnonzero(np.diff(lt) <= 0) + 1
            t_frames.update(int(i) for i in k if i < n)
            back.append(t)
    if back:
        t_why.append(f"log times go back or repeat on {', '.join(back)}")
    expect = np.array([t_to_ns(t) for t in r.t_sim], dtype=np.int64)
    mism = np.flatnonzero(expect != r.table.log_time)
    if mism.size:
        t_frames.update(mism.tolist())
        t_why.append(f"/label t_sim disagrees with the log time at {mism.size} sample(s)")
    dt = np.diff(r.t_sim)
    gaps = np.flatnonzero(dt > cfg.max_gap_periods / hz) + 1
    if gaps.size:
        t_frames.update(gaps.tolist())
        t_why.append(f"{gaps.size} gap(s) longer than {cfg.max_gap_periods:g} capture periods before the "
                     f"sample (longest {dt.max():.3f} s at {hz:g} Hz)")
    if t_why:
        flag("timestamps_out_of_order", sorted(t_frames), "; ".join(t_why))
    # labels outside the region of the episode's kind
    g = np.asarray(r.p_goal, dtype=np.float64)
    d = T - g
    lo, hi, yaw_max = _region_bounds(r.meta.kind, g, float(r.meta.T_world_socket[2]), cfg)
    out = np.zeros(n, dtype=bool)
    for k in range(3):
        out |= (d[:, k] < lo[k]) | (d[:, k] > hi[k])
    if r.symmetry != 0:
        out |= np.abs(wrap_angle(d[:, 3], r.symmetry)) > yaw_max
    if out.any():
        i = int(np.flatnonzero(out)[0])
        flag("outside_region", np.flatnonzero(out),
             f"{int(out.sum())} of {n} labels outside the {r.meta.kind} region around the goal (first: sample {i}, "
             f"TCP - goal = ({d[i, 0] * 1e3:.1f}, {d[i, 1] * 1e3:.1f}, {d[i, 2] * 1e3:.1f}) mm, "
             f"{math.degrees(float(wrap_angle(d[i, 3], max(r.symmetry, 1)))):.1f} deg)")
    # duplicated / frozen frames
    moved = _moved(T, cfg)
    same = np.zeros((n, 2), dtype=bool)       # byte-identical to the previous sample
    still = np.zeros((n, 2), dtype=bool)      # (nearly) unchanged picture
    for cam in (0, 1):
        prev_hash = prev_img = None
        for i in range(n):
            jpg = r.jpeg(i, cam)
            h = hashlib.blake2b(jpg, digest_size=16).digest()
            if h == prev_hash:
                same[i, cam] = still[i, cam] = True
            else:
                img = cv2.imdecode(np.frombuffer(jpg, np.uint8), cv2.IMREAD_GRAYSCALE)
                if img is not None and prev_img is not None and img.shape == prev_img.shape:
                    still[i, cam] = float(np.abs(img.astype(np.int16) - prev_img).mean()) < cfg.frozen_level
                prev_img = None if img is None else img.astype(np.int16)
            prev_hash = h
    dup = same.all(axis=1) & ~moved
    if dup.any():
        flag("duplicate_frames", np.flatnonzero(dup), f"{int(dup.sum())} sample(s) repeat the previous one "
                                                      f"(both images byte-identical, TCP still)")
    for cam in (0, 1):
        fr = still[:, cam] & moved
        if fr.any():
            flag("frozen_frames", np.flatnonzero(fr),
                 f"{r.meta.camera_names[cam]}: picture unchanged at {int(fr.sum())} sample(s) while the TCP moved "
                 f"more than {cfg.moved_mm:g} mm / {cfg.moved_deg:g} deg")
    # contact without motion: within each contact run, maximal windows whose TCP spread stays small
    run_min = max(2, int(math.ceil(cfg.stuck_s * hz)))
    yaw = np.unwrap(T[:, 3])
    stuck: list[int] = []
    a = 0
    while a < n:
        if not r.contact[a]:
            a += 1
            continue
        lo, hi = T[a, :3].copy(), T[a, :3].copy()
        ylo = yhi = yaw[a]
        b = a
        while b + 1 < n and r.contact[b + 1]:
            lo2, hi2 = np.minimum(lo, T[b + 1, :3]), np.maximum(hi, T[b + 1, :3])
            ylo2, yhi2 = min(ylo, yaw[b + 1]), max(yhi, yaw[b + 1])
            if (hi2 - lo2).max() * 1000.0 > cfg.stuck_mm or math.degrees(yhi2 - ylo2) > cfg.stuck_deg:
                break
            lo, hi, ylo, yhi = lo2, hi2, ylo2, yhi2
            b += 1
        if b - a + 1 >= run_min:
            stuck.extend(range(a, b + 1))
        a = b + 1
    if stuck:
        flag("contact_without_motion", stuck, f"{len(stuck)} sample(s) in contact with the TCP still (within "
                                              f"{cfg.stuck_mm:g} mm / {cfg.stuck_deg:g} deg for >= {cfg.stuck_s:g} s)")
    return flags


def check_dataset(dir, cfg: QualityConfig | None = None) -> list[Flag]:
    """Quality flags of every live episode under ``dir`` (see the module docstring).

    Unreadable files are flagged too (check "unreadable", whole episode). Returns [] for a
    clean dataset; raises ValueError for a missing / non-directory path.
    """
    cfg = cfg or QualityConfig()
    root = check_dataset_dir(dir)
    flags: list[Flag] = []
    with DatasetIndex(root) as ix:
        rows = ix.episodes()
        problems = list(ix.last_report.problems) if ix.last_report else []
    for p in problems:
        rel = p.split(":", 1)[0]
        flags.append(Flag("unreadable", "", rel, [], p, [f"studio dataset stats {shlex.quote(str(dir))}"]))
    for row in rows:
        flags.extend(check_episode(row, dir, cfg))
    flags.extend(mixed_symmetry_flags(rows, dir))
    return flags


def mixed_symmetry_flags(rows, dir) -> list[Flag]:
    """One flag per episode whose symmetry order is not its object's most common one (at a
    tie, every episode of that object is flagged: which order is right is not knowable here)."""
    by_obj: dict[str, dict[int, list]] = {}
    for row in rows:
        by_obj.setdefault(row.object, {}).setdefault(int(row.symmetry), []).append(row)
    flags = []
    for obj, orders in sorted(by_obj.items()):
        if len(orders) < 2:
            continue
        counts = {k: len(v) for k, v in orders.items()}
        top = max(counts.values())
        keep = [k for k, c in counts.items() if c == top]
        said = ", ".join(f"{k} ({c} episode{'s' * (c != 1)})" for k, c in sorted(counts.items()))
        for k, eps in sorted(orders.items()):
            if len(keep) == 1 and k == keep[0]:
                continue
            for row in eps:
                flags.append(Flag("mixed_symmetry", row.episode_id, row.relpath, [],
                                  f"object {obj!r} has episodes with symmetry {said}; this one's Δψ labels are "
                                  f"folded with period {'none (round)' if k == 0 else f'{360 / k:g} deg'}",
                                  curation_commands(dir, row.episode_id)))
    return flags


def check_episode(row, dir, cfg: QualityConfig | None = None) -> list[Flag]:
    """Quality flags of one index row's episode (`data.index.EpisodeRow`, its effective goal);
    an unreadable file gives one "unreadable" flag. dir: the dataset path the commands name."""
    try:
        r = EpisodeReader(row.path, p_goal=row.p_goal)
    except (ValueError, OSError) as e:
        return [Flag("unreadable", row.episode_id, row.relpath, [], str(e), curation_commands(dir, row.episode_id))]
    with r:
        return _check_episode(r, row, cfg or QualityConfig(), dir)


def format_flags(flags: list[Flag]) -> str:
    """Human-readable report: one block per flag, then a count per check."""
    if not flags:
        return "no flags: every check passed"
    counts: dict[str, int] = {}
    for f in flags:
        counts[f.check] = counts.get(f.check, 0) + 1
    eps = len({f.episode_id for f in flags})
    return "\n".join(str(f) for f in flags) + "\n" + f"{len(flags)} flag(s) on {eps} episode(s): " + ", ".join(
        f"{k} {v}" for k, v in sorted(counts.items()))
