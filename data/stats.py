"""Dataset statistics and integrity checks.

`dataset_stats(dir)` reads every ``*.mcap`` under ``dir`` (recursively, skipping ``.trash``
and ``quarantine``) directly — not through the index cache — so it sees what is on disk.
Δp uses the goal override from the index when one is set.
"""
from __future__ import annotations

import json

import numpy as np

from sim.pose import ominus, to_mm_deg

from .episode import SAMPLE_TOPICS, EpisodeReader, t_to_ns
from .index import INDEX_NAME, DatasetIndex, check_dataset_dir, iter_episode_files

RATE_TOL = 0.10
_COMPONENTS = ("dx_mm", "dy_mm", "dz_mm", "dpsi_deg")


def _check_episode(r: EpisodeReader, rel: str, decode_every: int, problems: list[str]) -> dict:
    """Integrity of one episode; appends problems; returns its detail dict."""
    meta = r.meta
    n = len(r)
    counts = {t: r.topic_counts.get(t, 0) for t in SAMPLE_TOPICS}
    ok = True

    def bad(msg):
        nonlocal ok
        ok = False
        problems.append(f"{rel}: {msg}")

    if not r.complete:
        bad(f"file is not finished ({r.stop_reason})")
    if len(set(counts.values())) != 1:
        bad(f"channel message counts differ: {counts}")
    elif n != counts[SAMPLE_TOPICS[0]]:
        bad(f"{counts[SAMPLE_TOPICS[0]] - n} messages do not form complete samples")
    if getattr(r, "label_errors", 0):
        bad(f"{r.label_errors} /label messages are not valid JSON")
    for t in SAMPLE_TOPICS:
        lt = r.topic_log_times.get(t)
        if lt is not None and lt.size > 1 and not np.all(np.diff(lt) > 0):
            k = int(np.argmax(np.diff(lt) <= 0))
            bad(f"{t} timestamps do not strictly increase (message {k + 1}: {lt[k + 1]} after {lt[k]})")
    if n:
        expect = np.array([t_to_ns(t) for t in r.t_sim], dtype=np.int64)
        if not np.array_equal(expect, r.table.log_time):
            bad("/label t_sim disagrees with the message log times")
    rate = None
    if n >= 3:
        dt = np.diff(r.t_sim)
        med = float(np.median(dt))
        rate = 1.0 / med if med > 0 else float("inf")
        if not abs(rate - meta.hz) <= RATE_TOL * meta.hz:
            bad(f"capture rate {rate:.2f} Hz is outside ±{RATE_TOL:.0%} of meta.hz {meta.hz:g} Hz")
    checks = sorted(set(range(0, n, max(1, decode_every))) | ({n - 1} if n else set()))
    h, w = meta.image_size
    for i in checks:
        for cam in (0, 1):
            try:
                img = r.image(i, cam)
            except ValueError as e:
                bad(f"sample {i} cam {cam}: {e}")
                break
            if img.shape != (h, w, 3):
                bad(f"sample {i} cam {cam}: image is {img.shape[1]}x{img.shape[0]}, meta.image_size says {w}x{h}")
                break
        else:
            continue
        break
    return {"path": rel, "episode_id": meta.episode_id, "object": meta.object_name, "kind": meta.kind,
            "split": meta.split, "samples": n, "hz": meta.hz, "rate_hz": rate,
            "duration_s": float(r.t_sim[-1] - r.t_sim[0]) if n > 1 else 0.0,
            "contact_fraction": float(r.contact.mean()) if n else 0.0, "recovered": r.recovered, "ok": ok}


def dataset_stats(dir, *, decode_every: int = 1, bins: int = 20) -> dict:
    """Counts, Δp ranges and integrity of the dataset under ``dir``.

    Args:
        dir: dataset directory.
        decode_every: decode and size-check the images of every k-th sample (and the last).
        bins: histogram bins per Δp component.

    Returns a dict with keys
        episodes (int), samples (int), by_kind ({kind: samples}),
        delta_p_min, delta_p_max ([dx, dy, dz] mm and dpsi degrees; None if no samples),
        integrity_ok (bool), problems ([str], each naming the file),
    plus by_object ({object: samples}), contact_fraction, partials ([relpath]),
    histograms ({component: {"edges": [...], "counts": [...]}} in mm / deg) and
    episode_details ([{path, episode_id, object, kind, split, samples, hz, rate_hz,
    duration_s, contact_fraction, recovered, ok}]).

    Integrity: per episode both image channels, /tcp and /label have equal counts forming
    complete samples; log times strictly increase per channel and match /label t_sim; the
    median capture rate is within ±10 % of meta.hz; images decode to meta.image_size;
    the file is finished (has its footer); no ``.partial`` files are present.
    """
    root = check_dataset_dir(dir)
    problems: list[str] = []
    partials = [p.relative_to(root).as_posix() for p in iter_episode_files(root, "*.mcap.partial")]
    for p in partials:
        problems.append(f"{p}: partial file present (crashed or live writer; `studio dataset recover {root}` turns it into a valid episode)")
    overrides = {}
    try:
        if (root / INDEX_NAME).exists():
            with DatasetIndex(root, refresh=False) as ix:
                overrides = ix.goal_overrides()
    except Exception as e:  # a broken index must not hide the data's own problems
        problems.append(f"{INDEX_NAME}: unreadable ({e})")
    by_kind: dict[str, int] = {}
    by_object: dict[str, int] = {}
    details = []
    dps = []
    contact_n = 0
    for p in iter_episode_files(root):
        rel = p.relative_to(root).as_posix()
        try:
            r = EpisodeReader(p)
        except (ValueError, OSError) as e:
            problems.append(f"{rel}: unreadable ({e})")
            continue
        with r:
            det = _check_episode(r, rel, decode_every, problems)
            details.append(det)
            n = len(r)
            by_kind[r.meta.kind] = by_kind.get(r.meta.kind, 0) + n
            by_object[r.meta.object_name] = by_object.get(r.meta.object_name, 0) + n
            contact_n += int(r.contact.sum())
            if n:
                goal = overrides.get(r.meta.episode_id, r.p_goal_file)
                dps.append(ominus(goal, r.T_world_tcp, r.symmetry))
    samples = int(sum(d["samples"] for d in details))
    out = {
        "episodes": len(details),
        "samples": samples,
        "by_kind": by_kind,
        "delta_p_min": None,
        "delta_p_max": None,
        "integrity_ok": not problems,
        "problems": problems,
        "by_object": by_object,
        "contact_fraction": contact_n / samples if samples else 0.0,
        "partials": partials,
        "histograms": {},
        "episode_details": details,
    }
    if dps:
        d = to_mm_deg(np.concatenate(dps))
        out["delta_p_min"] = d.min(axis=0).tolist()
        out["delta_p_max"] = d.max(axis=0).tolist()
        for k, name in enumerate(_COMPONENTS):
            counts, edges = np.histogram(d[:, k], bins=bins)
            out["histograms"][name] = {"edges": edges.tolist(), "counts": counts.tolist()}
    return out


def format_stats(stats: dict) -> str:
    """A short human-readable report of `dataset_stats` output."""
    lines = [f"{stats['episodes']} episodes, {stats['samples']} samples; by kind: {json.dumps(stats['by_kind'])}"]
    if stats["delta_p_min"] is not None:
        lo, hi = stats["delta_p_min"], stats["delta_p_max"]
        lines.append("Δp range: " + ", ".join(f"{n} [{a:.1f}, {b:.1f}]" for n, a, b in zip(_COMPONENTS, lo, hi)))
    lines.append("integrity: OK" if stats["integrity_ok"] else f"integrity: {len(stats['problems'])} problem(s)")
    lines += [f"  - {p}" for p in stats["problems"]]
    return "\n".join(lines)
