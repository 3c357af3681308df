"""`studio collect dataset`, `studio train`, `studio eval`, `studio finetune`."""
from __future__ import annotations

import json
import sys
import time
from pathlib import Path

from studio.cli_more import _progress_bar

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_CHECKPOINT = ROOT / "checkpoints" / "generalist.safetensors"


def _parse_range(s: str, what: str) -> tuple[float, float]:
    from studio.cli import _die

    try:
        lo, hi = (float(x) for x in s.split("-", 1))
    except ValueError:
        _die(f"{what} must look like LO-HI (e.g. 3-6), got {s!r}")
    if not 0 <= lo <= hi:
        _die(f"{what}: need 0 <= LO <= HI, got {s!r}")
    return lo, hi


# ------------------------------------------------------------------ collect dataset
def cmd_collect_dataset(a) -> int:
    from data.recipes import Recipe, build
    from studio.cli import _die

    cam = {}
    if a.fov is not None:
        if not 20.0 <= a.fov <= 120.0:
            _die(f"--fov must be in [20, 120] degrees, got {a.fov}")
        cam["cam_fovy_deg"] = a.fov
    if a.msaa is not None:
        if a.msaa < 0:
            _die(f"--msaa must be >= 0, got {a.msaa}")
        cam["cam_offsamples"] = a.msaa
    if not 0.25 <= a.wiggle_rub_power <= 4.0:
        _die(f"--wiggle-rub-power must be within 0.25..4, got {a.wiggle_rub_power}")
    r = Recipe(objects=a.objects.split(","), scenes_per_object=a.scenes, sweep_per_scene=a.sweep,
               wiggle_per_scene=a.wiggle, seed=a.seed, image_size=a.size, hz=a.hz,
               wiggle_rub_power=a.wiggle_rub_power, wiggle_lift_to_move=a.wiggle_lift_to_move, **cam)
    total = 1  # set on first callback
    bar, cb = _progress_bar(total, "dataset")

    def prog(done, tot, info):
        bar.total = tot
        cb(done, tot, info)

    try:
        res = build(r, a.out, progress=prog)
    finally:
        bar.close()
    print(json.dumps(res))
    return 0 if not res["failures"] else 1


def cmd_collect_rollouts(a) -> int:
    from policy.checkpoint import CheckpointError
    from policy.rollout_data import build_rollout_dataset
    from studio.cli import _die

    ckpt = Path(a.checkpoint) if a.checkpoint else DEFAULT_CHECKPOINT
    if not ckpt.exists():
        _die(f"checkpoint {ckpt} not found")
    bar, cb = _progress_bar(1, "rollouts")

    def prog(done, tot, info):
        bar.total = tot
        cb(done, tot, info)

    try:
        res = build_rollout_dataset(ckpt, a.objects.split(","), a.out, scenes_per_object=a.scenes,
                                    samples_per_scene=a.samples, seed=a.seed, max_iters=a.max_iters,
                                    progress=prog)
    except (ValueError, NotADirectoryError, CheckpointError) as e:
        _die(str(e))
    finally:
        bar.close()
    print(json.dumps(res))
    return 0 if not res["failures"] else 1


# -------------------------------------------------------------------------- train
def _dataset(dirs, kinds=None, fraction=1.0, seed=0):
    import numpy as np
    from torch.utils.data import Subset

    from data.dataset import DeltaPoseDataset
    from studio.cli import _die

    for d in dirs:
        if not Path(d).is_dir():
            _die(f"dataset path {d} is not a directory")
    flt = (lambda row: row.kind in kinds) if kinds else None
    try:
        ds = DeltaPoseDataset(dirs, filter=flt)
    except ValueError as e:
        _die(str(e))
    if len(ds) == 0:
        _die(f"no samples in {', '.join(map(str, dirs))}" + (f" of kind {kinds}" if kinds else ""))
    if fraction < 1.0:
        # Whole episodes, so a fraction means less collection, not thinner episodes.
        rng = np.random.default_rng(seed)
        eps = rng.permutation(len(ds.episodes))
        keep, n = [], 0
        target = fraction * len(ds)
        for e in eps:
            if n >= target:
                break
            keep.append(e)
            n += int((ds.episode_of == e).sum())
        idx = np.nonzero(np.isin(ds.episode_of, keep))[0]
        sub = Subset(ds, idx.tolist())
        sub.all_delta_p = lambda: ds.all_delta_p()[idx]
        sub.recipe = {**ds.recipe, "fraction": fraction, "samples": int(len(idx))}
        return sub, ds
    return ds, ds


def cmd_train(a) -> int:
    from policy.augment import AugmentConfig
    from policy.model import PolicyConfig
    from policy.train import TrainConfig, train
    from studio.cli import _die

    kinds = a.kinds.split(",") if a.kinds else None
    ds, base = _dataset(a.data, kinds, a.fraction, a.seed)
    if a.preload:
        base.preload(progress=True)
    pcfg = None
    if a.init is None:
        pcfg = PolicyConfig(head=a.head, width=a.width, image_size=a.image_size, pool=a.pool,
                            augment=AugmentConfig(color=not a.no_color_aug, shift_px=a.shift_px))
    tcfg = TrainConfig(steps=a.steps, batch=a.batch, lr=a.lr, device=a.device, seed=a.seed,
                       ckpt_every=a.ckpt_every, val_every=a.val_every, ship_fp16=a.fp16,
                       max_wall_s=a.max_wall_s, renormalize=False, threads=a.threads,
                       yaw_weight=a.yaw_weight, mask_round_yaw=not a.keep_round_yaw)
    try:
        summary = train(tcfg, pcfg, ds, a.out, init_ckpt=a.init)
    except (ValueError, RuntimeError) as e:
        _die(str(e))
    print(json.dumps({k: v for k, v in summary.items() if k != "val_history"}, default=str))
    return 0


# --------------------------------------------------------------------------- eval
def load_policy(path: str | None):
    from policy.checkpoint import CheckpointError, load_checkpoint
    from studio.cli import _die

    p = Path(path) if path else DEFAULT_CHECKPOINT
    try:
        pol, meta = load_checkpoint(p)
    except (CheckpointError, FileNotFoundError, ValueError) as e:
        _die(f"cannot load checkpoint {p}: {e}")
    return pol, meta, p


def run_eval(specs, n_trials, *, controller, predictor, seed, perturb=False, offset_cm=(3.0, 6.0),
             clearance_mm=None, distractors=None, on_trial=None, cancel=None, c2f_overrides=None,
             socket_pose=None):
    """Evaluate objects x trials with fixed seeds; the same seeds for every controller.

    socket_pose: (4,) world x, y, z, yaw to keep the socket at in every trial (the
    registered socket of a fine-tuning run); None draws a new socket pose per trial.
    The workcell's wrist cameras are the ones the predictor's policy was trained on (its
    `camera`); the oracle, which sees no image, gets the default cameras."""
    from dataclasses import replace

    import numpy as np

    from policy.controller import C2FParams
    from policy.rollout import InsertionRollout, RolloutConfig
    from sim.scene import WorkcellConfig
    from sim.workcell import Workcell

    rows, trials = [], []
    c2f = replace(C2FParams(), **(c2f_overrides or {}))
    camera = dict(getattr(predictor, "camera", None) or {})
    for spec in specs:
        kw = dict(camera)
        if distractors is not None:
            kw["distractors"] = distractors
        wc = Workcell(spec, WorkcellConfig(clearance_mm=clearance_mm, **kw), seed=seed)
        if socket_pose is not None:
            wc.set_socket_pose(np.asarray(socket_pose, dtype=np.float64))
        res = []
        for t in range(n_trials):
            if cancel is not None and cancel.is_set():
                break
            trial_seed = seed * 1000 + t
            ro = InsertionRollout(wc, predictor, RolloutConfig(controller=controller, c2f=c2f, perturb=perturb,
                                                               offset_cm=offset_cm,
                                                               fixed_socket=socket_pose is not None),
                                  seed=trial_seed)
            s = ro.run()
            s["object"] = spec.name
            res.append(s)
            trials.append(s)
            if on_trial is not None:
                on_trial(spec.name, t, s)
        n = len(res)
        rows.append({"object": spec.name, "split": spec.split, "trials": n,
                     "successes": sum(r["success"] for r in res),
                     "within_1cm": sum(r["proximity_mm"] < 10.0 for r in res),
                     "within_5mm": sum(r["proximity_mm"] < 5.0 for r in res),
                     "mean_steps": round(sum(r["steps"] for r in res) / max(n, 1), 2),
                     "mean_sim_time_s": round(sum(r["sim_time_s"] for r in res) / max(n, 1), 2),
                     "clearance_mm": wc.spec.socket.clearance_mm,
                     "camera": wc.cfg.camera()})
    return rows, trials


def markdown_table(rows) -> str:
    out = ["| object | split | success | < 1 cm | < 5 mm | mean steps |", "|---|---|---|---|---|---|"]
    for r in rows:
        out.append(f"| {r['object']} | {r['split']} | {r['successes']}/{r['trials']} | {r['within_1cm']}/{r['trials']} "
                   f"| {r['within_5mm']}/{r['trials']} | {r['mean_steps']} |")
    tot = sum(r["successes"] for r in rows)
    n = sum(r["trials"] for r in rows)
    out.append(f"| **total** | | {tot}/{n} | | | |")
    return "\n".join(out)


def cmd_eval(a) -> int:
    from data.recipes import expand_objects
    from policy.rollout import PolicyPredictor
    from sim.objects import ObjectFileError
    from studio.cli import _die

    try:
        specs = expand_objects(a.objects.split(","))
    except ObjectFileError as e:
        _die(str(e))
    if a.trials < 1:
        _die("--trials must be >= 1")
    predictor, ckpt = None, None
    if a.controller != "oracle":
        pol, meta, ckpt = load_policy(a.checkpoint)
        predictor = PolicyPredictor(pol, n_samples=a.samples, ddim_steps=a.ddim_steps, seed=a.seed)
    offset = _parse_range(a.offset_cm, "--offset-cm")
    dist = tuple(int(x) for x in _parse_range(a.distractors, "--distractors")) if a.distractors else None
    t0 = time.time()

    def on_trial(name, t, s):
        print(f"{name} trial {t}: {'success' if s['success'] else 'fail'} in {s['steps']} steps, "
              f"proximity {s['proximity_mm']:.1f} mm", file=sys.stderr, flush=True)

    rows, trials = run_eval(specs, a.trials, controller=a.controller, predictor=predictor, seed=a.seed,
                            perturb=a.perturb, offset_cm=offset, clearance_mm=a.clearance_mm,
                            distractors=dist, on_trial=on_trial)
    out = {"objects": rows, "config": {
        "checkpoint": str(ckpt) if ckpt else None, "controller": a.controller, "trials": a.trials,
        "seed": a.seed, "perturb": a.perturb, "offset_cm": list(offset), "clearance_mm": a.clearance_mm,
        "distractors": list(dist) if dist else None, "ddim_steps": a.ddim_steps, "n_samples": a.samples,
        "command": " ".join(["studio", *sys.argv[1:]]), "wall_s": round(time.time() - t0, 1)},
        "trials": trials}
    print(markdown_table(rows))
    if a.json:
        Path(a.json).parent.mkdir(parents=True, exist_ok=True)
        tmp = Path(a.json).with_suffix(".json.tmp")
        tmp.write_text(json.dumps(out, indent=1))
        tmp.replace(a.json)
    return 0


def cmd_finetune(a) -> int:
    from policy.finetune import FinetuneConfig, finetune
    from studio.cli import _die, _resolve

    spec = _resolve(a.object)
    init = Path(a.init) if a.init else DEFAULT_CHECKPOINT
    if not Path(str(init)).exists():
        _die(f"init checkpoint {init} not found")
    work = Path(a.work_dir or (Path(a.out).parent / f"finetune_{spec.name}"))
    try:
        cfg = FinetuneConfig(steps=a.steps, lr=a.lr, eval_trials=a.trials, seed=a.seed, device=a.device,
                             sim_minutes=a.sim_minutes, skip_before=a.skip_before, yaw_weight=a.yaw_weight,
                             rollout_fraction=a.rollout_fraction, rollout_rounds=a.rollout_rounds)
    except ValueError as e:
        _die(f"finetune: {e}")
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
        Path(a.json).parent.mkdir(parents=True, exist_ok=True)
        Path(a.json).write_text(json.dumps(res, indent=1, default=str))
    print(json.dumps({"object": spec.name, "before": b and b["successes"], "after": f["successes"],
                      "trials": f["trials"], "stage_wall_s": res["stage_wall_s"]}))
    return 0


def add_commands(sub, collect_sub) -> None:
    from policy.finetune import FinetuneConfig

    s = sub.add_parser("finetune", help="register goal, collect ~4 sim minutes, fine-tune, evaluate")
    s.add_argument("--object", required=True)
    s.add_argument("--init", default=None, help=f"default: {DEFAULT_CHECKPOINT.relative_to(ROOT)}")
    s.add_argument("--out", required=True)
    s.add_argument("--work-dir", default=None)
    s.add_argument("--steps", type=int, default=FinetuneConfig.steps)
    s.add_argument("--lr", type=float, default=FinetuneConfig.lr)
    s.add_argument("--trials", type=int, default=10)
    s.add_argument("--sim-minutes", type=float, default=4.0)
    s.add_argument("--rollout-fraction", type=float, default=FinetuneConfig.rollout_fraction,
                   help="share of the data taken from the policy's own attempts (0 = sweep + wiggle only)")
    s.add_argument("--rollout-rounds", type=int, default=FinetuneConfig.rollout_rounds,
                   help="DAgger rounds: each collects rollouts with the last round's model, then trains")
    s.add_argument("--yaw-weight", type=float, default=FinetuneConfig.yaw_weight, help="weight of the Δψ loss term")
    s.add_argument("--skip-before", action="store_true")
    s.add_argument("--seed", type=int, default=0)
    s.add_argument("--device", default="auto", choices=["auto", "cpu", "cuda"])
    s.add_argument("--json", default=None)
    s.set_defaults(fn=cmd_finetune)

    s = collect_sub.add_parser("rollouts", help="the policy's own c2f attempts, labelled from the registered goal "
                                                "(resumable)")
    s.add_argument("--checkpoint", default=None, help=f"default: {DEFAULT_CHECKPOINT.relative_to(ROOT)}")
    s.add_argument("--objects", default="train", help="names/paths, or 'train' / 'heldout'")
    s.add_argument("--scenes", type=int, default=2, help="randomised scenes (socket poses) per object")
    s.add_argument("--samples", type=int, default=300, help="frames per scene (15 Hz of simulated time)")
    s.add_argument("--max-iters", type=int, default=20, help="controller iterations per attempt")
    s.add_argument("--seed", type=int, default=0)
    s.add_argument("--out", required=True)
    s.set_defaults(fn=cmd_collect_rollouts)

    s = collect_sub.add_parser("dataset", help="a whole dataset from a recipe (resumable)")
    s.add_argument("--objects", default="train", help="names/paths, or 'train' / 'heldout'")
    s.add_argument("--scenes", type=int, default=4, help="randomised scenes per object")
    s.add_argument("--sweep", type=int, default=1000, help="sweep samples per scene")
    s.add_argument("--wiggle", type=int, default=250, help="wiggle samples per scene")
    s.add_argument("--out", required=True)
    s.add_argument("--seed", type=int, default=0)
    s.add_argument("--size", type=int, default=96)
    s.add_argument("--hz", type=float, default=15.0)
    s.add_argument("--fov", type=float, default=None, help="wrist camera vertical fov (deg; default: the workcell's)")
    s.add_argument("--msaa", type=int, default=None,
                   help="multisample anti-aliasing samples (0 = off; default: the workcell's)")
    s.add_argument("--wiggle-rub-power", type=float, default=2.0,
                   help="rubbing gestures aim at 9 mm * u**P off the hole (2: mostly within 2 mm; "
                        "1: evenly out to 9 mm, more top-face frames)")
    s.add_argument("--wiggle-lift-to-move", action="store_true",
                   help="the scripted operator lifts the plug over the top face before a gesture "
                        "aimed off the hole (else a plug in the hole stays in it)")
    s.set_defaults(fn=cmd_collect_dataset)

    s = sub.add_parser("train", help="train (or fine-tune with --init) the Δp policy")
    s.add_argument("--data", nargs="+", required=True)
    s.add_argument("--out", required=True, help="checkpoint path (.safetensors + .json sidecar)")
    s.add_argument("--init", default=None, help="fine-tune from this checkpoint")
    s.add_argument("--steps", type=int, default=2000)
    s.add_argument("--batch", type=int, default=32)
    s.add_argument("--lr", type=float, default=3e-4)
    s.add_argument("--device", default="auto", choices=["auto", "cpu", "cuda"])
    s.add_argument("--seed", type=int, default=0)
    s.add_argument("--head", default="diffusion", choices=["diffusion", "mse"])
    s.add_argument("--width", type=int, default=32, help="ResNet18 base width (64 = standard)")
    s.add_argument("--pool", default="spatial", choices=["spatial", "avg"],
                   help="encoder output: the flattened 3x3 map (default) or a global average")
    s.add_argument("--image-size", type=int, default=96)
    s.add_argument("--no-color-aug", action="store_true")
    s.add_argument("--yaw-weight", type=float, default=1.0,
                   help="weight of the Δψ loss term relative to x, y, z (default 1)")
    s.add_argument("--keep-round-yaw", action="store_true",
                   help="train on the Δψ label (0) of round pairs too (default: that term is dropped)")
    s.add_argument("--shift-px", type=int, default=2)
    s.add_argument("--kinds", default=None, help="only these episode kinds, e.g. sweep")
    s.add_argument("--fraction", type=float, default=1.0, help="use this fraction of the episodes")
    s.add_argument("--preload", action="store_true", help="decode all images into memory first")
    s.add_argument("--ckpt-every", type=int, default=250)
    s.add_argument("--val-every", type=int, default=500)
    s.add_argument("--max-wall-s", type=float, default=0.0, help="stop (and save) after this long")
    s.add_argument("--fp16", action="store_true", help="ship fp16 weights")
    s.add_argument("--threads", type=int, default=0,
                   help="torch CPU threads (0 = all cores; 1 when other work shares the cores: "
                        "oversubscribed OpenMP threads stall each other)")
    s.set_defaults(fn=cmd_train)

    s = sub.add_parser("eval", help="evaluate insertion (SPEC §7)")
    s.add_argument("--checkpoint", default=None, help=f"default: {DEFAULT_CHECKPOINT.relative_to(ROOT)}")
    s.add_argument("--objects", required=True, help="heldout | train | NAME_OR_PATH[,...]")
    s.add_argument("--trials", type=int, default=10)
    s.add_argument("--controller", default="c2f", choices=["c2f", "direct", "oracle"])
    s.add_argument("--perturb", action="store_true", help="move socket and distractors once")
    s.add_argument("--offset-cm", default="3-6")
    s.add_argument("--seed", type=int, default=0)
    s.add_argument("--ddim-steps", type=int, default=None)
    s.add_argument("--samples", type=int, default=None, help="diffusion samples per tick")
    s.add_argument("--clearance-mm", type=float, default=None)
    s.add_argument("--distractors", default=None, help="LO-HI distractor count")
    s.add_argument("--json", default=None)
    s.set_defaults(fn=cmd_eval)
