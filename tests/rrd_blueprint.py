"""Checks of the blueprint a rollout `.rrd` carries (data.rerun_export.rollout_blueprint), read
back with rerun's own reader: shared by tests/test_rerun_viewer.py, tests/test_eval_rrd.py and
tests/test_run_rrd.py."""
from __future__ import annotations

from collections.abc import Mapping

from data.rerun_export import blueprint_views

IMAGE_COLUMNS = ("Image:buffer", "EncodedImage:blob")
DP = ("dx_mm", "dy_mm", "dz_mm", "dpsi_deg")


def view_entities(view: Mapping, entities) -> set[str]:
    """The entities of ``entities`` (paths, with or without the leading "/") a view's query
    selects, by the rules of rerun's `ViewContents`: ``$origin`` substituted, ``+`` / ``-`` /
    no prefix, a path or ``path/**`` (the subtree); the most specific matching rule wins (an
    exact path over a subtree, a longer path over a shorter one; the last of equals)."""
    origin = "/" + str(view.get("origin") or "").strip("/")
    rules = []
    for q in view.get("query") or []:
        q = q.strip()
        sign = q[0] if q[:1] in "+-" and q[:1] else "+"
        expr = q[1:].strip() if q[:1] in "+-" else q
        expr = expr.replace("$origin", origin)
        rec = expr.endswith("/**") or expr == "**"
        base = "/" + expr.removesuffix("**").strip("/")
        rules.append((sign == "+", base.rstrip("/") or "/", rec))
    out = set()
    for e in entities:
        e = "/" + str(e).strip("/")
        best = None
        for inc, base, rec in rules:
            hit = e == base if not rec else (base == "/" or e == base or e.startswith(base + "/"))
            if hit:
                spec = (len(base), not rec)
                if best is None or spec >= best[0]:
                    best = (spec, inc)
        if best is not None and best[1]:
            out.add(e)
    return out


def recording_entities(rrd) -> tuple[set[str], set[str], set[str]]:
    """(every entity path, the image entities, the Pinhole entities) of the recording store."""
    from rerun.chunk import RrdReader

    paths, images, pinholes = set(), set(), set()
    for ch in RrdReader(rrd).store().stream():
        cols = ch.to_record_batch().schema.names
        paths.add(ch.entity_path)
        if any(c in cols for c in IMAGE_COLUMNS):
            images.add(ch.entity_path)
        if any(c.startswith("Pinhole:") for c in cols):
            pinholes.add(ch.entity_path)
    return paths, images, pinholes


def assert_rollout_blueprint(rrd, bases: list[str]) -> list[dict]:
    """The file holds one blueprint, for the recording's application; per trial (``bases``:
    entity paths like ``trials/000_usb-3``) a 3D view of its world/ without any image entity
    (none has a Pinhole ancestor), a time series per Δp component holding pred and true (and
    the spread where logged), the phase, both wrist views and the summary; with several
    trials also a 3D view of every trial's world. Returns the views."""
    from rerun.chunk import RrdReader

    r = RrdReader(rrd)
    recs, bps = r.recordings(), r.blueprints()
    assert len(recs) == 1 and len(bps) == 1, (recs, bps)
    assert bps[0].application_id == recs[0].application_id == "easyinsert_studio_rollouts", (recs, bps)
    views = blueprint_views(rrd)
    paths, images, pinholes = recording_entities(rrd)
    assert images, "the recording has no image entity to keep out of the 3D views"
    sel = [(v, view_entities(v, paths)) for v in views]
    for v, ents in sel:
        if v["class"] == "3D":
            unplaced = {e for e in ents & images
                        if not any(e == p or e.startswith(p + "/") for p in pinholes)}
            assert not unplaced, (f"3D view {v['name']!r} ({v['origin']}) holds 2D images without a Pinhole "
                                  f"ancestor: {sorted(unplaced)}")
    for b in bases:
        b = "/" + b.strip("/")
        assert b in {"/" + "/".join(p.strip("/").split("/")[:2]) for p in paths}, (b, sorted(paths)[:20])
        world = [ents for v, ents in sel if v["class"] == "3D" and v["origin"].strip("/") == f"{b}/world".strip("/")]
        assert len(world) == 1, (b, [v["origin"] for v in views])
        assert {f"{b}/world/tcp", f"{b}/world/goal", f"{b}/world/trajectory", f"{b}/world/samples"} <= world[0], \
            sorted(world[0])
        for comp in DP:
            want = {f"{b}/delta_p/pred/{comp}", f"{b}/delta_p/true/{comp}"}
            if f"{b}/delta_p/spread/{comp}" in paths:
                want.add(f"{b}/delta_p/spread/{comp}")
            ts = [ents & paths for v, ents in sel if v["class"] == "TimeSeries" and want <= ents]
            assert len(ts) == 1 and ts[0] == want, (b, comp, ts)
        assert [ents for v, ents in sel if v["class"] == "TimeSeries" and f"{b}/phase" in ents], b
        for leaf, cls in (("wrist_a", "2D"), ("wrist_b", "2D"), ("summary", "TextDocument")):
            hits = [ents for v, ents in sel if v["class"] == cls and ents == {f"{b}/{leaf}"}]
            assert len(hits) == 1, (b, leaf, [(v["class"], v["origin"]) for v in views])
    if len(bases) > 1:
        every = {f"/{b.strip('/')}/world/tcp" for b in bases}
        assert [v for v, ents in sel if v["class"] == "3D" and every <= ents], "no 3D view of all trials"
    return views
