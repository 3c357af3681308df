"""Curation shared by a dataset's three front ends: `studio dataset browse` / `check
--tag-flagged` (CLI), the studio's Dataset panel and its REST routes
(``GET /api/datasets/{name}/browse``, ``POST .../tag-flagged``). One filter, one set of filter
counts, one Δp-over-time summary and one bulk action, so the three always agree.

- `EpisodeFilter`: tag, quality flag (a check name of `data.quality.CHECKS`, "unreadable",
  "any" = some flag, "none" = checked and clean), success label (success | failure |
  unlabelled) and kind (sweep | wiggle | rollout). Rows are `data.index.EpisodeRow`; the
  flags of an episode are given as the set of its check names, or None while not checked
  (the studio checks in the background), which never matches a flag filter.
- `facet_counts`: per tag, flag and label, how many episodes (for the filter choices).
- `delta_p_series` / `delta_p_summary`: Δp = p_goal ⊖ T_world_tcp of every sample (SPEC §1:
  m / rad in the TCP yaw frame, shown as mm / deg) against time, from the index's cached
  sample table and the episode's effective goal (no file access), and its start → end
  summary: |Δxy| mm, Δz mm, Δψ deg.
- `tag_flagged`: tag every episode some flag names (default "bad", which the LeRobot export
  leaves out), as one undoable tag batch (`DatasetIndex.undo_tags`).
"""
from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass

import numpy as np

from sim.pose import ominus, to_mm_deg

from .episode import OUTCOMES
from .index import UNLABELLED, DatasetIndex, EpisodeRow
from .quality import CHECKS
from .sample import KINDS

#: flag filter values beyond the check names
FLAG_FILTERS = ("any", "none")
FLAG_CHOICES = (*CHECKS, "unreadable", *FLAG_FILTERS)
LABEL_CHOICES = (*OUTCOMES, UNLABELLED)
#: the tag `tag_flagged` applies unless told otherwise (the LeRobot export leaves it out)
BAD_TAG = "bad"
MAX_TAG_LEN = 64


def _choice(v, what: str, allowed: tuple[str, ...] | None) -> str | None:
    if v is None or v == "":
        return None
    if not isinstance(v, str) or len(v) > MAX_TAG_LEN:
        raise ValueError(f"{what} must be a string of at most {MAX_TAG_LEN} characters, got {v!r}")
    v = v.strip()
    if allowed is not None and v not in allowed:
        raise ValueError(f"{what} must be one of {', '.join(allowed)}; got {v!r}")
    return v


@dataclass(frozen=True)
class EpisodeFilter:
    """Which episodes a many-episode view shows; None = any. Built with `EpisodeFilter.of`,
    which validates (ValueError naming the bad field)."""

    tag: str | None = None
    flag: str | None = None
    outcome: str | None = None
    kind: str | None = None

    @classmethod
    def of(cls, tag=None, flag=None, outcome=None, kind=None) -> "EpisodeFilter":
        return cls(tag=_choice(tag, "tag", None), flag=_choice(flag, "flag", FLAG_CHOICES),
                   outcome=_choice(outcome, "outcome", LABEL_CHOICES), kind=_choice(kind, "kind", KINDS))

    @property
    def needs_flags(self) -> bool:
        """Whether matching needs the quality check's verdict."""
        return self.flag is not None

    def keep_row(self, row: EpisodeRow) -> bool:
        """The index part of the filter: tag, label, kind."""
        if self.tag is not None and self.tag not in row.tags:
            return False
        if self.outcome is not None and (row.outcome or UNLABELLED) != self.outcome:
            return False
        return self.kind is None or row.kind == self.kind

    def keep_checks(self, checks: set[str] | None) -> bool:
        """The flag part: checks = the episode's flagged check names, None = not checked yet."""
        if self.flag is None:
            return True
        if checks is None:
            return False
        if self.flag == "none":
            return not checks
        return bool(checks) if self.flag == "any" else self.flag in checks

    def matches(self, row: EpisodeRow, checks: set[str] | None) -> bool:
        return self.keep_row(row) and self.keep_checks(checks)


def filter_rows(rows: Iterable[EpisodeRow], flt: EpisodeFilter,
                checks_of: Mapping[str, set[str] | None]) -> list[EpisodeRow]:
    """The rows that match, in their order. checks_of: episode id -> its flagged check names
    (missing or None: not checked yet)."""
    return [r for r in rows if flt.matches(r, checks_of.get(r.episode_id))]


def facet_counts(rows: Iterable[EpisodeRow], checks_of: Mapping[str, set[str] | None]) -> dict:
    """Counts over the rows for the filter choices: {"tags": {tag: n}, "flags": {check: n},
    "outcomes": {label: n}, "checked": n, "flagged": n} (flags only of checked episodes)."""
    tags: dict[str, int] = {}
    flags: dict[str, int] = {}
    outcomes: dict[str, int] = {}
    checked = flagged = 0
    for r in rows:
        for t in r.tags:
            tags[t] = tags.get(t, 0) + 1
        o = r.outcome or UNLABELLED
        outcomes[o] = outcomes.get(o, 0) + 1
        checks = checks_of.get(r.episode_id)
        if checks is None:
            continue
        checked += 1
        flagged += bool(checks)
        for c in checks:
            flags[c] = flags.get(c, 0) + 1
    return {"tags": dict(sorted(tags.items())), "flags": dict(sorted(flags.items())), "outcomes": outcomes,
            "checked": checked, "flagged": flagged}


def episode_dict(r: EpisodeRow) -> dict:
    """An index row as the JSON the front ends share (ids, file, kind, samples, tags, label,
    effective goal (4,) m / rad world)."""
    return {"id": r.episode_id, "file": r.relpath, "object": r.object, "kind": r.kind, "split": r.split,
            "samples": r.samples, "duration_s": round(r.duration, 3), "hz": r.hz, "tags": r.tags,
            "deleted": r.deleted, "created": r.created, "relabelled": r.goal_override is not None,
            "outcome": r.outcome, "p_goal": [float(x) for x in r.p_goal]}


def flag_dicts(flags) -> list[dict]:
    """One episode's flags (`data.quality.Flag`s or their dicts) as the front ends show them:
    {"check", "frames", "n_frames", "detail", "commands"}."""
    out = []
    for f in flags:
        d = f if isinstance(f, dict) else f.to_dict()
        out.append({"check": d["check"], "frames": d["frames"], "n_frames": len(d["frames"]), "detail": d["detail"],
                    "commands": d["commands"]})
    return out


def browse_row(ix: DatasetIndex, row: EpisodeRow, flags) -> dict:
    """One row of the many-episode view (CLI and REST alike): `episode_dict` plus "flags"
    (`flag_dicts`, None = not checked) and "delta_p" (`delta_p_summary`)."""
    e = episode_dict(row)
    e["flags"] = None if flags is None else flag_dicts(flags)
    e["delta_p"] = delta_p_summary(delta_p_series(ix, row))
    return e


def checks_by_episode(flags) -> dict[str, set[str]]:
    """{episode id: check names} of `data.quality.Flag`s (or their dicts); flags of files
    the index could not read (no episode id) are left out."""
    out: dict[str, set[str]] = {}
    for f in flags:
        eid, check = (f["episode_id"], f["check"]) if isinstance(f, dict) else (f.episode_id, f.check)
        if eid:
            out.setdefault(eid, set()).add(check)
    return out


# ------------------------------------------------------------------------ Δp over time
def delta_p_series(ix: DatasetIndex, row: EpisodeRow) -> dict:
    """Δp of every sample of an episode against time, from the index's cached table and the
    row's effective goal. Returns {"t_s": (N,) s since the first sample, "dx_mm", "dy_mm",
    "dz_mm": (N,) mm, "dpsi_deg": (N,) deg} as float64 arrays (TCP yaw frame)."""
    tab = ix.table(row.episode_id)
    d = to_mm_deg(ominus(np.asarray(row.p_goal, float), tab.T_world_tcp, row.symmetry)).reshape(-1, 4)
    t = np.asarray(tab.t_sim, float)
    return {"t_s": t - t[0] if t.size else t, "dx_mm": d[:, 0], "dy_mm": d[:, 1], "dz_mm": d[:, 2],
            "dpsi_deg": d[:, 3]}


def delta_p_summary(series: Mapping[str, np.ndarray]) -> dict | None:
    """Start → end of a `delta_p_series`: {"dxy_mm": [start, end], "dz_mm": [...], "dpsi_deg":
    [...], "max_dxy_mm": largest |Δxy|}, rounded to 0.1; None for an empty episode."""
    if len(series["t_s"]) == 0:
        return None
    dxy = np.hypot(series["dx_mm"], series["dy_mm"])

    def ends(a) -> list[float]:
        return [round(float(a[0]), 1), round(float(a[-1]), 1)]

    return {"dxy_mm": ends(dxy), "dz_mm": ends(series["dz_mm"]), "dpsi_deg": ends(series["dpsi_deg"]),
            "max_dxy_mm": round(float(dxy.max()), 1)}


def format_delta_p_summary(s: Mapping | None) -> str:
    """"|Δxy| 28.1→0.9 mm  Δz -70.2→-3.0 mm  Δψ 11.5→0.2°" ("-" for an empty episode)."""
    if not s:
        return "-"
    return (f"|Δxy| {s['dxy_mm'][0]:.1f}→{s['dxy_mm'][1]:.1f} mm  Δz {s['dz_mm'][0]:.1f}→{s['dz_mm'][1]:.1f} mm  "
            f"Δψ {s['dpsi_deg'][0]:.1f}→{s['dpsi_deg'][1]:.1f}°")


# ------------------------------------------------------------------------ bulk action
def check_tag(tag) -> str:
    """A tag to apply: a non-empty string of at most MAX_TAG_LEN characters."""
    if not isinstance(tag, str) or not tag.strip() or len(tag) > MAX_TAG_LEN:
        raise ValueError(f"tag must be a non-empty string of at most {MAX_TAG_LEN} characters, got {tag!r}")
    return tag.strip()


def tag_flagged(ix: DatasetIndex, flags, tag: str = BAD_TAG) -> dict:
    """Tag every live episode some flag names (flags: `data.quality.Flag`s or their dicts)
    as one undoable batch. Returns {"tag", "flagged": ids, "added": ids that did not carry
    the tag before, "batch": the undo batch (None when no episode was flagged)}."""
    tag = check_tag(tag)
    live = {r.episode_id: r for r in ix.episodes()}
    ids = [e for e in checks_by_episode(flags) if e in live]
    added = [e for e in ids if tag not in live[e].tags]
    batch = ix.edit_tags(ids, add=[tag], note=f"tag flagged episodes {tag!r}") if ids else None
    return {"tag": tag, "flagged": ids, "added": added, "batch": batch}
