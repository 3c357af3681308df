"""The many-episode Dataset view (issue 16): a real `studio serve` over a dataset of 150
episodes written with the real EpisodeWriter (tags, success labels and two seeded defects),
browsed through GET /api/datasets/{name}/browse (pages, filters, the quality flags of
`studio dataset check`, thumbnails) and in headless Chromium (the grid, paging, a flag
filter, the grid's selection driving the episode scrubber, the selected episode's Δp plot,
the "Tag flagged episodes 'bad'" button and its undo); and the Run panel's "Save last run
to rerun" button writing the .rrd."""
from __future__ import annotations

import base64
import time
from pathlib import Path

import numpy as np
import pytest

from tools.studio_server import NO_SHADOWS, StudioServer, draw_3d_view, launch_chromium, until

pytest.importorskip("playwright.sync_api")
if not Path("/usr/bin/chromium").exists():
    pytest.skip("no /usr/bin/chromium", allow_module_level=True)

N_EPISODES = 150
H = W = 32
GOAL = np.array([0.55, 0.01, 0.03, 0.2])


def _img(i: int, cam: int, ep: int) -> np.ndarray:
    a = np.full((H, W, 3), (20 + 9 * ep) % 200, np.uint8)
    a[..., cam] = 200
    x = (3 * i) % (W - 8)
    a[4:12, x:x + 8] = (250, 250, 250)
    return a


def _pose(i: int) -> np.ndarray:
    return GOAL + np.array([0.02 * np.sin(0.3 * i), 0.02 * np.cos(0.3 * i), 0.07, 0.1 * np.sin(0.25 * i)])


def seed_dataset(root: Path) -> dict:
    """N_EPISODES sweep episodes; every 3rd tagged good, every 10th bad, labels alternating;
    episode 7 too short (3 samples), episode 11 with frames 5-6 repeating frame 4."""
    from data.episode import EpisodeWriter
    from data.index import DatasetIndex
    from data.sample import EpisodeMeta, Sample

    root.mkdir(parents=True)
    ids = []
    for e in range(N_EPISODES):
        meta = EpisodeMeta(object_name="usb-a", symmetry=2, kind="sweep", p_goal=GOAL,
                           T_world_socket=[0.55, 0.01, 0.045, 0.2], hz=10.0, image_size=(H, W))
        n = 3 if e == 7 else 12
        src = (lambda i: 4 if i in (5, 6) else i) if e == 11 else (lambda i: i)
        with EpisodeWriter(root / f"ep{e:03d}.mcap", meta) as w:
            for i in range(n):
                w.add(Sample(t_sim=i / 10.0, T_world_tcp=_pose(src(i)),
                             images=(_img(src(i), 0, e), _img(src(i), 1, e)), contact=False))
        ids.append(meta.episode_id)
    with DatasetIndex(root) as ix:
        ix.tag([ids[e] for e in range(0, N_EPISODES, 3)], "good")
        ix.tag([ids[e] for e in range(0, N_EPISODES, 10)], "bad")
        ix.set_outcome([ids[e] for e in range(0, N_EPISODES, 2)], "success")
        ix.set_outcome([ids[e] for e in range(1, N_EPISODES, 4)], "failure")
    return {"ids": ids, "short": ids[7], "dup": ids[11]}


@pytest.fixture(scope="module")
def seeded(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("ds_browser")
    info = seed_dataset(tmp / "studio-data" / "datasets" / "many")
    s = StudioServer(tmp, extra=NO_SHADOWS).wait()
    yield s, info
    s.stop()


@pytest.fixture(scope="module")
def api(seeded):
    with seeded[0].client() as c:
        yield c


def browse(api, **q) -> dict:
    r = api.get("/api/datasets/many/browse", params=q)
    assert r.status_code == 200, r.text
    return r.json()


def test_browse_pages_filters_flags_and_thumbnails(api, seeded):
    _, info = seeded
    first = browse(api, limit=24)
    assert first["total"] == N_EPISODES and first["matching"] == N_EPISODES and len(first["episodes"]) == 24
    second = browse(api, limit=24, offset=24)
    assert not {e["id"] for e in first["episodes"]} & {e["id"] for e in second["episodes"]}
    last = browse(api, limit=24, offset=144)
    assert len(last["episodes"]) == N_EPISODES - 144
    # the quality check runs in the background; then every episode has its flags
    done = until(lambda: (b := browse(api, limit=200))["quality"]["pending"] == 0 and b, 90)
    assert all(e["flags"] is not None for e in done["episodes"])
    assert done["tags"] == {"bad": 15, "good": 50}
    assert done["outcomes"] == {"success": 75, "failure": 38, "unlabelled": 37}
    short = browse(api, flag="too_short")
    assert [e["id"] for e in short["episodes"]] == [info["short"]]
    assert "studio dataset tag" in short["episodes"][0]["flags"][0]["commands"][0]
    dup = browse(api, flag="duplicate_frames")
    assert [e["id"] for e in dup["episodes"]] == [info["dup"]]
    assert dup["episodes"][0]["flags"][0]["frames"] == [5, 6]
    assert browse(api, flag="any")["matching"] == 2 and browse(api, flag="none")["matching"] == N_EPISODES - 2
    good = browse(api, tag="good", outcome="success", limit=200)
    assert good["matching"] == len(range(0, N_EPISODES, 6))
    assert all("good" in e["tags"] and e["outcome"] == "success" for e in good["episodes"])
    # thumbnails: the middle frame of wrist_a, as base64 JPEG and as the frame's own route
    e = browse(api, limit=1, thumbs=True)["episodes"][0]
    th = e["thumbnail"]
    jpg = base64.b64decode(th["jpeg_b64"])
    assert jpg[:2] == b"\xff\xd8" and api.get(th["url"]).content == jpg
    # bad input: a clear 400 / 422, not an empty page
    r = api.get("/api/datasets/many/browse", params={"flag": "blurry"})
    assert r.status_code == 400 and "flag must be one of" in r.json()["detail"]
    assert api.get("/api/datasets/many/browse", params={"limit": 0}).status_code == 422
    assert api.get("/api/datasets/nope/browse").status_code == 404


@pytest.fixture(scope="module")
def page(seeded):
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        b = launch_chromium(p)
        pg = b.new_page(viewport={"width": 1100, "height": 800})
        pg.set_default_timeout(60_000)
        pg.goto(seeded[0].page)
        pg.get_by_role("tab", name="Dataset", exact=True).wait_for(timeout=60_000)
        assert draw_3d_view(pg, False)      # these tests never look at the 3-D view
        yield pg
        b.close()


def _cards(page) -> list[str]:
    return page.evaluate("() => Array.from(document.querySelectorAll('.ds-card')).map(c => c.dataset.id)")


def _choose(page, box: str, option_prefix: str) -> None:
    page.get_by_role("combobox", name=box).click()
    page.get_by_role("option").filter(has_text=option_prefix).first.click()


def _choose_until(page, box: str, option_prefix: str, cond, timeout: float = 30.0):
    """_choose, then wait for cond(); choose again if it does not hold within 10 s: the
    list's labels carry the flag counts, so the page re-renders the options when the quality
    counts arrive, and a click in that moment can land on the old list (one full-suite run
    missed so; the file alone passes)."""
    t0 = time.time()
    while True:
        _choose(page, box, option_prefix)
        try:
            return until(cond, 10)
        except AssertionError:
            if time.time() - t0 > timeout:
                raise
            page.keyboard.press("Escape")


def test_grid_pages_and_flag_filter_in_the_page(page, api, seeded):
    _, info = seeded
    page.get_by_role("tab", name="Dataset", exact=True).click()
    first = until(lambda: (c := _cards(page)) and len(c) == 24 and c, 60)
    assert first == [e["id"] for e in browse(api, limit=24)["episodes"]]
    # every card shows its thumbnail and its tags / label
    # (the thumbnails arrive after the cards: wait for them rather than read them at once)
    until(lambda: page.evaluate("() => document.querySelectorAll('.ds-card img[src^=\"data:image/jpeg\"]').length")
          == 24, 30)
    assert page.locator(".ds-card").first.inner_text().count("good") == 1
    page.get_by_text(f"1–24 of {N_EPISODES}").first.wait_for()
    page.get_by_role("button", name="Next page").click()
    until(lambda: _cards(page) == [e["id"] for e in browse(api, limit=24, offset=24)["episodes"]], 30)
    page.get_by_text(f"25–48 of {N_EPISODES}").first.wait_for()
    # once checked, a flag filter shows the one flagged episode, back on page 1
    until(lambda: browse(api)["quality"]["pending"] == 0, 90)
    _choose(page, "Flag", "too_short")
    until(lambda: _cards(page) == [info["short"]], 30)
    assert "too_short" in page.locator(".ds-card").first.inner_text()
    # the page's episodes fill the episode selector: the filtered one is selected for scrubbing
    until(lambda: info["short"][:8] in page.get_by_role("combobox", name="Episode").input_value(), 30)
    _choose(page, "Flag", "flagged (any check)")
    until(lambda: sorted(_cards(page)) == sorted([info["short"], info["dup"]]), 30)
    _choose(page, "Flag", "all episodes")
    until(lambda: len(_cards(page)) == 24, 30)


def _dp_chart(page):
    """The Δx / Δy / Δz uPlot chart of the Dataset panel as the browser holds it (viser's
    window.__viserTestpoints registry): {"n": points, "dz": Δz values} or None."""
    return page.evaluate("""() => {
        const u = (window.__viserTestpoints || {}).uplots || {};
        for (const k in u) {
            const c = u[k].chart;
            if (c.series.some(s => s.label === 'Δx (mm)') && c.root.isConnected)
                return {n: c.data[0].length, dz: Array.from(c.data[3]), t: Array.from(c.data[0])};
        }
        return null;
    }""")


def test_delta_p_plot_of_the_selected_episode_and_tag_flagged_button(page, api, seeded):
    """Selecting an episode plots its Δp against time with one point per sample (the values
    of GET .../delta_p: the stored poses against the goal); the "Tag flagged episodes 'bad'"
    button tags exactly the flagged episodes and "Undo tag change" takes it back."""
    from sim.pose import ominus

    s, info = seeded
    page.get_by_role("tab", name="Dataset", exact=True).click()
    until(lambda: browse(api)["quality"]["pending"] == 0, 90)
    # the flagged episode alone: it is selected
    _choose_until(page, "Flag", "duplicate_frames", lambda: _cards(page) == [info["dup"]])
    ch = until(lambda: (c := _dp_chart(page)) and c["n"] == 12 and c, 30)
    dp = api.get(f"/api/datasets/many/episodes/{info['dup']}/delta_p").json()
    assert dp["n"] == 12 and np.allclose(ch["dz"], dp["dz_mm"], atol=1e-3)
    assert np.allclose(ch["t"], np.arange(12) / 10.0)
    # the REST values are SPEC §1's Δp of the stored poses (episode 11 repeats pose 4 at 5, 6)
    src = [4 if i in (5, 6) else i for i in range(12)]
    want = ominus(GOAL, np.array([_pose(i) for i in src]), 2)
    assert np.allclose(dp["dz_mm"], want[:, 2] * 1000, atol=1e-3)
    assert np.allclose(dp["dpsi_deg"], np.degrees(want[:, 3]), atol=1e-3)
    assert api.get(f"/api/datasets/many/episodes/{'0' * 32}/delta_p").status_code == 404
    _choose(page, "Flag", "all episodes")
    # one click tags the two flagged episodes "bad"; the 15 tagged before keep it
    page.get_by_role("button", name="Tag flagged episodes 'bad'").click()
    bad = until(lambda: (b := browse(api, tag="bad", limit=200))["matching"] == 17 and b, 30)
    assert {info["short"], info["dup"]} <= {e["id"] for e in bad["episodes"]}
    page.get_by_role("button", name="Undo tag change").click()
    until(lambda: browse(api, tag="bad")["matching"] == 15, 30)
    assert info["short"] not in {e["id"] for e in browse(api, tag="bad", limit=200)["episodes"]}
    # the same through REST
    r = api.post("/api/datasets/many/tag-flagged", json={"tag": "bad"})
    assert r.status_code == 200 and sorted(r.json()["added"]) == sorted([info["short"], info["dup"]])
    assert sorted(api.post("/api/datasets/many/tags/undo").json()["restored"]) == sorted(r.json()["flagged"])
    assert browse(api, tag="bad")["matching"] == 15
    assert api.post("/api/datasets/many/tag-flagged", json={"tag": ""}).status_code == 422


def test_run_panel_saves_the_last_insertion_to_rerun(page, api, seeded):
    from rerun.chunk import RrdReader

    s, _ = seeded
    r = api.post("/api/run/insert", json={"controller": "oracle", "seed": 1, "speed": 0.0, "max_iters": 3})
    assert r.status_code == 200, r.text
    until(lambda: api.get("/api/run").json()["status"] not in ("running", "idle"), 60)
    page.get_by_role("tab", name="Run", exact=True).click()
    page.get_by_text("Options", exact=True).click()
    btn = page.get_by_role("button", name="Save last run to rerun (.rrd)")
    until(lambda: btn.is_enabled(), 20)
    btn.click()
    path = until(lambda: next(iter((s.data_dir / "rollouts").glob("*.rrd")), None)
                 if (s.data_dir / "rollouts").is_dir() else None, 30)
    summary = RrdReader(path).store().summary()
    assert "/wrist_a" in summary and "/delta_p/pred/dx_mm" in summary and "/world/samples" in summary
    page.get_by_text(str(path)).first.wait_for(timeout=20_000)
