"""One insertion attempt in the workcell (SPEC §6, §7): observe, predict Δp, choose the
next waypoint with the controller, execute it, repeat until success or a limit.

Used by `studio eval`, fine-tuning's before/after evaluation and the studio's Run panel.
The predictor is any callable (img_a, img_b) -> (K, 4) Δp samples (m / rad): the
learned policy, or none for the oracle baseline.
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from typing import Callable

import numpy as np
import torch

from policy.controller import C2FParams, PHASE_COARSE, PHASE_CONTACT, c2f_step, direct_step, oracle_delta, reversal_gain
from policy.model import AGGREGATES
from sim.pose import ominus, oplus, wrap_angle
from sim.regions import StartRegion
from sim.workcell import Workcell

Predictor = Callable[[np.ndarray, np.ndarray], np.ndarray]
CONTROLLERS = ("c2f", "direct", "oracle")


class PolicyPredictor:
    """Wrap a DeltaPolicy: (img_a, img_b) uint8 (H, W, 3) -> (K, 4) Δp samples."""

    def __init__(self, policy, n_samples: int | None = None, ddim_steps: int | None = None,
                 seed: int = 0, aggregate: str | None = None):
        self.policy = policy.eval()
        self.n_samples = n_samples
        self.ddim_steps = ddim_steps
        # how the rollout reduces the samples (default: the checkpoint's PolicyConfig.aggregate)
        self.aggregate = aggregate or getattr(policy.cfg, "aggregate", "mean")
        if self.aggregate not in AGGREGATES:
            raise ValueError(f"aggregate must be one of {AGGREGATES}, got {self.aggregate!r}")
        self.gen = torch.Generator(device=policy.device).manual_seed(seed)

    def reseed(self, seed: int) -> None:
        """Restart the sampler's noise stream (the evaluation gives each trial its own)."""
        self.gen.manual_seed(int(seed))

    @torch.inference_mode()   # no autograd bookkeeping at all (bench/bench_tick.py measures the gain)
    def __call__(self, img_a: np.ndarray, img_b: np.ndarray) -> np.ndarray:
        x = torch.from_numpy(np.stack([img_a, img_b])).permute(0, 3, 1, 2).unsqueeze(0)
        s = self.policy.predict(x, n_samples=self.n_samples, ddim_steps=self.ddim_steps,
                                generator=self.gen)
        return s[0].numpy().astype(np.float64)

    @property
    def camera(self) -> dict:
        """WorkcellConfig fields for the wrist views the policy was trained on."""
        return self.policy.cfg.camera()


class EnsemblePredictor:
    """Pool the Δp samples of several PolicyPredictors: (img_a, img_b) -> (M·K, 4), member
    by member, reduced by the first member's aggregate. Every member must see the same wrist
    views (camera config and image size), or the pool would mix different observations."""

    def __init__(self, members: list):
        if len(members) < 2:
            raise ValueError("an ensemble needs at least two checkpoints")
        cams = [m.camera for m in members]
        if any(c != cams[0] for c in cams[1:]):
            raise ValueError(f"ensemble members were trained on different wrist views: {cams}")
        self.members = list(members)
        self.aggregate = members[0].aggregate
        self.policy = members[0].policy

    def reseed(self, seed: int) -> None:
        """Each member its own noise stream, all derived from the trial's seed."""
        for i, m in enumerate(self.members):
            m.reseed(int(seed) + 7919 * i)

    def __call__(self, img_a: np.ndarray, img_b: np.ndarray) -> np.ndarray:
        return np.concatenate([m(img_a, img_b) for m in self.members], axis=0)

    @property
    def camera(self) -> dict:
        return self.members[0].camera


def make_predictor(policies: list, n_samples: int | None = None, ddim_steps: int | None = None,
                   aggregate: str | None = None, seed: int = 0):
    """One policy's `PolicyPredictor`, or for several an `EnsemblePredictor` of them (the
    first one's aggregate), all with the same sampler settings."""
    members = [PolicyPredictor(p, n_samples=n_samples, ddim_steps=ddim_steps, seed=seed, aggregate=aggregate)
               for p in policies]
    return members[0] if len(members) == 1 else EnsemblePredictor(members)


def mean_delta(samples: np.ndarray, symmetry: int) -> np.ndarray:
    """Mean of (K, 4) Δp samples; the yaw is averaged on the circle of its symmetry."""
    m = samples.mean(axis=0)
    if symmetry >= 1:
        n = symmetry
        ang = n * samples[:, 3]
        m[3] = math.atan2(np.sin(ang).mean(), np.cos(ang).mean()) / n
    else:
        m[3] = 0.0
    return m


def aggregate_delta(samples: np.ndarray, symmetry: int, how: str = "mean") -> np.ndarray:
    """(K, 4) Δp samples (m, m, m, rad) -> (4,) the Δp the controller acts on.

    how (policy.model.AGGREGATES): "mean" (`mean_delta`); "median", per component, the yaw's
    on its symmetry circle (relative to the circular mean, so samples either side of ±π/n
    count as neighbours); "trimmed", the mean of the ceil(K/2) samples nearest that median,
    distance in units of each component's median absolute deviation (so metres and radians
    weigh alike) — both robust to a minority of samples in another mode, where the mean
    lands between the modes. With fewer than 3 samples every method is the mean."""
    s = np.asarray(samples, dtype=np.float64).reshape(-1, 4)
    if how not in AGGREGATES:
        raise ValueError(f"aggregate must be one of {AGGREGATES}, got {how!r}")
    m = mean_delta(s, symmetry)
    if how == "mean" or len(s) < 3:
        return m
    rel = wrap_angle(s[:, 3] - m[3], symmetry)      # zeros for a round plug (symmetry 0)
    x = np.column_stack([s[:, :3], rel])
    med = np.median(x, axis=0)
    if how == "trimmed":
        mad = np.median(np.abs(x - med), axis=0) + 1e-9
        keep = np.argsort((((x - med) / mad) ** 2).sum(axis=1), kind="stable")[:(len(s) + 1) // 2]
        med = x[keep].mean(axis=0)
    out = med.copy()
    out[3] = float(wrap_angle(m[3] + med[3], symmetry)) if symmetry >= 1 else 0.0
    return out


@dataclass
class RolloutConfig:
    controller: str = "c2f"
    c2f: C2FParams = field(default_factory=C2FParams)
    max_iters: int = 40
    max_sim_s: float = 60.0
    perturb: bool = False                  # move socket + distractors 1-3 cm once
    perturb_at_iter: tuple[int, int] = (2, 5)
    offset_cm: tuple[float, float] = (3.0, 6.0)
    oracle_sigma_m: float = 0.003
    oracle_sigma_rad: float = math.radians(3.0)
    phase_timeout_s: tuple[float, float, float] = (3.0, 1.0, 0.4)
    # Baselines plan once and execute, as a motion planner fed one pose estimate does
    # (paper: FP-Insert and the direct-motion ablation). More re-plans turn them into a
    # closed-loop random search around the goal, which is a different method.
    fixed_socket: bool = False             # keep the workcell's socket pose (fine-tuned use)
    baseline_replans: int = 0
    baseline_timeout_s: float = 4.0

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass
class Tick:
    """One controller iteration, for live plots and traces (mm / deg for people)."""

    iteration: int
    phase: int
    delta_p_pred: list[float]     # (4,) m / rad
    delta_p_true: list[float]     # (4,) m / rad
    spread: list[float]           # (4,) std of the K samples, m / rad
    samples: list[list[float]]    # (K, 4) m / rad
    p_meas: list[float]           # (4,) before the move
    p_next: list[float]           # (4,) commanded waypoint
    t_sim: float
    success: bool


class InsertionRollout:
    """A single trial: set up the scene (seeded), then `iterate()` until `done`."""

    def __init__(self, wc: Workcell, predictor: Predictor | None, cfg: RolloutConfig | None = None,
                 *, seed: int = 0, randomize: bool = True, start: np.ndarray | None = None):
        self.wc, self.predictor = wc, predictor
        self.cfg = cfg or RolloutConfig()
        if self.cfg.controller not in CONTROLLERS:
            raise ValueError(f"controller must be one of {CONTROLLERS}, got {self.cfg.controller!r}")
        if self.cfg.controller != "oracle" and predictor is None:
            raise ValueError(f"controller {self.cfg.controller!r} needs a policy")
        self.rng = np.random.default_rng(seed)
        self.seed = seed
        if randomize:
            wc.randomize(self.rng, socket=not self.cfg.fixed_socket)
        region = StartRegion(r_lo_m=self.cfg.offset_cm[0] / 100, r_hi_m=self.cfg.offset_cm[1] / 100)
        self.start = region.sample(wc.goal_true(), self.rng, wc.symmetry) if start is None else np.asarray(start)
        wc.teleport(self.start)
        self.t0 = float(wc.data.time)
        self.ticks: list[Tick] = []
        self.proximity_mm = wc.axis_error_mm()
        self.done = False
        self.success = False
        self.perturbed_at: int | None = None
        self._z_face: float | None = None      # see C2FParams.hold_in_hole_m
        self._xy_gain = 1.0                    # see C2FParams.damp_reversals
        self._dxy_prev_world: np.ndarray | None = None
        self._reversal_run = 0
        lo, hi = self.cfg.perturb_at_iter
        self._perturb_iter = int(self.rng.integers(lo, hi + 1)) if self.cfg.perturb else None

    def true_delta(self, p: np.ndarray) -> np.ndarray:
        return ominus(self.wc.goal_true(), p, self.wc.symmetry)

    def _perturb(self) -> None:
        wc = self.wc
        s = wc.socket_pose
        r = self.rng.uniform(0.01, 0.03)
        a = self.rng.uniform(-math.pi, math.pi)
        s[:2] += r * np.array([math.cos(a), math.sin(a)])
        s[0] = np.clip(s[0], *wc.cfg.socket_x)
        s[1] = np.clip(s[1], *wc.cfg.socket_y)
        wc.set_socket_pose(s)
        wc.shuffle_distractors(self.rng, wc.n_distractors)
        self.perturbed_at = len(self.ticks)

    def _track(self, info) -> bool:
        self.proximity_mm = min(self.proximity_mm, self.wc.axis_error_mm())
        return False

    def iterate(self) -> Tick:
        """One controller iteration. Blocks for the simulated motion it commands."""
        if self.done:
            raise RuntimeError("rollout is finished")
        wc, cfg = self.wc, self.cfg
        if self._perturb_iter is not None and len(self.ticks) == self._perturb_iter and self.perturbed_at is None:
            self._perturb()
        p = wc.tcp_pose()
        d_true = self.true_delta(p)
        if cfg.controller == "oracle":
            samples = oracle_delta(p, wc.goal_true(), wc.symmetry, self.rng, cfg.oracle_sigma_m,
                                   cfg.oracle_sigma_rad)[None]
        else:
            a, b = wc.render()
            samples = np.asarray(self.predictor(a, b), dtype=np.float64).reshape(-1, 4)
        d = aggregate_delta(samples, wc.symmetry, getattr(self.predictor, "aggregate", "mean")
                            if cfg.controller != "oracle" else "mean")
        if cfg.controller == "c2f":
            last = self.ticks[-1] if self.ticks else None
            dropped = None if last is None else last.p_meas[2] - p[2]     # m, over the last iteration
            stalled = bool(last is not None and last.phase in (2, 3) and dropped < cfg.c2f.stall_m)
            descending = bool(last is not None and last.phase == 3 and dropped >= cfg.c2f.stall_m)
            if last is None or last.phase == PHASE_COARSE:
                self._z_face = None         # a new approach (the socket may have moved)
            if stalled and self._z_face is None:
                self._z_face = float(p[2])  # m, world: the tip where the plug first rests on a face
            in_hole = bool(cfg.c2f.hold_in_hole_m is not None and self._z_face is not None
                           and p[2] < self._z_face - cfg.c2f.hold_in_hole_m)
            dxy_world = oplus(p, d)[:2] - p[:2]     # m, the policy's Δxy in the world frame
            gain, run = reversal_gain(self._xy_gain, self._reversal_run, self._dxy_prev_world, dxy_world, cfg.c2f)
            p_next, phase = c2f_step(p, d, cfg.c2f, self.rng, stalled=stalled, descending=descending,
                                     in_hole=in_hole, xy_gain=gain)
            # a reversal counts between consecutive free-space iterations only (phase 3 does not
            # use the gain, and in contact the wiggle moves the plug on purpose)
            if phase == PHASE_CONTACT:
                self._dxy_prev_world, self._reversal_run = None, 0
            else:
                self._xy_gain, self._reversal_run, self._dxy_prev_world = gain, run, dxy_world
        else:
            p_next, phase = direct_step(p, d), 0
        timeout = cfg.phase_timeout_s[phase - 1] if phase else cfg.baseline_timeout_s
        wc.move_to(p_next, timeout_s=timeout, on_tick=self._track)
        self.success = wc.success()
        spread = samples.std(axis=0) if len(samples) > 1 else np.zeros(4)
        tick = Tick(iteration=len(self.ticks), phase=int(phase), delta_p_pred=d.tolist(),
                    delta_p_true=d_true.tolist(), spread=spread.tolist(), samples=samples.tolist(),
                    p_meas=p.tolist(), p_next=[float(x) for x in p_next],
                    t_sim=round(float(wc.data.time) - self.t0, 4), success=self.success)
        self.ticks.append(tick)
        limit = cfg.max_iters if cfg.controller == "c2f" else 1 + cfg.baseline_replans
        if self.success or len(self.ticks) >= limit or wc.data.time - self.t0 >= cfg.max_sim_s:
            self.done = True
        return tick

    def run(self, on_tick: Callable[[Tick], None] | None = None) -> dict:
        while not self.done:
            t = self.iterate()
            if on_tick is not None:
                on_tick(t)
        return self.summary()

    def summary(self) -> dict:
        err = self.true_delta(self.wc.tcp_pose())
        return {"seed": self.seed, "success": self.success, "steps": len(self.ticks),
                "sim_time_s": round(float(self.wc.data.time) - self.t0, 3),
                "proximity_mm": round(self.proximity_mm, 3),
                "final_error_mm": round(float(np.hypot(err[0], err[1]) * 1000), 3),
                "final_yaw_error_deg": round(abs(math.degrees(float(wrap_angle(err[3], max(self.wc.symmetry, 1))))), 3),
                "start": [round(float(x), 5) for x in self.start],
                "socket_pose": [round(float(x), 5) for x in self.wc.socket_pose],
                "perturbed_at": self.perturbed_at,
                "phases": [t.phase for t in self.ticks],
                "delta_p_pred": [[round(x, 6) for x in t.delta_p_pred] for t in self.ticks],
                "delta_p_true": [[round(x, 6) for x in t.delta_p_true] for t in self.ticks],
                "coarse_iters": sum(t.phase == PHASE_COARSE for t in self.ticks)}
