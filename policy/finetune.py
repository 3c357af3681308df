"""One-click fine-tuning (SPEC §8, paper §IV-D): register the goal on a new object,
collect about 4 simulated minutes of targeted data around it, fine-tune the generalist,
and evaluate before and after on the same seeds. Every stage reports its wall time.

Stages (each reported through `progress(stage, done, total, info)` and cancellable):
  register  scripted guided insertion in one randomised scene (the "single manual reset")
  collect   sweep (55 %) + scripted wiggle (20 %) around that goal at 15 Hz; distractors,
            lights and table colour are re-drawn now and then, the socket never moves
  rollouts  the policy's own c2f attempts at that socket (25 %, "rollout" episodes
            labelled from the registered goal), in rollout_rounds rounds, each before a
            train round (info carries "round"/"rounds")
            With `parallel_collect` the sweep runs in a process of its own
            while this one wiggles, collects round 1's rollouts and evaluates before, so
            those stages' reports interleave with the sweep's "collect" ones.
  train     fine-tune from the init checkpoint (its Δp normalisation kept); the step count
            runs over all rounds
  eval      before (init) and after (fine-tuned), same trial seeds, c2f controller, at the
            registered socket pose (start pose and appearance re-drawn per trial)
"""
from __future__ import annotations

import json
import threading
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from data.collect import BackgroundSweep, CollectConfig, collect_sweep, collect_wiggle
from data.goal import register_auto
from sim.objects import ObjectSpec
from sim.scene import WorkcellConfig
from sim.workcell import Workcell

StageProgress = Callable[[str, int, int, dict], None]


ROLLOUT_SEED_BASE = 1_000_000   # rollout attempts' seeds lie above every evaluation seed
MAX_ROUNDS = 100


def rollout_seed(seed: int, round_index: int) -> int:
    """The collect_rollouts seed of DAgger round `round_index` of a fine-tune seeded `seed`
    (>= ROLLOUT_SEED_BASE, distinct per (seed, round))."""
    return ROLLOUT_SEED_BASE + int(seed) * MAX_ROUNDS + int(round_index)


@dataclass
class FinetuneConfig:
    sim_minutes: float = 4.0          # of targeted data at 15 Hz
    wiggle_fraction: float = 0.2
    # Frames of the policy's own c2f attempts at the registered socket (the init policy's in
    # round 1, the last round's model after), labelled from the registered goal
    # (policy.rollout_data): they show the states a policy that errs on this object drifts
    # into, which sweep and wiggle never reach. Taken out of the sweep's share, so the total
    # stays sim_minutes.
    rollout_fraction: float = 0.25
    # DAgger rounds: each collects its share of the rollout frames with the previous
    # round's model and trains steps / rounds on all data so far.
    rollout_rounds: int = 2
    rollout_max_iters: int = 20       # controller iterations per attempt (short: more attempts)
    # The scripted operator lifts before off-hole gestures and aims evenly out to 9 mm, so
    # the targeted wiggle shows the plug on the top face well off the hole, where the
    # generalist's failures rest (data.collect.scripted_wiggle; docs/RESULTS.md).
    wiggle_rub_power: float = 1.0
    wiggle_lift_to_move: bool = True
    # Steps: more did not measure better (docs/RESULTS.md, "Fine-tuning"): the faster count.
    steps: int = 400
    batch: int = 32
    # lr 3e-4 measured better than 1e-4 with the rollout rounds (docs/RESULTS.md, "Fine-tuning").
    lr: float = 3e-4
    eval_trials: int = 10
    eval_seed: int = 100
    seed: int = 0
    device: str = "auto"
    threads: int = 0                  # torch CPU threads (0 = all cores)
    skip_before: bool = False         # the before-evaluation can be skipped to save time
    # The sweep in a spawned process of its own (data.collect.BackgroundSweep) while this
    # one wiggles, collects the first round's rollouts and runs the before-evaluation: one
    # collection unit keeps one core busy (docs/SCALE.md). Off by default: faster, but its
    # after-table on the fine-tune table's objects fell short of collecting in turn
    # (docs/RESULTS.md, "Session 18").
    parallel_collect: bool = False
    eval_random_socket: bool = False  # also evaluate after with the socket moved per trial
    yaw_weight: float = 4.0           # weight of the Δψ loss term, as in the generalist's last stage
    # Encoder stages kept as the generalist has them (TrainConfig.freeze_stages; 0 = train all):
    # a step then skips their backward pass. 3 (stem, layer1, layer2) chosen on two
    # validation objects: the same after-tables as 0, training 26-33 % faster
    # (docs/RESULTS.md, "Session 10").
    freeze_stages: int = 3

    def __post_init__(self):
        if not (0.0 <= self.wiggle_fraction and 0.0 <= self.rollout_fraction
                and self.wiggle_fraction + self.rollout_fraction <= 1.0):
            raise ValueError(f"wiggle_fraction ({self.wiggle_fraction}) and rollout_fraction "
                             f"({self.rollout_fraction}) must be >= 0 and sum to at most 1")
        if not 1 <= int(self.rollout_rounds) <= MAX_ROUNDS or int(self.rollout_max_iters) < 1:
            raise ValueError(f"rollout_rounds must be within 1..{MAX_ROUNDS} and rollout_max_iters >= 1, got "
                             f"{self.rollout_rounds} and {self.rollout_max_iters}")
        if self.rollout_fraction > 0 and int(self.steps) < int(self.rollout_rounds):
            raise ValueError(f"steps ({self.steps}) must be at least rollout_rounds ({self.rollout_rounds}): "
                             f"every round trains")
        from policy.resnet import ResNet18GN

        if not 0 <= int(self.freeze_stages) <= len(ResNet18GN.STAGES):
            raise ValueError(f"freeze_stages must be within 0..{len(ResNet18GN.STAGES)} (stem, layer1..layer4), "
                             f"got {self.freeze_stages}")
        if not 0 <= int(self.eval_seed) < ROLLOUT_SEED_BASE or int(self.seed) < 0:
            raise ValueError(f"eval_seed must be within 0..{ROLLOUT_SEED_BASE - 1} (above it lie the rollout "
                             f"attempts' seeds) and seed >= 0, got {self.eval_seed} and {self.seed}")

    def to_dict(self) -> dict:
        return asdict(self)


class Cancelled(Exception):
    pass


def finetune(spec: ObjectSpec, init_ckpt: str | Path, out_ckpt: str | Path, work_dir: str | Path,
             cfg: FinetuneConfig | None = None, *, progress: StageProgress | None = None,
             cancel: threading.Event | None = None, image_size: int | None = None) -> dict:
    from policy.checkpoint import atomic_write_bytes, code_version, load_checkpoint, read_meta, source_digest
    from policy.rollout import PolicyPredictor, RolloutConfig
    from policy.rollout_data import collect_rollouts
    from policy.train import TrainConfig, train
    from data.dataset import DeltaPoseDataset
    from policy.evaluate import run_eval

    cfg = cfg or FinetuneConfig()
    work = Path(work_dir)
    work.mkdir(parents=True, exist_ok=True)
    prog = progress or (lambda *a: None)
    times: dict[str, float] = {}
    pol0, meta0 = load_checkpoint(init_ckpt)
    camera = {**pol0.cfg.camera(), **({"image_size": image_size} if image_size else {})}

    def check():
        if cancel is not None and cancel.is_set():
            raise Cancelled()

    # register
    t = t_start = time.time()
    prog("register", 0, 1, {})
    # The targeted data must look like what the policy was trained on: its cameras.
    wc = Workcell(spec, WorkcellConfig(**camera), seed=cfg.seed)
    rng = np.random.default_rng(cfg.seed)
    wc.randomize(rng)
    goal = register_auto(wc, rng)
    goal.save(work / "goal.json")
    times["register_s"] = round(time.time() - t, 2)
    prog("register", 1, 1, {"error_mm": goal.error_mm})
    check()

    # collect
    t = time.time()
    n_total = int(round(cfg.sim_minutes * 60 * CollectConfig.hz))
    n_wiggle = int(round(cfg.wiggle_fraction * n_total))
    n_rollout = int(round(cfg.rollout_fraction * n_total))
    n_sweep = n_total - n_wiggle - n_rollout
    ccfg = CollectConfig(shuffle_appearance=True, shuffle_every=4,
                         wiggle_rub_power=cfg.wiggle_rub_power, wiggle_lift_to_move=cfg.wiggle_lift_to_move)
    data_dir = work / "data"
    if data_dir.exists() and any(data_dir.iterdir()):
        # A previous run's data would be trained on again (new episodes take free names
        # beside the old ones): keep it, out of the way.
        stale = work / f"data.old-{time.strftime('%Y%m%dT%H%M%S', time.gmtime())}"
        data_dir.rename(stale)
        prog("collect", 0, n_total, {"moved_previous_data": str(stale)})
    n_collect = n_sweep + n_wiggle
    # The paper's use: the goal is registered for this socket where it stands, so before and
    # after are measured at that socket pose (start pose, distractors, lights and table
    # re-drawn per trial). `eval_random_socket` adds an after-run with the socket moved to a
    # new random pose per trial, which the targeted data never showed.
    socket_pose = wc.socket_pose.copy()

    def evaluate(policy, stage, fixed=True):
        pred = PolicyPredictor(policy, seed=cfg.eval_seed)
        rows, trials = run_eval([spec], cfg.eval_trials, controller="c2f", predictor=pred, seed=cfg.eval_seed,
                                cancel=cancel, socket_pose=socket_pose if fixed else None,
                                on_trial=lambda name, k, s: prog(stage, k + 1, cfg.eval_trials, {"success": s["success"]}))
        return rows[0], trials

    rounds = max(1, int(cfg.rollout_rounds)) if n_rollout > 0 else 1
    r3 = {"samples": 0, "attempts": 0, "successes": 0}

    def rollouts(r: int, policy) -> None:
        """Round r's share of the rollout frames, by `policy` (the last round's model)."""
        want = (n_rollout * (r + 1)) // rounds - (n_rollout * r) // rounds
        if want <= 0:
            return
        done0 = r3["samples"]
        prog("rollouts", done0, n_rollout, {"round": r + 1, "rounds": rounds})
        # Attempt k of round r has trial seed 1000 * rs + k with rs >= ROLLOUT_SEED_BASE,
        # above every evaluation seed (1000 * eval_seed + t, eval_seed < the base, checked
        # in FinetuneConfig): no start pose and scene draw is trained on and then scored.
        rs = rollout_seed(cfg.seed, r)
        rr = collect_rollouts(wc, data_dir, want, goal, PolicyPredictor(policy, seed=rs),
                              seed=rs, cfg=ccfg, cancel=cancel,
                              rollout=RolloutConfig(controller="c2f", max_iters=cfg.rollout_max_iters),
                              progress=lambda d, tot, i: prog("rollouts", done0 + d, n_rollout,
                                                              {**i, "round": r + 1, "rounds": rounds}))
        for k in r3:
            r3[k] += rr[k]

    before = None
    first_rollouts_done = False
    if cfg.parallel_collect:
        # Sweep there; wiggle, round 1's rollouts (the init policy's) and the before-
        # evaluation here meanwhile. The wiggle then sees the registration's lights and
        # table rather than the sweep's last ones.
        bg = BackgroundSweep(spec, wc.cfg, cfg.seed, cfg.seed, socket_pose, data_dir, n_sweep, goal,
                             seed=cfg.seed, cfg=ccfg)
        try:
            r2 = collect_wiggle(wc, data_dir, n_wiggle, goal, seed=cfg.seed + 1, cfg=ccfg, cancel=cancel,
                                progress=lambda d, tot, i: prog("collect", bg.samples + d, n_collect, {}))
            check()
            rollouts(0, pol0)
            first_rollouts_done = True
            check()
            if not cfg.skip_before:
                te = time.time()
                before, _ = evaluate(pol0, "eval_before")
                times["eval_before_s"] = round(time.time() - te, 2)
                check()
            tw = time.time()
            r1 = bg.result(cancel=cancel, progress=lambda d, tot, i: prog("collect", d + r2["samples"], n_collect, {}))
            times["sweep_wait_s"] = round(time.time() - tw, 2)
        finally:
            bg.close()
        check()
        times["collect_s"] = round(time.time() - t - times.get("eval_before_s", 0.0), 2)
    else:
        r1 = collect_sweep(wc, data_dir, n_sweep, goal, seed=cfg.seed, cfg=ccfg, cancel=cancel,
                           progress=lambda d, tot, i: prog("collect", d, n_collect, {}))
        check()
        r2 = collect_wiggle(wc, data_dir, n_wiggle, goal, seed=cfg.seed + 1, cfg=ccfg, cancel=cancel,
                            progress=lambda d, tot, i: prog("collect", r1["samples"] + d, n_collect, {}))
        check()
        times["collect_s"] = round(time.time() - t, 2)
        if not cfg.skip_before:         # the same seeds as after
            te = time.time()
            before, _ = evaluate(pol0, "eval_before")
            times["eval_before_s"] = round(time.time() - te, 2)
            check()

    # rollouts + train, in rounds: round r collects its share of the rollout frames with
    # the policy of round r - 1 (the init policy first), then trains on everything so far.
    times["train_s"] = 0.0
    summary: dict = {}
    round_summaries: list[dict] = []
    policy_r, init_r = pol0, init_ckpt
    for r in range(rounds):
        if not (r == 0 and first_rollouts_done):
            t = time.time()
            rollouts(r, policy_r)
            times["collect_s"] = round(times["collect_s"] + time.time() - t, 2)
            check()
        t = time.time()
        ds = DeltaPoseDataset([data_dir])
        ds.preload()
        ds.extra_recipe = {"finetune_of": str(init_ckpt), "object": spec.name, "goal": goal.to_dict(),
                           "round": r + 1, "rounds": rounds}
        steps = (cfg.steps * (r + 1)) // rounds - (cfg.steps * r) // rounds
        last = r + 1 == rounds
        # No saves but each round's last (a fine-tune restarts, it does not resume), and a
        # validation only after the last round: neither changes the weights.
        tcfg = TrainConfig(steps=steps, batch=cfg.batch, lr=cfg.lr, warmup=min(50, steps // 10),
                           device=cfg.device, seed=cfg.seed, ckpt_every=0,
                           threads=cfg.threads, val_every=steps if last else 0, show_progress=False, resume=False,
                           yaw_weight=cfg.yaw_weight, freeze_stages=cfg.freeze_stages)
        done_steps = (cfg.steps * r) // rounds
        summary = train(tcfg, None, ds, out_ckpt, init_ckpt=init_r, cancel=cancel,
                        progress=lambda step, tot, loss, val: prog("train", done_steps + step, cfg.steps,
                                                                   {"loss": round(float(loss), 4), "round": r + 1,
                                                                    "rounds": rounds}))
        times["train_s"] = round(times["train_s"] + time.time() - t, 2)
        round_summaries.append({k: v for k, v in summary.items() if k != "val_history"})
        check()
        if r + 1 < rounds:
            policy_r, _ = load_checkpoint(out_ckpt)
            init_r = out_ckpt

    # eval after
    t = time.time()
    pol1, _ = load_checkpoint(out_ckpt)
    after, trials = evaluate(pol1, "eval_after")
    times["eval_after_s"] = round(time.time() - t, 2)
    # Wall time from registration on (as the stages' sum was before the overlap: with
    # parallel_collect the before-evaluation runs inside the collection, and collect_s is
    # that phase's wall time less it).
    times["total_s"] = round(time.time() - t_start, 2)
    after_random = None
    if cfg.eval_random_socket:
        check()
        after_random, _ = evaluate(pol1, "eval_random_socket", fixed=False)
    n_samples = r1["samples"] + r2["samples"] + r3["samples"]
    result = {"object": spec.name, "goal_error_mm": goal.error_mm, "samples": n_samples,
              "samples_by_kind": {"sweep": r1["samples"], "wiggle": r2["samples"], "rollout": r3["samples"]},
              "rollout_attempts": r3["attempts"], "rollout_successes": r3["successes"],
              "sim_minutes": round(n_samples / 15 / 60, 2),
              "socket_pose": [round(float(x), 5) for x in socket_pose],
              "before": before, "after": after, "after_random_socket": after_random,
              "stage_wall_s": times, "config": cfg.to_dict(),
              "init_ckpt": str(init_ckpt), "init_sha256": read_meta(init_ckpt)["weights_sha256"],
              # the sidecar's policy config too: the same weights with another sampler setting
              # (e.g. n_samples) evaluate differently, so a finished result is not theirs
              "init_config": read_meta(init_ckpt)["config"],
              "out_ckpt": str(out_ckpt), "workcell": wc.cfg.to_dict(), "code_version": code_version(),
              "source_sha256": source_digest(),
              "train": {**{k: v for k, v in summary.items() if k != "val_history"},
                        "steps_all_rounds": sum(x["steps_run"] for x in round_summaries),
                        "wall_s_all_rounds": round(sum(x["wall_s"] for x in round_summaries), 2),
                        # Each round splits its (grown) dataset afresh, so the last round's
                        # held-out blocks can hold frames an earlier round trained on.
                        "val_is_last_round": rounds > 1,
                        "rounds": round_summaries}}
    atomic_write_bytes(work / "finetune.json", json.dumps(result, indent=1, default=str).encode())
    return result
