"""Record an evaluation's trials into one rerun `.rrd` (`studio eval --rrd OUT.rrd`): per
trial both wrist views as the policy saw them, the TCP / goal / socket transforms,
predicted vs true Δp, the phase and the diffusion samples (data.rerun_export.log_trial).

`TrialRecorder.wrap(predictor)` returns a predictor that remembers the views it was
called with, so the recording shows the images each prediction was made from (not a
render after the move). Runs in the evaluating process (in-process evaluation only).
"""
from __future__ import annotations

from dataclasses import asdict
from pathlib import Path

import numpy as np


class CapturingPredictor:
    """A predictor that keeps the last (img_a, img_b) it was called with ((H, W, 3) uint8
    copies), so a recording shows the images each prediction was made from."""

    def __init__(self, inner):
        self.inner = inner
        self.last: tuple[np.ndarray, np.ndarray] | None = None

    def __call__(self, img_a, img_b):
        self.last = (img_a.copy(), img_b.copy())
        return self.inner(img_a, img_b)

    def __getattr__(self, name):          # camera, reseed, ... of the wrapped predictor
        return getattr(self.inner, name)


_Capturing = CapturingPredictor     # the old private name


def save_rollout_rrd(out_rrd: str | Path, ticks: list, views: list | None, *, goal, symmetry: int, object_name: str,
                     socket=None, success: bool, summary: dict | None = None, trial: int = 0) -> str:
    """One rollout (e.g. the studio's last insertion) into its own ``.rrd``, logged exactly as
    `studio eval --rrd` logs a trial (data.rerun_export.log_trial). Written to a temporary
    file and renamed into place: nothing is left at ``out_rrd`` on error.

    Args:
        ticks: per controller iteration a mapping with the fields of `policy.rollout.Tick`
            (``dataclasses.asdict``): Δp m / rad in the TCP yaw frame, poses m / rad world.
        views: per tick the (img_a, img_b) pair, (H, W, 3) uint8 RGB, or None (no images).
        goal: (4,) true goal TCP pose; socket: (4,) socket pose (x, y, z_top, yaw), world.
    Returns the trial's entity path (``trials/<trial:03d>_<object>``).
    """
    from data.rerun_export import record_trials

    if not ticks:
        raise ValueError("a rollout with no controller iteration has nothing to record")
    tr = {"trial": trial, "ticks": ticks, "goal": np.asarray(goal, dtype=np.float64), "symmetry": int(symmetry),
          "object_name": object_name, "images": views, "success": bool(success), "summary": summary,
          "socket": None if socket is None else np.asarray(socket, dtype=np.float64)}
    record_trials(out_rrd, [tr])
    return f"trials/{trial:03d}_{object_name}" if object_name else f"trials/{trial:03d}"


class TrialRecorder:
    """Collects ticks and views per trial and logs each finished trial to the recording.

    Use: ``rec = TrialRecorder(path)``; evaluate with ``rec.wrap(predictor)``,
    ``workcell=rec.workcell(cfg, predictor)``, ``on_tick=rec.on_tick`` and
    ``on_trial=rec.on_trial``; then ``rec.close()`` (or ``rec.abort()`` on error: nothing
    is left at the path)."""

    def __init__(self, out_rrd: str | Path):
        from data.rerun_export import open_recording

        self.out = Path(out_rrd)
        self.rec, self._tmp = open_recording(self.out)
        self._pred: CapturingPredictor | None = None
        self._wc = None
        self._ticks: list[dict] = []
        self._images: list = []
        self._n = 0

    def wrap(self, predictor):
        self._pred = CapturingPredictor(predictor) if predictor is not None else None
        return self._pred

    def workcell(self, cfg, predictor):
        from policy.evaluate import make_workcell

        def build(spec):
            self._wc = make_workcell(spec, cfg, predictor)
            return self._wc
        return build

    def on_tick(self, tick) -> None:
        self._ticks.append(asdict(tick))
        if self._pred is not None and self._pred.last is not None:
            self._images.append(self._pred.last)
        elif self._wc is not None:      # the oracle sees no image: log what the cameras show
            self._images.append(self._wc.render())

    def on_trial(self, name: str, t: int, s: dict) -> None:
        from data.rerun_export import log_trial

        wc = self._wc
        if self._ticks:
            log_trial(self.rec, self._n, self._ticks, goal=wc.goal_true(), symmetry=wc.symmetry,
                      object_name=name, images=self._images if len(self._images) == len(self._ticks) else None,
                      socket=np.asarray(s.get("socket_pose", wc.socket_pose)), success=bool(s["success"]),
                      summary={k: v for k, v in s.items() if k not in ("delta_p_pred", "delta_p_true")})
        self._n += 1
        self._ticks, self._images = [], []

    def close(self) -> Path:
        from data.rerun_export import close_recording

        return close_recording(self.rec, self._tmp, self.out)

    def abort(self) -> None:
        self.rec.disconnect()
        Path(self._tmp).unlink(missing_ok=True)
