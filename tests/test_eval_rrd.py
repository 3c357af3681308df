"""`studio eval --rrd`: every trial recorded into one rerun file, read back with rerun's own
reader, with the blueprint it opens with (a tab per trial, no 2D image in a 3D view);
refused with workers (the recording is made in the evaluating process)."""
from __future__ import annotations

import json
import subprocess
import sys

from rrd_blueprint import assert_rollout_blueprint


def test_eval_rrd_records_each_trial_with_views_transforms_and_delta_p(tiny_ckpt, tmp_path):
    from rerun.chunk import RrdReader

    out = tmp_path / "eval.rrd"
    js = tmp_path / "eval.json"
    p = subprocess.run([sys.executable, "-m", "studio.cli", "eval", "--checkpoint", str(tiny_ckpt), "--objects",
                        "usb-3", "--trials", "2", "--seed", "3", "--json", str(js), "--rrd", str(out)],
                       capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr[-2000:]
    trials = json.loads(js.read_text())["trials"]
    summary = RrdReader(out).store().summary()
    for k, t in enumerate(trials):
        base = f"trials/{k:03d}_usb-3"
        n = t["steps"]
        for needle in (f"{base}/wrist_a", f"{base}/wrist_b", f"{base}/world/tcp rows={n}", f"{base}/world/goal",
                       f"{base}/delta_p/pred/dx_mm rows={n}", f"{base}/delta_p/true/dx_mm rows={n}"):
            assert needle in summary, needle
    assert_rollout_blueprint(out, [f"trials/{k:03d}_usb-3" for k in range(len(trials))])
    assert not list(tmp_path.glob("*.tmp"))


def test_eval_rrd_with_workers_is_refused_before_anything_runs(tiny_ckpt, tmp_path):
    out = tmp_path / "eval.rrd"
    p = subprocess.run([sys.executable, "-m", "studio.cli", "eval", "--checkpoint", str(tiny_ckpt), "--objects",
                        "usb-3", "--trials", "1", "--workers", "2", "--rrd", str(out)],
                       capture_output=True, text=True, timeout=120)
    assert p.returncode == 2 and "--rrd" in p.stderr and not out.exists()
