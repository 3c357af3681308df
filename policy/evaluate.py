"""The evaluation harness (SPEC §7): objects × trials of one controller, each trial a fresh
scene, returning per-object rows and per-trial records.

Every trial's randomness derives from its own (seed, object, trial) — its scene (socket
pose, start pose, distractors, lights, table) and the diffusion sampler's noise — so a
trial's result never depends on which other objects or trials ran before it, nor on how
many workers run them. Two scene modes:

``per-object`` (default)
    the scene of trial t of object o is drawn from (seed, o, t): a table of N objects × T
    trials covers N·T scenes. Controllers, checkpoints and variants evaluated at the same
    seed still see the same scene for the same (object, trial), so they stay paired.
``paired``
    every object sees the same T scenes, drawn from seed·1000 + t (the protocol used before
    the per-object mode; kept for ablations that compare objects in the same scenes).

Used by `studio eval`, the experiments, fine-tuning's before/after and the studio's
eval job. Front ends only parse and print.
"""
from __future__ import annotations

import threading
import zlib
from dataclasses import dataclass, field, fields, replace
from typing import Callable, Iterable

import numpy as np

from policy.controller import C2FParams
from policy.rollout import CONTROLLERS, InsertionRollout, Predictor, RolloutConfig
from sim.objects import ObjectSpec
from sim.scene import WorkcellConfig
from sim.workcell import Workcell

SCENE_MODES = ("per-object", "paired")

TrialHook = Callable[[str, int, dict], None]          # (object name, trial index, record)


@dataclass
class EvalConfig:
    """What one evaluation table is: the defaults `studio eval` derives its flags from."""

    trials: int = 10
    controller: str = "c2f"
    seed: int = 0
    scenes: str = "per-object"
    perturb: bool = False                           # move socket + distractors 1-3 cm once
    offset_cm: tuple[float, float] = (3.0, 6.0)     # start offset from the goal, cm
    clearance_mm: float | None = None               # None: each object's own
    distractors: tuple[int, int] | None = None      # None: the workcell's default range
    socket_pose: tuple[float, float, float, float] | None = None   # fixed socket (x, y, z m, yaw rad)
    c2f: dict = field(default_factory=dict)         # C2FParams overrides

    def __post_init__(self):
        if self.trials < 1:
            raise ValueError(f"trials must be >= 1, got {self.trials}")
        if self.controller not in CONTROLLERS:
            raise ValueError(f"controller must be one of {CONTROLLERS}, got {self.controller!r}")
        if self.scenes not in SCENE_MODES:
            raise ValueError(f"scenes must be one of {SCENE_MODES}, got {self.scenes!r}")
        lo, hi = self.offset_cm
        if not 0 <= lo <= hi:
            raise ValueError(f"offset_cm: need 0 <= lo <= hi, got {self.offset_cm}")
        unknown = set(self.c2f) - {f.name for f in fields(C2FParams)}
        if unknown:
            raise ValueError(f"c2f: not controller parameters: {sorted(unknown)}")


def _name_key(name: str) -> int:
    return zlib.crc32(name.encode())


def trial_seed(seed: int, object_name: str, trial: int, scenes: str = "per-object") -> int:
    """The scene seed of one trial (see the module docstring)."""
    if scenes == "paired":
        return seed * 1000 + trial
    return int(np.random.SeedSequence([seed, _name_key(object_name), trial]).generate_state(1)[0])


def sampler_seed(seed: int, object_name: str, trial: int) -> int:
    """The diffusion sampler's seed for one trial: its own stream, in both scene modes."""
    return int(np.random.SeedSequence([seed, _name_key(object_name), trial, 1]).generate_state(1)[0])


def make_workcell(spec: ObjectSpec, cfg: EvalConfig, predictor: Predictor | None, seed: int = 0) -> Workcell:
    """The workcell of one object: the cameras the predictor's policy was trained on (its
    `camera`); the oracle, which sees no image, gets the default cameras."""
    kw = dict(getattr(predictor, "camera", None) or {})
    if cfg.distractors is not None:
        kw["distractors"] = cfg.distractors
    wc = Workcell(spec, WorkcellConfig(clearance_mm=cfg.clearance_mm, **kw), seed=seed)
    if cfg.socket_pose is not None:
        wc.set_socket_pose(np.asarray(cfg.socket_pose, dtype=np.float64))
    return wc


def run_trial(wc: Workcell, predictor: Predictor | None, cfg: EvalConfig, trial: int,
              on_tick: Callable | None = None) -> dict:
    """One trial of `wc`'s object; the record of `InsertionRollout.summary()` plus its
    object, trial index and seeds. Depends only on (cfg.seed, object, trial)."""
    name = wc.spec.name
    ts = trial_seed(cfg.seed, name, trial, cfg.scenes)
    if predictor is not None and hasattr(predictor, "reseed"):
        predictor.reseed(sampler_seed(cfg.seed, name, trial))
    # Forget the previous trial: the IK seed (q_cmd) and the solver's warm start would
    # otherwise carry one trial's arm configuration into the next.
    wc.q_cmd[:] = 0.0
    wc.data.qacc_warmstart[:] = 0.0
    # ... and the clock: move_to's timeouts and the touch window compare differences of
    # data.time, which round differently at another absolute time (measured: one trial of
    # type-c took 14.78 s after a previous trial, 15.39 s on a fresh workcell).
    wc.data.time = 0.0
    if cfg.socket_pose is not None:
        wc.set_socket_pose(np.asarray(cfg.socket_pose, dtype=np.float64))
    rcfg = RolloutConfig(controller=cfg.controller, c2f=replace(C2FParams(), **cfg.c2f), perturb=cfg.perturb,
                         offset_cm=tuple(cfg.offset_cm), fixed_socket=cfg.socket_pose is not None)
    s = InsertionRollout(wc, predictor, rcfg, seed=ts).run(on_tick=on_tick)
    s["object"] = name
    s["trial"] = trial
    return s


def object_row(spec: ObjectSpec, wc_cfg: WorkcellConfig, clearance_mm: float, res: list[dict]) -> dict:
    """The table row of one object from its trial records."""
    n = len(res)
    return {"object": spec.name, "split": spec.split, "trials": n,
            "successes": sum(r["success"] for r in res),
            "within_1cm": sum(r["proximity_mm"] < 10.0 for r in res),
            "within_5mm": sum(r["proximity_mm"] < 5.0 for r in res),
            "mean_steps": round(sum(r["steps"] for r in res) / max(n, 1), 2),
            "mean_sim_time_s": round(sum(r["sim_time_s"] for r in res) / max(n, 1), 2),
            "clearance_mm": clearance_mm,
            "camera": wc_cfg.camera()}


@dataclass(frozen=True)
class PredictorSpec:
    """How a worker process builds the predictor for itself (a policy is loaded once per
    worker, not shipped per trial): the checkpoint path (readable on every node: a
    shared filesystem on a cluster), the sampler settings and the torch device."""

    checkpoint: str
    n_samples: int | None = None
    ddim_steps: int | None = None
    device: str = "cpu"
    aggregate: str | None = None
    ensemble: tuple[str, ...] = ()      # further checkpoints whose samples join the first's

    def build(self) -> Predictor:
        from policy.checkpoint import load_checkpoint
        from policy.rollout import make_predictor

        pols = [load_checkpoint(path, device=self.device)[0] for path in (self.checkpoint, *self.ensemble)]
        return make_predictor(pols, self.n_samples, self.ddim_steps, self.aggregate)


def _worker_setup(pspec: PredictorSpec | None, cfg: EvalConfig, predictor: Predictor | None = None) -> dict:
    """A worker's state: its predictor (loaded once, or the driver's own) and a workcell
    per object met."""
    if predictor is None and pspec is not None:
        predictor = pspec.build()
    return {"predictor": predictor, "cfg": cfg, "workcells": {}}


def _worker_teardown(state: dict) -> None:
    for wc in state["workcells"].values():
        wc.close()


def _worker_trial(state: dict, item: tuple[ObjectSpec, int]) -> tuple[dict, WorkcellConfig, float]:
    """One (object, trial) unit on a worker: the trial record, plus what the object's row needs."""
    spec, t = item
    wcs = state["workcells"]
    if spec.name not in wcs:
        wcs[spec.name] = make_workcell(spec, state["cfg"], state["predictor"])
    wc = wcs[spec.name]
    return run_trial(wc, state["predictor"], state["cfg"], t), wc.cfg, wc.spec.socket.clearance_mm


def evaluate_workers(specs: Iterable[ObjectSpec], pspec: PredictorSpec | None, cfg: EvalConfig, *,
                     workers: int, address: str | None = None, on_trial: TrialHook | None = None,
                     cancel: threading.Event | None = None,
                     predictor: Predictor | None = None) -> tuple[list[dict], list[dict]]:
    """`evaluate` with the (object, trial) units spread over workers (data.workers: this
    process and Ray actors): the same rows and trial records as in process, since every
    trial depends only on (cfg.seed, object, trial). on_trial is called in (object,
    trial) order. predictor: this process's, if already loaded (built from pspec else)."""
    from data.workers import map_units

    if cfg.controller != "oracle" and pspec is None:
        raise ValueError(f"controller {cfg.controller!r} needs a checkpoint (a PredictorSpec)")
    specs = list(specs)
    items = [(sp, t) for sp in specs for t in range(cfg.trials)]

    def on_result(i, res):
        if on_trial is not None:
            on_trial(items[i][0].name, items[i][1], res[0])

    setup_args = (pspec if cfg.controller != "oracle" else None, cfg)
    local = _worker_setup(*setup_args, predictor) if predictor is not None and address is None else None
    out = map_units(_worker_setup, setup_args, _worker_trial, items,
                    workers=workers, address=address, on_result=on_result, cancel=cancel,
                    label=lambda it: f"{it[0].name} trial {it[1]}", local_state=local, teardown=_worker_teardown)
    rows, trials = [], []
    for k, sp in enumerate(specs):
        got = [r for r in out[k * cfg.trials:(k + 1) * cfg.trials] if r is not None]
        if not got:
            break
        res = [r[0] for r in got]
        trials += res
        rows.append(object_row(sp, got[0][1], got[0][2], res))
    return rows, trials


def evaluate(specs: Iterable[ObjectSpec], predictor: Predictor | None, cfg: EvalConfig, *,
             on_trial: TrialHook | None = None, on_tick: Callable | None = None,
             cancel: threading.Event | None = None,
             workcell: Callable[[ObjectSpec], Workcell] | None = None) -> tuple[list[dict], list[dict]]:
    """Evaluate objects × cfg.trials in this process. Returns (rows, trial records).
    (`evaluate_workers` runs the same units on Ray workers.)

    workcell: builds the workcell of one object (default `make_workcell`; it is closed
    after the object's trials); a tool that needs the workcell (e.g. a ground-truth
    predictor) passes its own builder and keeps a reference.
    on_tick: called with each controller `Tick` (live plots, recordings)."""
    rows, trials = [], []
    build = workcell or (lambda spec: make_workcell(spec, cfg, predictor))
    for spec in specs:
        wc = build(spec)
        try:
            res = []
            for t in range(cfg.trials):
                if cancel is not None and cancel.is_set():
                    break
                s = run_trial(wc, predictor, cfg, t, on_tick=on_tick)
                res.append(s)
                trials.append(s)
                if on_trial is not None:
                    on_trial(spec.name, t, s)
            rows.append(object_row(spec, wc.cfg, wc.spec.socket.clearance_mm, res))
        finally:
            wc.close()
        if cancel is not None and cancel.is_set():
            break
    return rows, trials


def run_eval(specs, n_trials, *, controller, predictor, seed, perturb=False, offset_cm=(3.0, 6.0),
             clearance_mm=None, distractors=None, on_trial=None, cancel=None, c2f_overrides=None,
             socket_pose=None, scenes="per-object", workcell=None, on_tick=None, workers=1, address=None,
             predictor_spec: PredictorSpec | None = None):
    """Keyword form of `evaluate` (the signature the callers have always used). With
    workers > 1 or a Ray `address`, the trials run on Ray workers (`evaluate_workers`),
    which build their predictor from `predictor_spec` (needed unless the oracle runs)."""
    cfg = EvalConfig(trials=n_trials, controller=controller, seed=seed, scenes=scenes, perturb=perturb,
                     offset_cm=tuple(offset_cm), clearance_mm=clearance_mm,
                     distractors=tuple(distractors) if distractors is not None else None,
                     socket_pose=tuple(float(x) for x in socket_pose) if socket_pose is not None else None,
                     c2f=dict(c2f_overrides or {}))
    from data.workers import uses_ray

    if uses_ray(workers, address):
        if workcell is not None or on_tick is not None:
            raise ValueError("a workcell builder or on_tick runs in this process only (workers=1, no address)")
        return evaluate_workers(specs, predictor_spec, cfg, workers=workers, address=address, on_trial=on_trial,
                                cancel=cancel)
    return evaluate(specs, predictor, cfg, on_trial=on_trial, on_tick=on_tick, cancel=cancel, workcell=workcell)


def markdown_table(rows: list[dict]) -> str:
    out = ["| object | split | success | < 1 cm | < 5 mm | mean steps |", "|---|---|---|---|---|---|"]
    for r in rows:
        out.append(f"| {r['object']} | {r['split']} | {r['successes']}/{r['trials']} | {r['within_1cm']}/{r['trials']} "
                   f"| {r['within_5mm']}/{r['trials']} | {r['mean_steps']} |")
    tot = sum(r["successes"] for r in rows)
    n = sum(r["trials"] for r in rows)
    out.append(f"| **total** | | {tot}/{n} | | | |")
    return "\n".join(out)
