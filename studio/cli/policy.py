"""`studio train`, `studio eval`, `studio finetune` and `studio collect rollouts`."""
from __future__ import annotations

import json
import sys
import time
from pathlib import Path

from studio.cli.common import (
    command_line,
    config_arg,
    die,
    expand,
    number,
    parse_range,
    progress_bar,
    resolve,
    run_units,
    write_json,
)


def _default_checkpoint() -> Path:
    from policy.checkpoint import DEFAULT_CHECKPOINT

    return DEFAULT_CHECKPOINT


def load_policy(path: str | None, device: str = "cpu"):
    """(policy, meta, path) of a checkpoint (default: the shipped generalist), or a clear error."""
    from policy.checkpoint import CheckpointError, load_checkpoint

    p = Path(path) if path else _default_checkpoint()
    try:
        pol, meta = load_checkpoint(p, device=device)
    except (CheckpointError, FileNotFoundError, ValueError) as e:
        die(f"cannot load checkpoint {p}: {e}")
    return pol, meta, p


def workers_check(a) -> None:
    """--workers / --ray-address: a clear error before anything starts."""
    from data.workers import check_workers

    try:
        check_workers(a.workers, a.ray_address)
    except ValueError as e:
        die(str(e))


def worker_flags(s) -> None:
    """--workers N and --ray-address ADDR (data.workers)."""
    s.add_argument("--workers", type=int, default=1,
                   help="Ray workers (1 = in this process, no Ray; default 1)")
    s.add_argument("--ray-address", default=None,
                   help="join this Ray cluster (auto | HOST:PORT | ray://HOST:PORT) instead of a local one")


def cli_device(spec: str) -> str:
    """--device auto|cpu|cuda[:i] -> a torch device string, or a clear error without CUDA."""
    import torch

    if spec == "auto":
        return "cuda" if torch.cuda.is_available() else "cpu"
    if spec.startswith("cuda") and not torch.cuda.is_available():
        die(f"--device {spec}: torch sees no CUDA device (torch {torch.__version__})")
    return spec


# ------------------------------------------------------------------ collect rollouts
def cmd_collect_rollouts(a) -> int:
    from policy.checkpoint import CheckpointError
    from policy.rollout_data import build_rollout_dataset

    workers_check(a)
    ckpt = Path(a.checkpoint) if a.checkpoint else _default_checkpoint()
    if not ckpt.exists():
        die(f"checkpoint {ckpt} not found")
    return run_units("rollouts", lambda cb, stop: build_rollout_dataset(
        ckpt, a.objects.split(","), a.out, scenes_per_object=a.scenes, samples_per_scene=a.samples, seed=a.seed,
        max_iters=a.max_iters, progress=cb, cancel=stop, workers=a.workers, address=a.ray_address),
        bad_input=(ValueError, NotADirectoryError, CheckpointError))


# -------------------------------------------------------------------------- train
def _launch_torchrun(a) -> int:
    """`studio train --nproc N ...` = `torchrun --standalone --nproc_per_node N -m studio.cli train ...`
    (one machine, rendezvous on loopback); the batch is checked before anything starts."""
    import os
    import subprocess

    from policy.train import check_world

    if a.nproc < 1:
        die(f"--nproc must be >= 1, got {a.nproc}")
    try:
        check_world(a.batch, a.nproc)
    except ValueError as e:
        die(str(e))
    argv = sys.argv[1:]
    rest, skip = [], False
    for x in argv:                       # drop --nproc N / --nproc=N
        if skip:
            skip = False
            continue
        if x == "--nproc":
            skip = True
            continue
        if x.startswith("--nproc="):
            continue
        rest.append(x)
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", f"--nproc_per_node={a.nproc}",
           "-m", "studio.cli", *rest]
    print("studio: " + " ".join(cmd[2:]), file=sys.stderr, flush=True)
    return subprocess.call(cmd, env=dict(os.environ, OMP_NUM_THREADS=os.environ.get("OMP_NUM_THREADS", "1")))


def cmd_train(a) -> int:
    import os

    from data.dataset import training_dataset
    from policy.augment import AugmentConfig
    from policy.model import PolicyConfig
    from policy.train import TrainConfig, check_world, train, world

    if a.nproc is not None and "LOCAL_RANK" not in os.environ:
        return _launch_torchrun(a)
    try:                                  # under torchrun: before the data is even read
        check_world(a.batch, world()[1])
    except ValueError as e:
        die(str(e))
    try:                                  # every setting checked before the data is read
        tcfg = TrainConfig(steps=a.steps, batch=a.batch, lr=a.lr, device=a.device, seed=a.seed,
                           ckpt_every=a.ckpt_every, val_every=a.val_every, ship_fp16=a.ship_fp16,
                           max_wall_s=a.max_wall_s, renormalize=False, threads=a.threads,
                           yaw_weight=a.yaw_weight, mask_round_yaw=not a.keep_round_yaw, precision=a.precision,
                           freeze_stages=a.freeze_stages)
    except ValueError as e:
        die(f"train: {e}")
    if a.device.startswith("cuda"):
        cli_device(a.device)
    kinds = a.kinds.split(",") if a.kinds else None
    try:
        ds, base = training_dataset(a.data, kinds, a.fraction, a.seed)
    except ValueError as e:
        die(str(e))
    if a.preload:
        base.preload(progress=True)
    pcfg = None
    if a.init is None:
        pcfg = PolicyConfig(head=a.head, width=a.width, image_size=a.image_size, pool=a.pool,
                            augment=AugmentConfig(color=not a.no_color_aug, shift_px=a.shift_px))
    try:
        summary = train(tcfg, pcfg, ds, a.out, init_ckpt=a.init)
    except (ValueError, RuntimeError) as e:
        die(str(e))
    if summary.get("rank", 0) == 0:
        print(json.dumps({k: v for k, v in summary.items() if k != "val_history"}, default=str))
    return 0


# --------------------------------------------------------------------------- eval
def cmd_eval(a) -> int:
    from data.workers import WorkerError, prestart, uses_ray

    workers_check(a)
    if not a.rrd:
        prestart(a.workers, a.ray_address)     # Ray comes up while torch loads
    from policy.evaluate import (
        EvalConfig,
        PredictorSpec,
        evaluate,
        evaluate_workers,
        markdown_table,
    )
    from policy.controller import c2f_overrides
    from policy.rollout import make_predictor

    if a.rrd and uses_ray(a.workers, a.ray_address):
        die("--rrd records in this process: use it with --workers 1 and no --ray-address")
    if a.rrd and Path(a.rrd).is_dir():
        die(f"--rrd {a.rrd} is a directory; give a file name ending in .rrd")
    specs = expand(a.objects)
    if a.clearance_mm is not None:
        number(a.clearance_mm, "--clearance-mm", 0.01, 5.0)
    offset = parse_range(a.offset_cm, "--offset-cm")
    dist = tuple(int(x) for x in parse_range(a.distractors, "--distractors")) if a.distractors else None
    try:
        cfg = EvalConfig(trials=a.trials, controller=a.controller, seed=a.seed, scenes=a.scenes, perturb=a.perturb,
                         offset_cm=offset, clearance_mm=a.clearance_mm, distractors=dist,
                         c2f=c2f_overrides(a.c2f))
    except ValueError as e:
        die(str(e))
    device = cli_device(a.device)
    predictor, ckpt = None, None
    if a.controller != "oracle":
        pol, _meta, ckpt = load_policy(a.checkpoint, device)
        pols = [pol] + [load_policy(p, device)[0] for p in a.ensemble]
        try:
            predictor = make_predictor(pols, a.samples, a.ddim_steps, a.aggregate, seed=a.seed)
        except ValueError as e:
            die(str(e))
    elif a.ensemble:
        die("--ensemble pools policy samples; the oracle controller has none")
    t0 = time.time()
    bar, cb = progress_bar(len(specs) * cfg.trials, "eval")
    n_done = [0]

    def on_trial(name, t, s):
        n_done[0] += 1
        cb(n_done[0], len(specs) * cfg.trials, {"object": name})
        print(f"{name} trial {t}: {'success' if s['success'] else 'fail'} in {s['steps']} steps, "
              f"proximity {s['proximity_mm']:.1f} mm", file=sys.stderr, flush=True)

    try:
        if uses_ray(a.workers, a.ray_address):
            pspec = (PredictorSpec(str(ckpt), a.samples, a.ddim_steps, device, a.aggregate, tuple(a.ensemble))
                     if ckpt else None)
            rows, trials = evaluate_workers(specs, pspec, cfg, workers=a.workers, address=a.ray_address,
                                            on_trial=on_trial, predictor=predictor)
        elif a.rrd:
            from policy.eval_recording import TrialRecorder

            rec = TrialRecorder(a.rrd)
            try:
                rows, trials = evaluate(specs, rec.wrap(predictor), cfg, workcell=rec.workcell(cfg, predictor),
                                        on_tick=rec.on_tick,
                                        on_trial=lambda n, t, s: (rec.on_trial(n, t, s), on_trial(n, t, s)))
            except BaseException:
                rec.abort()
                raise
            print(f"studio: rerun recording {rec.close()}", file=sys.stderr)
        else:
            rows, trials = evaluate(specs, predictor, cfg, on_trial=on_trial)
    except WorkerError as e:
        die(str(e), 1)
    finally:
        bar.close()
    out = {"objects": rows, "config": {
        "checkpoint": str(ckpt) if ckpt else None, "controller": a.controller, "trials": a.trials,
        "seed": a.seed, "scenes": a.scenes, "perturb": a.perturb, "offset_cm": list(offset),
        "clearance_mm": a.clearance_mm, "distractors": list(dist) if dist else None, "ddim_steps": a.ddim_steps,
        "n_samples": a.samples, "ensemble": list(a.ensemble), "aggregate": predictor.aggregate if predictor is not None else None, "c2f": cfg.c2f, "workers": a.workers, "ray_address": a.ray_address, "device": device,
        "command": command_line(), "wall_s": round(time.time() - t0, 1)},
        "trials": trials}
    print(markdown_table(rows))
    if a.json:
        write_json(a.json, out)
    return 0


# ----------------------------------------------------------------------- finetune
def cmd_finetune(a) -> int:
    from policy.finetune import FinetuneConfig, finetune

    spec = resolve(a.object)
    cli_device(a.device)        # --device cuda without a GPU: say so before collecting anything
    init = Path(a.init) if a.init else _default_checkpoint()
    if not init.exists():
        die(f"init checkpoint {init} not found")
    number(a.sim_minutes, "--sim-minutes", 0.05, 600.0)
    number(a.lr, "--lr", 1e-7, 1.0)
    work = Path(a.work_dir or (Path(a.out).parent / f"finetune_{spec.name}"))
    try:
        cfg = FinetuneConfig(steps=a.steps, lr=a.lr, eval_trials=a.eval_trials, seed=a.seed, device=a.device,
                             sim_minutes=a.sim_minutes, skip_before=a.skip_before, yaw_weight=a.yaw_weight,
                             rollout_fraction=a.rollout_fraction, rollout_rounds=a.rollout_rounds,
                             freeze_stages=a.freeze_stages, parallel_collect=a.parallel_collect)
    except ValueError as e:
        die(f"finetune: {e}")
    last = {"stage": None}

    def prog(stage, done, total, info):
        if stage != last["stage"]:
            last["stage"] = stage
            print(f"finetune: stage {stage}", file=sys.stderr, flush=True)
        if stage in ("eval_before", "eval_after") and info:
            print(f"  {stage} trial {done}/{total}: {'success' if info.get('success') else 'fail'}",
                  file=sys.stderr, flush=True)

    res = finetune(spec, init, a.out, work, cfg, progress=prog)
    b, f = res["before"], res["after"]
    print(f"| object | zero-shot | fine-tuned |\n|---|---|---|\n| {spec.name} | "
          f"{(str(b['successes']) + '/' + str(b['trials'])) if b else 'skipped'} | {f['successes']}/{f['trials']} |")
    print("stage wall times (s): " + ", ".join(f"{k} {v}" for k, v in res["stage_wall_s"].items()))
    if a.json:
        write_json(a.json, res)
    print(json.dumps({"object": spec.name, "before": b and b["successes"], "after": f["successes"],
                      "trials": f["trials"], "stage_wall_s": res["stage_wall_s"]}))
    return 0


#: the top-level commands register() adds (studio.cli registers only the modules a command needs)
COMMANDS = ('collect', 'finetune', 'train', 'eval')
#: of the shared `collect` group only `rollouts` is this module's: `studio collect sweep` skips torch
SUBCOMMANDS = {'collect': ('rollouts',)}


def register(sub, groups) -> None:
    from policy.checkpoint import DEFAULT_CHECKPOINT
    from policy.evaluate import SCENE_MODES, EvalConfig
    from policy.finetune import FinetuneConfig
    from policy.model import AGGREGATES, PolicyConfig
    from policy.rollout import CONTROLLERS
    from policy.train import TrainConfig

    shipped = DEFAULT_CHECKPOINT.relative_to(DEFAULT_CHECKPOINT.parents[1])
    devices = ["auto", "cpu", "cuda"]

    s = sub.add_parser("finetune", help="register goal, collect ~4 sim minutes, fine-tune, evaluate")
    s.add_argument("--object", required=True)
    s.add_argument("--init", default=None, help=f"default: {shipped}")
    s.add_argument("--out", required=True)
    s.add_argument("--work-dir", default=None)
    config_arg(s, FinetuneConfig, "steps")
    config_arg(s, FinetuneConfig, "lr")
    config_arg(s, FinetuneConfig, "eval_trials", "evaluation trials before and after", flag="--trials")
    config_arg(s, FinetuneConfig, "sim_minutes", "simulated minutes of targeted data at 15 Hz")
    config_arg(s, FinetuneConfig, "rollout_fraction",
               "share of the data taken from the policy's own attempts (0 = sweep + wiggle only)")
    config_arg(s, FinetuneConfig, "rollout_rounds",
               "DAgger rounds: each collects rollouts with the last round's model, then trains")
    config_arg(s, FinetuneConfig, "yaw_weight", "weight of the Δψ loss term")
    config_arg(s, FinetuneConfig, "freeze_stages",
               "keep the first K encoder stages (stem, layer1, ...) as the init checkpoint has them")
    config_arg(s, FinetuneConfig, "skip_before", "skip the zero-shot evaluation before fine-tuning")
    config_arg(s, FinetuneConfig, "parallel_collect",
               "collect the sweep in a second process beside the wiggle, the first rollouts and the "
               "before-evaluation (faster; see docs/SCALE.md for its after-table)")
    config_arg(s, FinetuneConfig, "seed")
    config_arg(s, FinetuneConfig, "device", choices=devices)
    s.add_argument("--json", default=None)
    s.set_defaults(fn=cmd_finetune)

    col = groups.get("collect", "collect labelled episodes")
    s = col.add_parser("rollouts", help="the policy's own c2f attempts, labelled from the registered goal "
                                        "(resumable)")
    s.add_argument("--checkpoint", default=None, help=f"default: {shipped}")
    s.add_argument("--objects", default="train", help="names/paths, or 'train' / 'heldout'")
    s.add_argument("--scenes", type=int, default=2, help="randomised scenes (socket poses) per object")
    s.add_argument("--samples", type=int, default=300, help="frames per scene (15 Hz of simulated time)")
    s.add_argument("--max-iters", type=int, default=20, help="controller iterations per attempt")
    s.add_argument("--seed", type=int, default=0)
    s.add_argument("--out", required=True)
    worker_flags(s)
    s.set_defaults(fn=cmd_collect_rollouts)

    s = sub.add_parser("train", help="train (or fine-tune with --init) the Δp policy")
    s.add_argument("--data", nargs="+", required=True)
    s.add_argument("--out", required=True, help="checkpoint path (.safetensors + .json sidecar)")
    s.add_argument("--init", default=None, help="fine-tune from this checkpoint")
    for name in ("steps", "batch", "lr", "seed"):
        config_arg(s, TrainConfig, name)
    config_arg(s, TrainConfig, "device", choices=devices)
    config_arg(s, PolicyConfig, "head", choices=["diffusion", "mse"])
    s.add_argument("--width", type=int, default=32, help="ResNet18 base width (64 = standard; default 32)")
    config_arg(s, PolicyConfig, "pool", "encoder output: the flattened 3x3 map (spatial) or a global average",
               choices=["spatial", "avg"])
    config_arg(s, PolicyConfig, "image_size")
    s.add_argument("--no-color-aug", action="store_true")
    config_arg(s, TrainConfig, "yaw_weight", "weight of the Δψ loss term relative to x, y, z")
    config_arg(s, TrainConfig, "freeze_stages",
               "keep the first K encoder stages (stem, layer1, ...) as --init has them (0 = train all)")
    s.add_argument("--keep-round-yaw", action="store_true",
                   help="train on the Δψ label (0) of round pairs too (default: that term is dropped)")
    s.add_argument("--shift-px", type=int, default=2)
    s.add_argument("--kinds", default=None, help="only these episode kinds, e.g. sweep")
    s.add_argument("--fraction", type=float, default=1.0, help="use this fraction of the episodes")
    s.add_argument("--preload", action="store_true", help="decode all images into memory first")
    config_arg(s, TrainConfig, "ckpt_every")
    config_arg(s, TrainConfig, "val_every")
    config_arg(s, TrainConfig, "max_wall_s", "stop (and save) after this long; 0 = no limit")
    config_arg(s, TrainConfig, "ship_fp16", "ship fp16 weights", flag="--fp16")
    config_arg(s, TrainConfig, "precision", "encoder arithmetic: auto = bf16 autocast on CUDA and on CPUs with AMX-BF16 / "
               "AVX512-BF16 (with channels_last), fp32 on other CPUs; bf16 / fp32 force it",
               choices=["auto", "fp32", "bf16"])
    s.add_argument("--nproc", type=int, default=None,
                   help="data-parallel processes on this machine (launches torchrun; the batch is split "
                        "across them). Or run `torchrun --nproc_per_node N -m studio.cli train ...` yourself")
    config_arg(s, TrainConfig, "threads",
               "torch CPU threads (0 = all cores; 1 when other work shares the cores: "
               "oversubscribed OpenMP threads stall each other)")
    s.set_defaults(fn=cmd_train)

    s = sub.add_parser("eval", help="evaluate insertion (SPEC §7)")
    s.add_argument("--checkpoint", default=None, help=f"default: {shipped}")
    s.add_argument("--objects", required=True, help="heldout | train | NAME_OR_PATH[,...]")
    config_arg(s, EvalConfig, "trials")
    config_arg(s, EvalConfig, "controller", choices=list(CONTROLLERS))
    config_arg(s, EvalConfig, "scenes", "per-object: each (object, trial) its own scene; paired: every "
                                        "object the same scenes", choices=list(SCENE_MODES))
    config_arg(s, EvalConfig, "perturb", "move socket and distractors once")
    s.add_argument("--offset-cm", default="-".join(f"{x:g}" for x in EvalConfig.offset_cm),
                   help="start offset from the goal, LO-HI cm")
    config_arg(s, EvalConfig, "seed")
    s.add_argument("--ddim-steps", type=int, default=None)
    s.add_argument("--samples", type=int, default=None, help="diffusion samples per tick")
    s.add_argument("--aggregate", default=None, choices=list(AGGREGATES),
                   help="how the samples become one Δp (default: the checkpoint's)")
    s.add_argument("--ensemble", action="append", default=[], metavar="CKPT",
                   help="also sample this checkpoint each tick and pool its samples with --checkpoint's "
                        "(same wrist views); repeatable")
    config_arg(s, EvalConfig, "clearance_mm", type=float)
    s.add_argument("--distractors", default=None, help="LO-HI distractor count")
    s.add_argument("--c2f", action="append", default=[], metavar="KEY=VALUE",
                   help="override a coarse-to-fine controller parameter (policy.controller.C2FParams, SI "
                        "units), e.g. --c2f noise_m=0.001; repeatable")
    s.add_argument("--device", default="cpu", choices=devices, help="torch device of the policy (default: cpu)")
    worker_flags(s)
    s.add_argument("--json", default=None)
    s.add_argument("--rrd", default=None, help="also record every trial (views, transforms, Δp, phase, "
                                               "samples) into this rerun .rrd file")
    s.set_defaults(fn=cmd_eval)
