"""`studio experiment NAME`: the paper's tables, reproduced in the workcell with fixed
seeds. Each writes `results/experiments/NAME.json` (the `studio eval` shape, with one
entry per variant under "variants"), `NAME.md` and `NAME.png`.

Eval-only experiments reuse one checkpoint; the ablations that need their own training
run train at a stated smaller scale (`--steps`), which the JSON records.
"""
from __future__ import annotations

import json
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "results" / "experiments"


@dataclass
class Variant:
    label: str
    controller: str = "c2f"
    objects: str = "heldout"
    perturb: bool = False
    offset_cm: tuple[float, float] = (3.0, 6.0)
    clearance_mm: float | None = None
    distractors: tuple[int, int] | None = None
    ddim_steps: int | None = None
    checkpoint: str | None = None         # None: the shipped generalist
    train: dict | None = None             # train a checkpoint first (ablations)
    c2f: dict | None = None               # C2FParams overrides (variants beyond the paper)


@dataclass
class Experiment:
    name: str
    title: str
    variants: list[Variant]
    trials: int = 10
    seed: int = 0
    notes: str = ""


PAPER_ABLATION_OBJECTS = "type-c,ethernet,stick"

EXPERIMENTS: dict[str, Experiment] = {e.name: e for e in [
    Experiment("zero_shot", "Zero-shot on the 15 held-out objects: c2f vs pose oracle vs direct (Tables I, II)",
               [Variant("c2f"), Variant("oracle", controller="oracle"), Variant("direct", controller="direct")]),
    Experiment("perturbation", "Socket and distractors moved 1-3 cm once during execution (perturbation table)",
               [Variant("c2f, perturbed", objects="rectangle,ethernet,type-c", perturb=True)], trials=5),
    Experiment("extreme_offset", "10 cm start offset (paper: HDMI, 3/5)",
               [Variant("c2f, 10 cm", objects="hdmi", offset_cm=(10.0, 10.0))], trials=5),
    Experiment("ddim_steps", "DDIM steps 1, 5, 10, 50 (Fig. 5)",
               [Variant(f"DDIM-{k}", objects=PAPER_ABLATION_OBJECTS, ddim_steps=k) for k in (1, 5, 10, 50)]),
    Experiment("controller_ablation", "Direct motion instead of c2f (Fig. 5)",
               [Variant("c2f", objects=PAPER_ABLATION_OBJECTS),
                Variant("direct", objects=PAPER_ABLATION_OBJECTS, controller="direct")]),
    Experiment("clearance", "Success against clearance 1.0, 0.5, 0.2, 0.1 mm (beyond the paper)",
               [Variant(f"{c} mm", objects="rectangle,round-1,type-c,key", clearance_mm=c) for c in (1.0, 0.5, 0.2, 0.1)]),
    Experiment("distractors", "Success against the number of distractors (beyond the paper)",
               [Variant(f"{n} distractors", objects="rectangle,round-1,type-c,key", distractors=(n, n)) for n in (0, 4, 8)]),
    Experiment("yaw_wiggle", "Beyond the paper: a phase-3 yaw wiggle for a policy whose yaw is weak",
               [Variant("c2f (paper)", objects=PAPER_ABLATION_OBJECTS + ",rectangle,key"),
                Variant("c2f + yaw wiggle ±10°", objects=PAPER_ABLATION_OBJECTS + ",rectangle,key",
                        c2f={"yaw_noise_rad": 0.1745}),
                Variant("c2f + yaw wiggle ±20°", objects=PAPER_ABLATION_OBJECTS + ",rectangle,key",
                        c2f={"yaw_noise_rad": 0.349})]),
    Experiment("data_ablation", "Training data: sweep-only, wiggle-only, 12 / 50 / 100 % (Fig. 5, Table IV, Fig. 6)",
               [Variant("sweep only", objects=PAPER_ABLATION_OBJECTS, train={"kinds": "sweep"}),
                Variant("wiggle only", objects=PAPER_ABLATION_OBJECTS, train={"kinds": "wiggle"}),
                Variant("12 %", objects=PAPER_ABLATION_OBJECTS, train={"fraction": 0.12}),
                Variant("50 %", objects=PAPER_ABLATION_OBJECTS, train={"fraction": 0.5}),
                Variant("100 %", objects=PAPER_ABLATION_OBJECTS, train={})]),
    Experiment("model_ablation", "No colour augmentation; MSE head vs diffusion head (Fig. 5)",
               [Variant("diffusion (reference)", objects=PAPER_ABLATION_OBJECTS, train={}),
                Variant("no colour aug", objects=PAPER_ABLATION_OBJECTS, train={"no_color_aug": True}),
                Variant("MSE head", objects=PAPER_ABLATION_OBJECTS, train={"head": "mse"})]),
]}


def _train_variant(v: Variant, data: str, steps: int, workdir: Path) -> str:
    """Train an ablation checkpoint (resumable; reused when already finished)."""
    from data.dataset import training_dataset
    from policy.augment import AugmentConfig
    from policy.model import PolicyConfig
    from policy.train import TrainConfig, train

    tag = "_".join(f"{k}-{val}" for k, val in sorted(v.train.items())) or "reference"
    ck = workdir / Path(data).name / f"{tag}_{steps}.safetensors"
    if ck.exists() and json.loads(ck.with_suffix(".json").read_text()).get("train_summary", {}).get("steps") == steps:
        return str(ck)
    kinds = v.train["kinds"].split(",") if "kinds" in v.train else None
    ds, base = training_dataset([data], kinds, float(v.train.get("fraction", 1.0)), 0)
    base.preload(progress=True)
    # The same model `studio train` builds by default (width 32), one variant flag changed.
    pcfg = PolicyConfig(head=v.train.get("head", "diffusion"), width=32,
                        augment=AugmentConfig(color=not v.train.get("no_color_aug", False)))
    train(TrainConfig(steps=steps, batch=32, val_every=steps), pcfg, ds, ck)
    return str(ck)


def _write_json_atomic(path: Path, obj: dict) -> None:
    from sim.files import atomic_write_json

    atomic_write_json(path, obj, indent=1)


def _checkpoint_val(ck: str | None) -> dict | None:
    """The offline validation errors recorded in a checkpoint's JSON (mm / deg, by kind)."""
    from policy.checkpoint import DEFAULT_CHECKPOINT

    path = Path(ck or DEFAULT_CHECKPOINT).with_suffix(".json")
    try:
        return json.loads(path.read_text()).get("train_summary", {}).get("val")
    except (OSError, ValueError):
        return None


def _deg(v: float | None) -> str:
    return "n/a" if v is None else f"{v:.2f} deg"


def _val_line(val: dict | None) -> str:
    if not val:
        return ""
    parts = [f"offline validation ({val.get('n')} held-back samples): xy {val.get('mae_xy_mm', 0):.2f} mm, "
             f"z {val.get('mae_z_mm', 0):.2f} mm, yaw {_deg(val.get('mae_yaw_deg'))}"]
    for kind, kv in (val.get("by_kind") or {}).items():
        parts.append(f"{kind} (n={kv['n']}): xy {kv['mae_xy_mm']:.2f} mm, yaw {_deg(kv['mae_yaw_deg'])}")
    return "; ".join(parts)


def plot(name: str, title: str, variants: list[dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    objs = [r["object"] for r in variants[0]["objects"]]
    fig, ax = plt.subplots(figsize=(max(6, 0.6 * len(objs) * len(variants) / 2 + 3), 3.6))
    w = 0.8 / len(variants)
    for k, v in enumerate(variants):
        rates = [r["successes"] / max(r["trials"], 1) for r in v["objects"]]
        ax.bar([i + k * w for i in range(len(objs))], rates, width=w, label=v["label"])
    ax.set_xticks([i + 0.4 - w / 2 for i in range(len(objs))])
    ax.set_xticklabels(objs, rotation=45, ha="right", fontsize=8)
    ax.set_ylim(0, 1.05)
    ax.set_ylabel("success rate")
    ax.set_title(title, fontsize=9)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def run_experiment(name: str, *, trials: int | None = None, checkpoint: str | None = None,
                   data: str = "runs/pretrain_data", train_steps: int = 1500, log: Callable = print,
                   workers: int = 1, ray_address: str | None = None) -> dict:
    from data.recipes import expand_objects
    from policy.rollout import PolicyPredictor
    from policy.checkpoint import DEFAULT_CHECKPOINT, load_checkpoint
    from policy.evaluate import PredictorSpec, markdown_table, run_eval

    if name not in EXPERIMENTS:
        raise KeyError(f"unknown experiment {name!r}; one of {sorted(EXPERIMENTS)}")
    exp = EXPERIMENTS[name]
    n = trials or exp.trials
    OUT.mkdir(parents=True, exist_ok=True)
    t0 = time.time()
    results = []
    for v in exp.variants:
        t1 = time.time()
        ck = v.checkpoint or checkpoint
        if v.train is not None:
            ck = _train_variant(v, data, train_steps, ROOT / "runs" / "ablations")
        pred = None
        if v.controller != "oracle":
            pol, _ = load_checkpoint(ck or DEFAULT_CHECKPOINT)
            pred = PolicyPredictor(pol, ddim_steps=v.ddim_steps, seed=exp.seed)
        rows, tr = run_eval(expand_objects(v.objects.split(",")), n, controller=v.controller, predictor=pred,
                            seed=exp.seed, perturb=v.perturb, offset_cm=v.offset_cm, clearance_mm=v.clearance_mm,
                            distractors=v.distractors, c2f_overrides=v.c2f, workers=workers, address=ray_address,
                            predictor_spec=PredictorSpec(str(ck or DEFAULT_CHECKPOINT), ddim_steps=v.ddim_steps))
        val = _checkpoint_val(ck) if v.controller != "oracle" else None
        results.append({"label": v.label, "objects": rows, "trials": tr, "checkpoint": ck, "val": val,
                        "variant": {k: getattr(v, k) for k in v.__dataclass_fields__}, "wall_s": round(time.time() - t1, 1)})
        log(f"{name}: {v.label}: {sum(r['successes'] for r in rows)}/{sum(r['trials'] for r in rows)}")
        if len(results) < len(exp.variants):
            # Long tables (the retraining ablations) keep what finished if stopped.
            _write_json_atomic(OUT / f"{name}.json",
                               {"experiment": name, "title": exp.title, "complete": False,
                                "objects": results[0]["objects"], "variants": results,
                                "config": {"trials": n, "seed": exp.seed, "checkpoint": checkpoint,
                                           "train_steps": train_steps, "data": data}})
    out = {"experiment": name, "complete": True, "title": exp.title, "objects": results[0]["objects"], "variants": results,
           "config": {"trials": n, "seed": exp.seed, "checkpoint": checkpoint, "train_steps": train_steps,
                      "data": data if any(v.train is not None for v in exp.variants) else None,
                      "command": f"studio experiment {name}" + (f" --trials {trials}" if trials else "")
                      + (f" --checkpoint {checkpoint}" if checkpoint else "")
                      + (f" --data {data} --train-steps {train_steps}"
                         if any(v.train is not None for v in exp.variants) else ""),
                      "wall_s": round(time.time() - t0, 1)},
           "trials": results[0]["trials"]}
    _write_json_atomic(OUT / f"{name}.json", out)
    md = [f"# {exp.title}", "", f"`{out['config']['command']}` — {n} trials per object, seed {exp.seed}, "
          f"wall {out['config']['wall_s']} s", ""]
    for r in results:
        md += [f"## {r['label']}", ""]
        if r["variant"].get("train") is not None and r.get("val"):
            md += [_val_line(r["val"]), ""]
        md += [markdown_table(r["objects"]), ""]
    (OUT / f"{name}.md").write_text("\n".join(md))
    plot(name, exp.title, results, OUT / f"{name}.png")
    return out


def _finished_finetune(work: Path, init_sha: str, cfg, init_config: dict | None = None) -> dict | None:
    """The object's earlier fine-tuning result when it used the same init weights, the same
    init policy config (the sidecar: sampler settings such as n_samples change the
    evaluations), fine-tuning config and simulator/data/policy sources (`source_digest`:
    physics, registration and training code; a restarted table skips it), else None."""
    from policy.checkpoint import source_digest

    try:
        res = json.loads((work / "finetune.json").read_text())
    except (OSError, ValueError):
        return None
    same = (res.get("init_sha256") == init_sha and res.get("config") == json.loads(json.dumps(cfg.to_dict()))
            and res.get("source_sha256") == source_digest()
            and res.get("init_config") == json.loads(json.dumps(init_config)))
    return res if same and res.get("after") else None


def plot_finetune(rows: list[dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    objs = [r["object"] for r in rows]
    fig, (ax, bx) = plt.subplots(1, 2, figsize=(max(7, 0.7 * len(objs) + 4), 3.6))
    x = np.arange(len(objs))
    for k, (key, lab) in enumerate([("zero_shot", "before (generalist)"), ("fine_tuned", "after"),
                                    ("fine_tuned_random_socket", "after, socket moved")]):
        ax.bar(x + (k - 1) * 0.27, [(r.get(key) or 0) / r["trials"] for r in rows], width=0.27, label=lab)
    for a in (ax, bx):
        a.set_xticks(x)
        a.set_xticklabels(objs, rotation=45, ha="right", fontsize=8)
    ax.set_ylim(0, 1.05)
    ax.set_ylabel("success rate")
    ax.axhline(0.9, color="k", lw=0.6, ls=":")
    ax.legend(fontsize=7)
    bottom = np.zeros(len(objs))
    for key in ("register_s", "collect_s", "eval_before_s", "train_s", "eval_after_s"):
        v = np.array([r.get(key) or 0.0 for r in rows], float)
        bx.bar(x, v, bottom=bottom, label=key[:-2])
        bottom += v
    bx.set_ylabel("wall time (s)")
    bx.legend(fontsize=7)
    fig.suptitle("Fine-tuning of the held-out objects below 9/10 (Table III)", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def run_finetune_table(*, checkpoint: str | None, steps: int, trials: int | None, objects: str | None,
                       yaw_weight: float | None = None, log: Callable = print) -> dict:
    """Table III: fine-tune every held-out object below 9/10 in the zero-shot table.
    Restartable: an object whose runs/finetune/NAME/finetune.json has the same init
    weights and config is read back, not redone; the table is rewritten after each object."""
    from policy.finetune import FinetuneConfig, finetune
    from sim.objects import resolve_object
    from policy.checkpoint import DEFAULT_CHECKPOINT

    zs = OUT / "zero_shot.json"
    if objects:
        names = objects.split(",")
    else:
        if not zs.exists():
            raise FileNotFoundError(f"{zs} not found: run `studio experiment zero_shot` first")
        names = [r["object"] for r in json.loads(zs.read_text())["objects"] if r["successes"] < 0.9 * r["trials"]]
    from policy.checkpoint import read_meta

    yaw_weight = FinetuneConfig.yaw_weight if yaw_weight is None else yaw_weight
    init = checkpoint or str(DEFAULT_CHECKPOINT)
    init_meta = read_meta(init)
    init_sha = init_meta["weights_sha256"]
    rows, details = [], []
    t0 = time.time()
    for name in names:
        spec = resolve_object(name)
        work = ROOT / "runs" / "finetune" / name
        cfg = FinetuneConfig(steps=steps, eval_trials=trials or 10, threads=0, eval_random_socket=True,
                             yaw_weight=yaw_weight)
        res = _finished_finetune(work, init_sha, cfg, init_meta["config"])
        if res is not None:
            log(f"finetune: {name}: reusing {work / 'finetune.json'} (same init checkpoint and config)")
        else:
            res = finetune(spec, init, work / f"{name}.safetensors", work, cfg)
        details.append(res)
        rows.append({"object": name, "split": spec.split, "zero_shot": res["before"]["successes"],
                     "fine_tuned": res["after"]["successes"], "trials": res["after"]["trials"],
                     "fine_tuned_random_socket": (res.get("after_random_socket") or {}).get("successes"),
                     **{k: v for k, v in res["stage_wall_s"].items()}})
        log(f"finetune: {name}: {res['before']['successes']}/{res['before']['trials']} -> "
            f"{res['after']['successes']}/{res['after']['trials']} in {res['stage_wall_s']['total_s']} s")
        _write_json_atomic(OUT / "finetune.json", _finetune_table(rows, details, init, steps, yaw_weight, t0,
                                                                  complete=len(rows) == len(names)))
    out = _finetune_table(rows, details, init, steps, yaw_weight, t0, complete=True)
    _write_json_atomic(OUT / "finetune.json", out)
    md = ["# Fine-tuning of the objects below 9/10 (Table III)", "",
          "Before and after at the registered socket pose; the last column moves the socket to a new random "
          "pose in every trial (not part of the paper's protocol).", "",
          "| object | before | after | register s | collect s | train s | eval s (before+after) | total s "
          "| after, random socket |",
          "|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        md.append(f"| {r['object']} | {r['zero_shot']}/{r['trials']} | {r['fine_tuned']}/{r['trials']} | "
                  f"{r.get('register_s')} | {r.get('collect_s')} | {r.get('train_s')} | "
                  f"{round(r.get('eval_before_s', 0) + r.get('eval_after_s', 0), 1)} | {r.get('total_s')} | "
                  f"{r.get('fine_tuned_random_socket')}/{r['trials']} |")
    (OUT / "finetune.md").write_text("\n".join(md) + "\n")
    if rows:
        plot_finetune(rows, OUT / "finetune.png")
    return out


def _finetune_table(rows, details, init, steps, yaw_weight, t0, *, complete: bool) -> dict:
    from policy.finetune import FinetuneConfig

    cmd = "studio experiment finetune" + (f" --yaw-weight {yaw_weight:g}" if yaw_weight != FinetuneConfig.yaw_weight else "")
    return {"experiment": "finetune", "title": "Fine-tuning of the objects below 9/10 (Table III)",
            "complete": complete, "rows": rows, "details": details,
            "objects": [d["after"] for d in details],
            "config": {"checkpoint": init, "steps": steps, "yaw_weight": yaw_weight, "command": cmd,
                       "wall_s": round(time.time() - t0, 1)}}
