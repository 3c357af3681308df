"""Coarse-to-fine insertion controller (SPEC §6, paper Algorithm 1) and its baselines.

Pure functions, no simulator: one call = one controller iteration. The caller observes,
asks the policy (or :func:`oracle_delta`) for Δp, calls :func:`c2f_step` and executes the
returned waypoint, then measures the new pose; the step/time limit (``C2FParams.max_steps``,
``max_time_s``) and the success test belong to that loop, which records the returned phase
of every iteration.

Each iteration, with ``g = p ⊕ Δp`` (:func:`sim.pose.oplus`: Δp is in the current TCP yaw
frame, g in the world frame)::

    phase 1 (coarse)  if ‖Δxy‖ > xy_coarse_m or |Δψ| > yaw_coarse_rad or Δz > z_miss_m:
                      p_next = (g_x, g_y, g_z + H_m, g_ψ)
    phase 2 (fine z)  elif g_z + fine_z_gate_m < p_z:
                      p_next = (g_x, g_y, p_z - dz_m, g_ψ)
    phase 3 (contact) else:
                      p_next = (g_x + u_x, g_y + u_y, p_z - dz_m, g_ψ),  u ~ U(-noise_m, noise_m)

Resolved ambiguities (the paper leaves these open):

- Sign of Δz: ``Δz = g_z - p_z`` (SPEC §1). ``Δz > z_miss_m`` therefore means the tip is
  more than 1 cm *below* the goal — it missed the hole (beside the socket), so it backs up to
  H above the goal and realigns. Phase 2's test ``g_z + 1 cm < p_z`` is ``Δz < -1 cm``: the
  tip is more than 1 cm above the goal. Phase 3 covers ``-1 cm ≤ Δz ≤ 1 cm``.
- ``p_z`` (and every component of ``p``) is the *measured* TCP pose (plug tip), never the
  last commanded one: with a compliant arm in contact they differ by millimetres, and the
  phase-2/3 descent is relative to where the tip really is. The policy's Δp is relative to
  the measured pose too (labels are made from measured poses).
- The phase-3 perturbation: the paper writes one symbol "noise" for x and y; we draw x and
  y *independently* (``noise_shared_xy=False``, default), so the wiggle explores a square
  rather than a diagonal line. The draw is in the world frame, uniform in
  ``[-noise_m, noise_m]``; ``noise_shared_xy=True`` gives the literal reading.
- Yaw: Δψ comes wrapped into (−π/n, π/n] (the policy is trained on wrapped labels), so
  ``g_ψ = p_ψ + Δψ`` is the smallest rotation to an equivalent goal yaw. ``g_ψ`` is *not*
  wrapped again, so commanded yaw stays continuous with the current one (no 2π jumps for
  the IK); ``|Δψ|`` in the phase-1 test is the magnitude of that wrapped value.
- Phase 2/3 descend by ``dz_m`` from the measured z and are not clamped at g_z: in phase 3
  pushing below the estimated goal is the intended downward pressure (the arm is compliant).
  ``max_push_below_goal_m`` (None = paper behaviour) optionally bounds the commanded z to
  ``g_z - max_push_below_goal_m``.
- Phase 1 targets ``g_z + H``, i.e. H above the *estimated goal* (the mated tip pose),
  not above the socket top.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from sim.pose import ominus, oplus, wrap_angle

PHASE_COARSE = 1
PHASE_FINE = 2
PHASE_CONTACT = 3


@dataclass
class C2FParams:
    """Thresholds of Algorithm 1 (SI units: m, rad, s). Defaults are the paper's, except the
    two rules for a plug in contact that Algorithm 1 does not have, each chosen on validation
    objects (docs/RESULTS.md): stall_to_contact, hold_while_descending and damp_reversals (all on).

    xy_coarse_m: ‖Δxy‖ above this → phase 1 (2 cm).
    yaw_coarse_rad: |Δψ| above this → phase 1 (20°).
    z_miss_m: Δz above this (tip below goal) → phase 1 (1 cm).
    H_m: safety height above the estimated goal in phase 1 (6 cm).
    dz_m: descent per iteration in phases 2 and 3 (5 mm).
    fine_z_gate_m: phase 2 while the tip is more than this above g_z (1 cm).
    noise_m: half-width of the uniform phase-3 perturbation (3 mm).
    noise_shared_xy: one draw for x and y (literal paper) instead of two independent ones.
    max_push_below_goal_m: optional floor on commanded z, relative to g_z (None = none).
    yaw_noise_rad: half-width of a uniform phase-3 yaw perturbation (0 = the paper, which
        wiggles x and y only). Not in Algorithm 1: an option for policies whose Δψ is
        unreliable, reported as its own variant, never as the paper's controller.
    stall_to_contact: a phase-2 descent that stalled (the measured tip dropped less than
        stall_m over the last phase-2/3 iteration: it rests on the socket) continues as
        phase 3. Without it, a socket deeper than fine_z_gate_m leaves a plug resting on
        the lip in phase 2 forever, pressing straight down with no wiggle (measured here:
        2 of 5 ground-truth rollouts into a 12 mm deep hole stuck so).
    contact_press_m: optional depth below the measured tip that a phase-3 step commands
        while the plug rests on a face (`stalled`), instead of dz_m (None = the paper: dz_m).
        Not in Algorithm 1. Why: pressed dz_m into the socket's top face, the arm's
        stiffness turns the commanded depth into a normal force whose friction holds the
        plug where it is, so the phase-3 step's lateral correction and wiggle barely move it.
    hold_while_descending: a phase-3 step after a phase-3 iteration in which the measured
        tip dropped by at least stall_m (the plug is going in) commands straight down from
        the measured pose, without the perturbation and without the policy's lateral and yaw
        correction (not in Algorithm 1; false = the paper). Why: in a tight fit the next
        perturbation of up to noise_m, commanded while the plug is inside the hole, pulls it
        out again. On by default: chosen on validation objects by a rule fixed before the
        runs (docs/RESULTS.md, "Session 19"; results/universe/hold_descend).
    hold_in_hole_m: optional depth (m) below the plug's first rest on a face (the measured tip
        at the first stalled phase-2/3 iteration since the last phase 1) past which the plug
        counts as inside the hole: a phase-3 step then commands straight down from the
        measured pose, stalled or not, while the policy's |Δxy| is at most noise_m (a larger
        one means the plug is not where it thinks, so Algorithm 1's step runs). None = off
        (the paper). Not in Algorithm 1. Why: a plug part-way into a tight hole (fits of
        0.1 mm and less) that stalls gets the next step's perturbation of up to noise_m and the
        policy's yaw correction, both commanded against the hole's walls, which wedges it.
        Measured against that guess on validation objects and kept off: the wiggle frees
        wedged plugs more often than it wedges them (docs/RESULTS.md, "Session 20").
    damp_reversals: the free-space steps (phases 1 and 2) move xy by ``xy_gain · Δxy``
        instead of the whole Δxy, where the calling loop starts ``xy_gain`` at 1 and halves it
        (down to min_xy_gain) each time the policy's world-frame Δxy reverses between two
        consecutive phase-1/2 iterations (:func:`reversal_gain`). False = the paper (gain 1).
        On by default: chosen on validation objects by a rule fixed before the runs
        (docs/RESULTS.md, "Session 21"; results/universe/damp).
        Not in Algorithm 1. Why: a policy that over-reads the offset by a factor k makes the
        full step overshoot by (k - 1)·Δ; for k ≥ 2 (a 50 mm pipe read 1.5-2× too far) the
        coarse phase swings across the socket for the whole episode. With the gain halved
        after each swing, k·gain falls below 2 and the loop converges; a policy that reads
        offsets well never reverses by more than reversal_min_m and keeps the paper's step.
    reversal_min_m: both Δxy of a reversal must exceed this (m): smaller ones are the
        policy's noise around an aligned plug, not an overshoot.
    min_xy_gain: the floor of the halving.
    reversals_to_damp: how many reversals in a row (between consecutive phase-1/2
        iterations) it takes before the gain halves (1: every reversal halves it). 2 by
        default, chosen on validation objects after 1 had been the default
        (results/universe/damp/RULE2.md): a single overshoot of the first coarse step is not
        a swing, and halving the gain for it left later steps short.
    max_steps / max_time_s: limits for the calling loop (not used by c2f_step itself).
    """

    xy_coarse_m: float = 0.02
    yaw_coarse_rad: float = math.radians(20.0)
    z_miss_m: float = 0.01
    H_m: float = 0.06
    dz_m: float = 0.005
    fine_z_gate_m: float = 0.01
    noise_m: float = 0.003
    noise_shared_xy: bool = False
    max_push_below_goal_m: float | None = None
    yaw_noise_rad: float = 0.0
    stall_to_contact: bool = True
    stall_m: float = 0.001
    contact_press_m: float | None = None
    hold_while_descending: bool = True
    hold_in_hole_m: float | None = None
    damp_reversals: bool = True
    reversal_min_m: float = 0.003
    min_xy_gain: float = 0.25
    reversals_to_damp: int = 2
    max_steps: int = 60
    max_time_s: float = 60.0

    def __post_init__(self):
        # A press no deeper than stall_m can never read as a descent (move_to also stops
        # within its 1 mm tolerance), so every later step would stall and press lightly again.
        if self.contact_press_m is not None and not self.contact_press_m > self.stall_m:
            raise ValueError(f"contact_press_m = {self.contact_press_m} m must exceed stall_m = {self.stall_m} m "
                             f"(a lighter press never reads as a descent); use none for Algorithm 1's d_z")
        if self.reversals_to_damp < 1:
            raise ValueError(f"reversals_to_damp = {self.reversals_to_damp} must be at least 1")
        if not 0.0 < self.min_xy_gain <= 1.0:
            raise ValueError(f"min_xy_gain = {self.min_xy_gain} must lie in (0, 1] (a fraction of the step)")


def c2f_overrides(items) -> dict:
    """Parse ``KEY=VALUE`` strings (a CLI's ``--c2f noise_m=0.001``) into a dict of
    C2FParams overrides, typed by the field's default: SI units as the fields are named,
    booleans as true/false, ``none`` for an optional field. ValueError names a key that
    is not a field, a value that does not parse, or a number that is negative or not finite."""
    fields = {f.name: f for f in dataclasses.fields(C2FParams)}
    out: dict = {}
    for item in items:
        key, sep, raw = str(item).partition("=")
        key, raw = key.strip(), raw.strip()
        if not sep or key not in fields:
            raise ValueError(f"--c2f {item!r}: expected KEY=VALUE with KEY one of {', '.join(fields)}")
        default = fields[key].default
        if raw.lower() == "none" and default is None:
            out[key] = None
            continue
        try:
            if isinstance(default, bool):
                if raw.lower() not in ("true", "false", "1", "0"):
                    raise ValueError
                val = raw.lower() in ("true", "1")
            elif isinstance(default, int):
                val = int(raw)
            else:
                val = float(raw)
        except ValueError:
            kind = ("true or false" if isinstance(default, bool) else "an integer" if isinstance(default, int)
                    else "a number" + (" or none" if default is None else ""))
            raise ValueError(f"--c2f {key}: {raw!r} is not {kind}") from None
        if not isinstance(val, bool) and not (math.isfinite(val) and val >= 0):
            raise ValueError(f"--c2f {key}: need a finite number >= 0, got {raw!r}")
        out[key] = val
    try:
        C2FParams(**out)                 # the checks between fields, before anything runs
    except ValueError as e:
        raise ValueError(f"--c2f: {e}") from None
    return out


def reversal_gain(gain: float, run: int, dxy_prev_world, dxy_world, params: C2FParams) -> tuple[float, int]:
    """The next free-space xy gain of ``damp_reversals`` and the count of reversals in a row.

    A reversal: the policy's Δxy turned by more than 120° (cosine below -0.5) between two
    consecutive phase-1/2 iterations, both longer than reversal_min_m. The gain halves (not
    below min_xy_gain) at each reversal that makes the run reach reversals_to_damp or more;
    anything else leaves it as it is and, when not a reversal, ends the run.

    dxy_prev_world / dxy_world: (2,) world-frame Δxy (m) of the previous phase-1/2 iteration
    (None: there was none) and of this one. Returns (1.0, 0) when damp_reversals is off."""
    if not params.damp_reversals:
        return 1.0, 0
    if dxy_prev_world is None:
        return gain, 0
    a, b = np.asarray(dxy_prev_world, dtype=np.float64), np.asarray(dxy_world, dtype=np.float64)
    na, nb = float(np.hypot(*a)), float(np.hypot(*b))
    if not (min(na, nb) > params.reversal_min_m and float(a @ b) < -0.5 * na * nb):
        return gain, 0
    run += 1
    return (max(params.min_xy_gain, 0.5 * gain) if run >= params.reversals_to_damp else gain), run


def c2f_step(p, delta_p, params: C2FParams, rng: np.random.Generator, *,
             stalled: bool = False, descending: bool = False,
             in_hole: bool = False, xy_gain: float = 1.0) -> tuple[np.ndarray, int]:
    """One coarse-to-fine iteration.

    Args:
        p: (4,) measured TCP pose (x, y, z, ψ), world frame, m / rad.
        delta_p: (4,) predicted Δp = p_goal ⊖ p in p's yaw frame, m / rad.
        params: thresholds.
        rng: numpy Generator for the phase-3 perturbation (only drawn from in phase 3).
        stalled: the last phase-2/3 iteration dropped the measured tip by less than stall_m.
        descending: the last iteration was phase 3 and dropped it by at least stall_m
            (used by hold_while_descending only).
        in_hole: the measured tip lies more than hold_in_hole_m below where the plug first
            rested on a face (used by hold_in_hole_m only; the caller tracks that height).
        xy_gain: the fraction of Δxy that phases 1 and 2 move (damp_reversals; the caller
            tracks it with :func:`reversal_gain`); phase 3 always moves the whole Δxy.
    Returns:
        (p_next (4,) float64 world-frame waypoint, phase 1 | 2 | 3).
    """
    p = np.asarray(p, dtype=np.float64).reshape(4)
    d = np.asarray(delta_p, dtype=np.float64).reshape(4)
    g = oplus(p, d)
    g_free = g.copy()                 # the free-space target: xy damped by xy_gain
    g_free[:2] = p[:2] + xy_gain * (g[:2] - p[:2])
    if (math.hypot(d[0], d[1]) > params.xy_coarse_m or abs(d[3]) > params.yaw_coarse_rad
            or d[2] > params.z_miss_m):
        return np.array([g_free[0], g_free[1], g[2] + params.H_m, g[3]]), PHASE_COARSE
    fine = g[2] + params.fine_z_gate_m < p[2] and not (stalled and params.stall_to_contact)
    press = params.dz_m
    if stalled and not fine and params.contact_press_m is not None:
        press = params.contact_press_m          # resting on a face: press lightly, so it can slide
    z_next = p[2] - press
    if params.max_push_below_goal_m is not None:
        z_next = max(z_next, g[2] - params.max_push_below_goal_m)
    if fine:
        return np.array([g_free[0], g_free[1], z_next, g[3]]), PHASE_FINE
    if in_hole and params.hold_in_hole_m is not None and math.hypot(d[0], d[1]) <= params.noise_m:
        return np.array([p[0], p[1], z_next, p[3]]), PHASE_CONTACT     # no draw, as below
    if descending and params.hold_while_descending:
        return np.array([p[0], p[1], z_next, p[3]]), PHASE_CONTACT     # no draw: the paper's sequence otherwise
    if params.noise_shared_xy:
        ux = uy = float(rng.uniform(-params.noise_m, params.noise_m))
    else:
        ux, uy = rng.uniform(-params.noise_m, params.noise_m, size=2)
    # Drawn only when enabled, so the paper's controller keeps its random sequence.
    upsi = float(rng.uniform(-params.yaw_noise_rad, params.yaw_noise_rad)) if params.yaw_noise_rad > 0 else 0.0
    return np.array([g[0] + ux, g[1] + uy, z_next, g[3] + upsi]), PHASE_CONTACT


def direct_step(p, delta_p) -> np.ndarray:
    """The "direct" ablation (paper's motion-planner baseline): go straight to g = p ⊕ Δp.
    (4,), (4,) → (4,) world-frame waypoint."""
    return oplus(np.asarray(p, dtype=np.float64).reshape(4), np.asarray(delta_p, dtype=np.float64).reshape(4))


def oracle_delta(p, p_goal_true, symmetry: int, rng: np.random.Generator,
                 sigma_m: float = 0.003, sigma_rad: float = math.radians(3.0)) -> np.ndarray:
    """Noisy ground-truth Δp — the "pose oracle + planner" baseline (the paper's FP-Insert
    analogue: a CAD-based pose estimator with estimation error).

    Δp = (p_goal_true ⊖ p) + n, n ~ N(0, diag(σ_m², σ_m², σ_m², σ_rad²)), drawn
    independently per component (isotropic in xy, so the frame of the noise does not
    matter), then Δψ re-wrapped for the symmetry order (n = 0 → Δψ = 0).
    Shapes: p, p_goal_true (4,) world m / rad → (4,) m / rad in p's yaw frame.
    """
    d = ominus(np.asarray(p_goal_true, dtype=np.float64).reshape(4), np.asarray(p, dtype=np.float64).reshape(4),
               symmetry)
    noise = rng.normal(0.0, 1.0, size=4) * np.array([sigma_m, sigma_m, sigma_m, sigma_rad])
    d = d + noise
    d[3] = float(wrap_angle(d[3], symmetry))
    return d
