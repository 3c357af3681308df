"""Soak (issue 17): one `studio serve` with the page open in Chromium, three API pollers
(health, state, telemetry and teleop targets), a websocket client that stays connected and
one that reconnects every 2 s, for $STUDIO_SOAK_MINUTES minutes (default 10, the issue's
CI-size form; it fits CI's 30 minutes since the other browser tests shrink the page's 3-D
view, docs/STUDIO.md "Browser tests": before, with 10 the suite took 30 min 43 s here, and
the default was 3). `bench/bench_soak.py` runs the 30-minute one and prints the same figures.
The server must not grow, leak threads or file descriptors, answer with an error, or fall
behind real time."""
from __future__ import annotations

import json
import os
from pathlib import Path

import pytest

from bench.bench_soak import soak

if not Path("/usr/bin/chromium").exists():
    pytest.skip("no /usr/bin/chromium", allow_module_level=True)

MINUTES = float(os.environ.get("STUDIO_SOAK_MINUTES", "10"))


def test_soak_of_five_clients_and_the_page():
    r = soak(MINUTES, pollers=3, websockets=1, with_browser=True)
    print(json.dumps({k: v for k, v in r.items() if k != "samples"}))
    assert r["browser"] == "open", r["browser"]
    assert r["api_requests"] > 100 * MINUTES and r["api_errors"] == 0, r["api_error_examples"]
    assert r["ws_errors"] == 0 and r["ws_connects"][-1] >= 10 * MINUTES, r["ws_connects"]
    assert r["rss_growth_pct"] < 5.0, r["samples"]
    assert r["threads"][1] <= r["threads"][0] + 2 and r["fds"][1] <= r["fds"][0] + 2, (r["threads"], r["fds"])
    assert r["sim_ok_at_end"]
    # Near real time: on 2 cores the soak's own clients (Chromium drawing WebGL in software,
    # the pollers) saturate the machine, and the sim measured 0.84 of real time alone at load
    # 6 (and >= 0.9 once at 10 minutes); a sim that stalls or falls far behind fails this.
    assert r["sim_real_time_factor"] >= 0.75, r["sim_real_time_factor"]
