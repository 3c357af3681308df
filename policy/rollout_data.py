"""On-policy "rollout" episodes (SPEC §4's third episode kind) for fine-tuning.

The policy runs the c2f controller at the registered socket from random start poses, and
frames are captured at cfg.hz while the arm moves. Each frame is labelled like every other
sample: Δp = registered goal ⊖ measured TCP pose. No ground truth is used, so a real cell
could collect these too (the robot knows its pose, the goal is registered).

Why: sweep and wiggle data cover free space and the hole's neighbourhood (±1 cm), but a
policy that errs on a new object drifts into states neither covers (a wide plug resting
on the top face 1-3 cm off the hole, say) and stays lost there. Frames from its own
attempts show it exactly those states with their labels (DAgger, Ross et al. 2011, with
the controller as the expert-free executor and the registered goal as the label).
"""
from __future__ import annotations

import threading
from dataclasses import replace
from pathlib import Path
from typing import Callable

from data.collect import CollectConfig, Collector
from data.goal import GoalRecord
from policy.rollout import InsertionRollout, Predictor, RolloutConfig
from sim.files import atomic_write_json
from sim.workcell import Workcell

Progress = Callable[[int, int, dict], None]


class _RecordingRollout(InsertionRollout):
    """An insertion attempt whose every control tick may capture a frame."""

    def __init__(self, *args, collector: Collector, limit: int, **kw):
        self.col, self.limit = collector, limit
        super().__init__(*args, **kw)
        collector.resync()   # the start pose was a teleport: take a frame at once

    def _track(self, info) -> bool:
        super()._track(info)
        if self.col.capture_due():
            self.col.capture(info.contact)
        if self.col.samples >= self.limit:
            self.done = True
            return True
        return False


def collect_rollouts(wc: Workcell, out_dir: str | Path, n_samples: int, goal: GoalRecord,
                     predictor: Predictor, *, seed: int = 0, cfg: CollectConfig | None = None,
                     rollout: RolloutConfig | None = None, progress: Progress | None = None,
                     cancel: threading.Event | None = None) -> dict:
    """Run c2f attempts with `predictor` at the workcell's current socket until n_samples
    frames are written to `out_dir` (kind "rollout").

    Each attempt redraws the start pose (SPEC §7's start region), distractors and
    appearance, never the socket; attempt k uses seed `seed * 1000 + k`, so pick a seed
    the evaluation does not use. Returns {"kind", "samples", "attempts", "successes",
    "files", "cancelled", "sim_time_s"}.
    """
    cfg = cfg or CollectConfig()
    rcfg = rollout or RolloutConfig(controller="c2f")
    if rcfg.controller != "c2f":
        raise ValueError(f"rollout data needs the c2f controller, got {rcfg.controller!r}")
    rcfg = replace(rcfg, fixed_socket=True)
    col = Collector(wc, out_dir, "rollout", goal, seed=seed, cfg=cfg)
    attempts = successes = 0
    t_sim = 0.0
    try:
        while col.samples < n_samples:
            if cancel is not None and cancel.is_set():
                break
            ro = _RecordingRollout(wc, predictor, rcfg, seed=seed * 1000 + attempts,
                                   collector=col, limit=n_samples)
            t0 = float(wc.data.time)
            while not ro.done:
                if cancel is not None and cancel.is_set():
                    break
                ro.iterate()
            attempts += 1
            successes += bool(ro.success)
            t_sim += float(wc.data.time) - t0
            if progress is not None:
                progress(col.samples, n_samples, {"attempts": attempts, "successes": successes})
    finally:
        col.close()
    return {"kind": "rollout", "samples": col.samples, "attempts": attempts, "successes": successes,
            "files": col.files, "cancelled": bool(cancel is not None and cancel.is_set()),
            "sim_time_s": round(t_sim, 2)}


def build_rollout_dataset(checkpoint: str | Path, objects: list[str], out_dir: str | Path, *,
                          scenes_per_object: int = 2, samples_per_scene: int = 300, seed: int = 0,
                          max_iters: int = 20, progress: Progress | None = None,
                          cancel: threading.Event | None = None, log=None, workers: int = 1,
                          address: str | None = None) -> dict:
    """Rollout episodes of `checkpoint` on every object, a few randomised scenes each, for
    training a generalist on its own mistakes (resumable like data.recipes.build).

    Each (object, scene) unit gets a random socket pose, a scripted goal registration (the
    label source, as for sweep and wiggle) and `samples_per_scene` frames of c2f attempts
    at max_iters iterations each. A unit is marked done by an atomic DONE.json; a rerun
    skips done units and redoes unfinished ones. Writes RECIPE.json with the checkpoint's
    weights digest; resuming a folder made with another checkpoint or recipe is refused
    (ValueError naming what differs). workers / address: the units on Ray workers
    (data.workers), each loading the policy once; the same units and seeds for any number.
    Returns {"units", "samples_target", "done_samples", "failures", "wall_s", "workers"}.
    """
    import json

    from data.recipes import build_scenes, expand_objects
    from data.workers import check_workers
    from policy.checkpoint import load_checkpoint, read_meta
    from sim.scene import WorkcellConfig

    if scenes_per_object < 1 or samples_per_scene < 1 or max_iters < 1:
        raise ValueError("scenes_per_object, samples_per_scene and max_iters must be >= 1")
    if seed < 0:
        raise ValueError(f"seed must be >= 0, got {seed}")
    check_workers(workers, address)
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise NotADirectoryError(f"dataset path {out} exists and is not a directory")
    specs = expand_objects(objects)
    names = [sp.name for sp in specs]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise ValueError(f"objects named more than once: {dup}")
    pol, _ = load_checkpoint(checkpoint)
    out.mkdir(parents=True, exist_ok=True)
    recipe = {"kind": "rollout", "checkpoint": str(checkpoint),
              "checkpoint_sha256": read_meta(checkpoint)["weights_sha256"], "objects": list(objects),
              "scenes_per_object": scenes_per_object, "samples_per_scene": samples_per_scene,
              "seed": seed, "max_iters": max_iters, "camera": pol.cfg.camera()}
    if (out / "RECIPE.json").exists():
        # Done units would be mixed with new ones of another recipe: refuse, name the keys.
        old = json.loads((out / "RECIPE.json").read_text())
        diff = sorted(k for k in recipe if k != "checkpoint" and old.get(k) != recipe[k])
        if diff:
            raise ValueError(f"{out} holds rollouts of another recipe (differs in {diff}); "
                             f"use a new --out or delete it")
    atomic_write_json(out / "RECIPE.json", recipe, indent=1)
    return build_scenes(specs, scenes_per_object, out, seed, WorkcellConfig(**pol.cfg.camera()),
                        samples_per_scene, rollout_collector, (str(checkpoint), samples_per_scene, max_iters),
                        kind="rollouts", progress=progress, cancel=cancel, log=log, workers=workers,
                        address=address)


def rollout_collector(checkpoint: str, samples_per_scene: int, max_iters: int):
    """The collector of a rollout unit (data.recipes.build_scenes' setup): the policy is
    loaded once per process; each unit's sampler is seeded by its unit seed."""
    from policy.checkpoint import load_checkpoint
    from policy.rollout import PolicyPredictor

    pol, _ = load_checkpoint(checkpoint)
    cfg = CollectConfig()
    rcfg = RolloutConfig(controller="c2f", max_iters=max_iters)

    def collect(wc, unit, goal, s, base, spec, progress, cancel):
        res = collect_rollouts(wc, unit, samples_per_scene, goal, PolicyPredictor(pol, seed=s), seed=s,
                               cfg=cfg, rollout=rcfg, cancel=cancel,
                               progress=lambda d, tot, info: progress and progress(d, tot, {"object": spec.name,
                                                                                            **info}))
        return ({"rollout": res["samples"], "attempts": res["attempts"], "successes": res["successes"]},
                res["cancelled"])

    return collect
