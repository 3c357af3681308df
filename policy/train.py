"""Training and fine-tuning of the Δp policy (SPEC §5, §8), CPU or CUDA, resumable.

``train(train_cfg, policy_cfg, dataset, out_ckpt, ...)`` runs AdamW with linear warm-up and
cosine decay, gradient clipping, an EMA of the weights (the EMA is what gets validated and
shipped: diffusion models sample markedly better from averaged weights), and writes:

- ``out_ckpt`` (+ sidecar JSON): the shipped policy, every ``ckpt_every`` steps and at the end;
- ``<out_ckpt>.train/``: the full training state at the same moments; if it exists when
  ``train`` starts (and ``resume=True``), training continues from it — after a crash the same
  command picks up at the last saved step and, on CPU, reproduces the uninterrupted run
  bit for bit (data order is a pure function of (seed, step); the one training generator,
  which drives augmentation, timesteps and noise, is saved with the state).

Data: a map-style dataset whose items are ``{"images": uint8 (2, 3, H, W), "delta_p":
float32 (4,) m/rad, "contact": bool, "kind": str}`` (docs/INTERFACES.md). If the dataset
offers ``all_delta_p() -> (N, 4)`` the Δp statistics are read from it; otherwise every item
is loaded once to compute them. Without ``val_dataset``, ``val_fraction`` of the data is held
out in contiguous blocks of ``val_block`` items (consecutive frames of an episode are nearly
identical, so a per-frame random split would leak; blocks keep most of an episode's
neighbourhood on one side while still sampling every part of the dataset).

Fine-tuning = ``init_ckpt``: the model (and, unless ``renormalize``, its Δp normalisation)
comes from that checkpoint; ``policy_cfg`` may be None (use the init's) or must have the
same architecture.

Progress: a tqdm bar on the terminal and ``progress(step, total, loss, val)`` (``val`` is a
metrics dict or None) every ``log_every`` steps and after each validation; an exception in
the callback aborts training (the last checkpoint stays valid). ``cancel`` (a
``threading.Event``) stops at the next step, saving state and checkpoint first.
"""
from __future__ import annotations

import copy
import dataclasses
import math
import os
import threading
import time
from dataclasses import dataclass
from typing import Any, Callable, Iterator, Sequence

import numpy as np
import torch
from torch.utils.data import DataLoader, Dataset, Sampler, Subset
from torch.utils.data.dataloader import default_collate
from tqdm.auto import tqdm

from .augment import augment
from .checkpoint import (CheckpointError, load_checkpoint, read_train_state, restore_train_state,
                         save_checkpoint, save_train_state)
from .model import DeltaPolicy, PolicyConfig, compute_delta_stats
from .resnet import ResNet18GN, load_imagenet_safetensors

ProgressFn = Callable[[int, int, float, "dict[str, Any] | None"], None]


@dataclass
class TrainConfig:
    """Optimisation and bookkeeping settings (JSON-serialised into the training state).

    steps: optimizer steps in total (a resumed run may extend it).
    batch: observations per step (each has 2 views).
    lr / weight_decay / warmup / min_lr_frac: AdamW, linear warm-up over ``warmup`` steps,
        then cosine decay to ``min_lr_frac · lr``. No weight decay on norms and biases.
    grad_clip: max global grad norm (0 = off).
    ema / ema_decay: exponential moving average of the weights; the effective decay is
        ``min(ema_decay, (1 + step) / (10 + step))`` so early EMA tracks the fast weights.
    val_fraction / val_block / val_every / val_max_items / val_samples: held-out split (see
        module docstring), how often to validate, at most how many items (CPU cost), and K
        diffusion samples whose mean is the prediction.
    seed: one seed for init, data order, split and augmentation/noise.
    device: "auto" (CUDA if available), "cpu" or "cuda[:i]".
    num_workers: DataLoader workers (0 = load in the training process; on 2 CPU cores
        workers only steal cycles from the convolutions).
    threads: torch intra-op threads on CPU (0 = all cores this process may use).
    ckpt_every / log_every: steps between checkpoints / progress reports.
    amp: with precision "auto", allow bf16 autocast on CUDA (False: fp32 there).
    precision: "auto" (bf16 autocast on CUDA when ``amp`` and on CPUs with AMX/AVX512-BF16,
        fp32 on other CPUs), "fp32", or "bf16"
        (autocast of the encoder on any device; on CPU also channels_last, for CPUs with
        AMX-BF16 / AVX512-BF16: see ``cpu_has_bf16``). The Δp head stays fp32 always.
    ship_fp16: store the shipped checkpoint's weights as fp16.
    resume: continue from ``<out>.train/state.json`` when it exists.
    renormalize: when fine-tuning, recompute the Δp normalisation from the new data.
    max_wall_s: stop (saving everything) after this many seconds of this call (0 = no limit).
    show_progress: draw the tqdm bar.
    mask_round_yaw: drop the Δψ term of the loss for samples whose pair is round
        (``yaw_observable`` False): their label is 0 by definition, yet the square socket
        housing shows the yaw, so the label contradicts the image. Trained on, those
        samples teach "yaw is 0 unless this plug is one I know", which does not transfer
        to unseen plugs.
    yaw_weight: weight of the Δψ loss term relative to x, y, z (the socket's yaw is a
        small cue next to its position, and is learnt last).
    freeze_stages: keep the first k encoder stages (stem, layer1, ..., see
        ``ResNet18GN.STAGES``) as loaded (0 = train everything): a step then skips their
        backward pass. For fine-tuning from a checkpoint, whose early features already fit.
    """

    steps: int = 2000
    batch: int = 32
    lr: float = 3e-4
    weight_decay: float = 1e-4
    warmup: int = 100
    min_lr_frac: float = 0.05
    grad_clip: float = 1.0
    ema: bool = True
    ema_decay: float = 0.999
    val_fraction: float = 0.05
    val_block: int = 64
    val_every: int = 500
    val_max_items: int = 256
    val_samples: int = 4
    seed: int = 0
    device: str = "auto"
    num_workers: int = 0
    threads: int = 0
    ckpt_every: int = 250
    log_every: int = 10
    amp: bool = True
    precision: str = "auto"
    ship_fp16: bool = False
    resume: bool = True
    renormalize: bool = False
    max_wall_s: float = 0.0
    show_progress: bool = True
    mask_round_yaw: bool = True
    yaw_weight: float = 1.0
    freeze_stages: int = 0

    def __post_init__(self):
        if not 0 <= int(self.freeze_stages) <= len(ResNet18GN.STAGES):
            raise ValueError(f"freeze_stages must be within 0..{len(ResNet18GN.STAGES)} (stem, layer1..layer4), "
                             f"got {self.freeze_stages}")

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "TrainConfig":
        known = {f.name for f in dataclasses.fields(cls)}
        return cls(**{k: v for k, v in d.items() if k in known})


# Fields whose change makes a resumed run a different run (refused instead of silently mixed).
_RESUME_LOCKED = ("batch", "lr", "weight_decay", "warmup", "min_lr_frac", "grad_clip", "ema",
                  "ema_decay", "seed", "val_fraction", "val_block", "mask_round_yaw",
                  "yaw_weight", "freeze_stages")


def resolve_device(spec: str) -> torch.device:
    """"auto" → cuda if available else cpu; "cuda" without a GPU is an error."""
    if spec == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    dev = torch.device(spec)
    if dev.type == "cuda" and not torch.cuda.is_available():
        raise RuntimeError("device 'cuda' requested but torch sees no CUDA device")
    return dev


def cpu_count() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        return os.cpu_count() or 1


PRECISIONS = ("auto", "fp32", "bf16")


def cpu_has_bf16() -> bool:
    """Whether this CPU computes bf16 natively (AMX-BF16 or AVX512-BF16, from
    /proc/cpuinfo's flags; False where that cannot be read)."""
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("flags"):
                    flags = set(line.split(":", 1)[1].split())
                    return bool(flags & {"amx_bf16", "avx512_bf16"})
    except OSError:
        pass
    return False


def use_bf16(tcfg: TrainConfig, dev: torch.device) -> bool:
    """Whether the encoder runs under bf16 autocast (see TrainConfig.precision): "auto" is
    bf16 on CUDA (when ``amp``) and on CPUs with native bf16, fp32 elsewhere."""
    if tcfg.precision not in PRECISIONS:
        raise ValueError(f"precision must be one of {PRECISIONS}, got {tcfg.precision!r}")
    if tcfg.precision == "auto":
        return bool(tcfg.amp) if dev.type == "cuda" else cpu_has_bf16()
    return tcfg.precision == "bf16"


def world() -> tuple[int, int, int]:
    """(rank, world size, local rank) from torchrun's environment; (0, 1, 0) without it."""
    return (int(os.environ.get("RANK", "0")), int(os.environ.get("WORLD_SIZE", "1")),
            int(os.environ.get("LOCAL_RANK", "0")))


def check_world(batch: int, world_size: int) -> None:
    """The global batch is split evenly over the ranks: refuse a world size that does not divide it."""
    if world_size < 1:
        raise ValueError(f"world size must be >= 1, got {world_size}")
    if batch % world_size:
        raise ValueError(f"batch {batch} is not divisible by the world size {world_size} "
                         f"(each rank takes batch / world items of every step); pick a batch that is")


def lr_at(step: int, cfg: TrainConfig) -> float:
    """Learning rate for (0-based) ``step``: linear warm-up, then cosine to min_lr_frac·lr."""
    if cfg.warmup > 0 and step < cfg.warmup:
        return cfg.lr * (step + 1) / cfg.warmup
    span = max(1, cfg.steps - cfg.warmup)
    u = min(1.0, (step - cfg.warmup) / span)
    return cfg.lr * (cfg.min_lr_frac + (1 - cfg.min_lr_frac) * 0.5 * (1 + math.cos(math.pi * u)))


def split_indices(n: int, val_fraction: float, block: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Deterministic (train, val) index split holding out whole blocks of (at most) ``block``
    consecutive items, about ``val_fraction`` of them."""
    idx = np.arange(n)
    if val_fraction <= 0 or n < 2:
        return idx, idx[:0]
    # Small datasets: shrink the block so that at least ~4 blocks are held out.
    block = max(1, min(int(block), int(n * val_fraction / 4)))
    n_blocks = math.ceil(n / block)
    n_val = min(n_blocks - 1, max(1, round(n_blocks * val_fraction)))
    if n_val <= 0:
        return idx, idx[:0]
    val_blocks = np.random.default_rng([seed, 0x5EED]).choice(n_blocks, size=n_val, replace=False)
    is_val = np.isin(idx // block, val_blocks)
    return idx[~is_val], idx[is_val]


class StepBatchSampler(Sampler[list[int]]):
    """Yields the index batches of steps ``start .. stop-1`` of an endless stream of
    per-epoch permutations of ``indices``; batch ``s`` depends only on (seed, s), which is
    what makes resume exact without saving sampler state."""

    def __init__(self, indices: Sequence[int], batch: int, seed: int, start: int, stop: int,
                 rank: int = 0, world_size: int = 1):
        self.indices = np.asarray(indices, dtype=np.int64)
        if len(self.indices) == 0:
            raise ValueError("no training items")
        check_world(batch, world_size)
        self.batch, self.seed, self.start, self.stop = int(batch), int(seed), int(start), int(stop)
        self.rank, self.world_size = int(rank), int(world_size)
        self._cache: tuple[int, np.ndarray] | None = None

    def _perm(self, epoch: int) -> np.ndarray:
        if self._cache is None or self._cache[0] != epoch:
            self._cache = (epoch, np.random.default_rng([self.seed, epoch]).permutation(len(self.indices)))
        return self._cache[1]

    def batch_at(self, step: int) -> list[int]:
        n, out, a = len(self.indices), [], step * self.batch
        while len(out) < self.batch:
            epoch, off = divmod(a, n)
            take = min(self.batch - len(out), n - off)
            out.extend(self._perm(epoch)[off:off + take].tolist())
            a += take
        return self.indices[out].tolist()

    def __iter__(self) -> Iterator[list[int]]:
        # Under DDP each rank takes every world-th item of the global batch, so the ranks
        # together see exactly the one-process run's batches (and resume stays exact).
        for s in range(self.start, self.stop):
            yield self.batch_at(s)[self.rank::self.world_size]

    def __len__(self) -> int:
        return max(0, self.stop - self.start)


def dataset_deltas(dataset: Dataset, indices: Sequence[int] | None = None) -> np.ndarray:
    """Δp (N, 4) of ``dataset[indices]``, via ``all_delta_p()`` when the dataset has it."""
    if indices is None:
        indices = range(len(dataset))
    indices = list(indices)
    if isinstance(dataset, Subset):
        return dataset_deltas(dataset.dataset, [dataset.indices[i] for i in indices])
    fn = getattr(dataset, "all_delta_p", None)
    if callable(fn):
        return np.asarray(fn(), dtype=np.float64).reshape(-1, 4)[indices]
    return np.stack([np.asarray(dataset[i]["delta_p"], dtype=np.float64) for i in indices]).reshape(-1, 4)


def _collate(items: list[dict[str, Any]]) -> dict[str, Any]:
    keep = [{k: it[k] for k in ("images", "delta_p") if k in it} for it in items]
    out = default_collate(keep)
    out["kind"] = [str(it.get("kind", "")) for it in items]
    out["yaw_observable"] = torch.tensor([bool(it.get("yaw_observable", True)) for it in items])
    return out


def _yaw_weights(batch: dict[str, Any], tcfg: "TrainConfig", dev: torch.device) -> torch.Tensor | None:
    """(B,) weight of each sample's Δψ loss term, or None when every weight is 1."""
    if not tcfg.mask_round_yaw and tcfg.yaw_weight == 1.0:
        return None
    w = torch.full((len(batch["kind"]),), float(tcfg.yaw_weight), device=dev)
    if tcfg.mask_round_yaw:
        w = w * batch["yaw_observable"].to(dev, torch.float32)
    return w


def _param_groups(model: torch.nn.Module, wd: float) -> list[dict[str, Any]]:
    decay, no_decay = [], []
    for name, p in model.named_parameters():
        if not p.requires_grad:
            continue
        (no_decay if p.dim() <= 1 else decay).append(p)  # biases and norm affines: no decay
    return [{"params": decay, "weight_decay": wd}, {"params": no_decay, "weight_decay": 0.0}]


@torch.no_grad()
def _ema_update(ema: torch.nn.Module, model: torch.nn.Module, decay: float) -> None:
    for pe, pm in zip(ema.parameters(), model.parameters()):
        pe.lerp_(pm.detach(), 1.0 - decay)
    for be, bm in zip(ema.buffers(), model.buffers()):
        be.copy_(bm)


@torch.no_grad()
def validate(policy: DeltaPolicy, dataset: Dataset, indices: Sequence[int] | None = None, *,
             batch: int = 64, n_samples: int | None = None, ddim_steps: int | None = None,
             seed: int = 0, num_workers: int = 0) -> dict[str, Any]:
    """Mean absolute error of the predicted Δp (the mean of K samples) against the labels.

    Returns ``{"n", "mae_x_mm", "mae_y_mm", "mae_z_mm", "mae_yaw_deg", "mae_xy_mm"
    (mean Euclidean xy error), "spread_xy_mm" (mean sample std, diffusion only), "by_kind":
    {kind: {"n", "mae_xy_mm", "mae_z_mm", "mae_yaw_deg"}}}``. Yaw errors are not re-wrapped
    (the policy does not know the symmetry order), and they count only samples whose yaw
    is observable (not round pairs, whose label is 0 by definition; None when there are none).
    """
    if indices is None:
        indices = range(len(dataset))
    sub = Subset(dataset, list(indices))
    if len(sub) == 0:
        return {"n": 0}
    dev = policy.device
    gen = torch.Generator(device=dev).manual_seed(seed)
    errs, spreads, kinds, yaw_obs = [], [], [], []
    # A private generator: DataLoader otherwise draws its worker base seed from the global RNG.
    loader = DataLoader(sub, batch_size=batch, shuffle=False, num_workers=num_workers, collate_fn=_collate,
                        generator=torch.Generator().manual_seed(seed))
    for b in loader:
        s = policy.predict(b["images"], n_samples=n_samples, ddim_steps=ddim_steps, generator=gen).double()
        errs.append((s.mean(1) - b["delta_p"].double()).abs())
        spreads.append(s.std(1, unbiased=False) if s.shape[1] > 1 else torch.zeros_like(s[:, 0]))
        kinds.extend(b["kind"])
        yaw_obs.append(b["yaw_observable"])
    e = torch.cat(errs).numpy()
    yo = torch.cat(yaw_obs).numpy().astype(bool)
    sp = torch.cat(spreads).numpy()
    exy = np.hypot(e[:, 0], e[:, 1]) * 1000

    def yaw_mae(mask: np.ndarray) -> float | None:
        m = mask & yo
        return float(np.degrees(e[m, 3]).mean()) if m.any() else None

    def summary(mask: np.ndarray) -> dict[str, float | None]:
        return {"n": int(mask.sum()), "mae_xy_mm": float(exy[mask].mean()),
                "mae_z_mm": float(e[mask, 2].mean() * 1000), "mae_yaw_deg": yaw_mae(mask)}

    kinds_arr = np.asarray(kinds)
    return {
        "n": int(len(e)),
        "mae_x_mm": float(e[:, 0].mean() * 1000),
        "mae_y_mm": float(e[:, 1].mean() * 1000),
        "mae_z_mm": float(e[:, 2].mean() * 1000),
        "mae_yaw_deg": yaw_mae(np.ones(len(e), bool)),
        "mae_xy_mm": float(exy.mean()),
        "spread_xy_mm": float(np.hypot(sp[:, 0], sp[:, 1]).mean() * 1000),
        "by_kind": {k: summary(kinds_arr == k) for k in sorted(set(kinds))},
    }


def _check_resume(js: dict[str, Any], tcfg: TrainConfig, pcfg: PolicyConfig | None, n: int, where: str) -> None:
    saved_t = js["train_cfg"]
    diff = [k for k in _RESUME_LOCKED if saved_t.get(k) != getattr(tcfg, k)]
    if diff:
        raise CheckpointError(f"{where}: cannot resume, TrainConfig differs in {diff}; "
                              f"use resume=False or another output path")
    if pcfg is not None and pcfg.to_dict() != js["policy_cfg"]:
        changed = [k for k, v in pcfg.to_dict().items() if js["policy_cfg"].get(k) != v]
        raise CheckpointError(f"{where}: cannot resume, PolicyConfig differs in {changed}")
    if js["n_items"] != n:
        raise CheckpointError(f"{where}: cannot resume, the dataset has {n} items, the run had {js['n_items']}")


def train(train_cfg: TrainConfig, policy_cfg: PolicyConfig | None, dataset: Dataset,
          out_ckpt: str | os.PathLike, init_ckpt: str | os.PathLike | None = None,
          val_dataset: Dataset | None = None, progress: ProgressFn | None = None,
          cancel: threading.Event | None = None,
          data_recipe: dict[str, Any] | None = None) -> dict[str, Any]:
    """Train (or fine-tune, with ``init_ckpt``) a DeltaPolicy; see the module docstring.

    Returns a summary: ``steps`` (total reached), ``start_step``, ``steps_run``, ``wall_s``
    (this call), ``samples_per_s``, ``final_loss`` (mean over the last ``log_every`` steps),
    ``val`` (last validation metrics or None), ``val_history``, ``device``, ``threads``,
    ``cancelled``, ``resumed``, ``out_ckpt``.
    """
    tcfg = train_cfg
    _, world_size, local_rank = world()
    check_world(tcfg.batch, world_size)          # before anything is read or written
    dev = resolve_device(tcfg.device)
    use_bf16(tcfg, dev)                          # validates precision
    if dev.type == "cuda" and world_size > 1:
        dev = torch.device("cuda", local_rank)
        torch.cuda.set_device(dev)
    prev_threads = torch.get_num_threads()
    # Ranks on one machine share its cores.
    threads = tcfg.threads or max(1, cpu_count() // int(os.environ.get("LOCAL_WORLD_SIZE", str(world_size))))
    prev_denormal = None
    if dev.type == "cpu":
        torch.set_num_threads(threads)
        # Denormal floats (weights and grads decaying towards zero) make x86 float
        # arithmetic 10-100x slower: measured here as 0.3 s -> 5 s per step after ~700 steps.
        prev_denormal = torch.set_flush_denormal(True)
    started_pg = False
    if world_size > 1:
        import torch.distributed as dist

        if not dist.is_initialized():
            dist.init_process_group("nccl" if dev.type == "cuda" else "gloo")
            started_pg = True
    try:
        return _train(tcfg, policy_cfg, dataset, out_ckpt, init_ckpt, val_dataset, progress, cancel,
                      data_recipe, dev, threads)
    finally:
        if started_pg:
            import torch.distributed as dist

            dist.destroy_process_group()
        torch.set_num_threads(prev_threads)
        if prev_denormal is not None:
            torch.set_flush_denormal(False)


def _dataset_camera(dataset) -> dict[str, Any] | None:
    """The wrist cameras of the training data, as PolicyConfig fields (None: not known)."""
    cams = getattr(dataset, "cameras", None)
    if not cams:
        return None
    if len(cams) > 1:
        raise ValueError(f"the training episodes come from different wrist cameras (fov deg, MSAA) "
                         f"{sorted(cams)}: a policy sees one camera; train on data from one")
    fovy, offs = next(iter(cams))
    return {"cam_fovy_deg": float(fovy), "cam_offsamples": int(offs)}


class _LossOf(torch.nn.Module):
    """The policy's training loss as a forward(), the call DDP synchronises gradients on."""

    def __init__(self, model: DeltaPolicy):
        super().__init__()
        self.model = model

    def forward(self, x, delta_p, generator, yaw_weight):
        return self.model.loss(x, delta_p, generator, yaw_weight=yaw_weight)


def _rank_seed(seed: int, rank: int, step: int) -> int:
    """The generator seed of one rank's step under DDP (resume needs no per-rank state)."""
    return int(np.random.SeedSequence([seed, 0xD0, rank, step]).generate_state(1)[0])


def _train(tcfg, policy_cfg, dataset, out_ckpt, init_ckpt, val_dataset, progress, cancel,
           data_recipe, dev, threads) -> dict[str, Any]:
    t_start = time.perf_counter()
    rank, world_size, _ = world()
    lead = rank == 0                    # the one rank that validates, reports and writes
    if world_size > 1:
        import torch.distributed as dist
        from torch.nn.parallel import DistributedDataParallel
    n_items = len(dataset)
    if val_dataset is None:
        train_idx, val_idx = split_indices(n_items, tcfg.val_fraction, tcfg.val_block, tcfg.seed)
        val_ds = dataset
    else:
        train_idx, val_idx = np.arange(n_items), np.arange(len(val_dataset))
        val_ds = val_dataset
    if len(val_idx) > tcfg.val_max_items:  # evenly spaced subset: cheap and covers all blocks
        val_idx = val_idx[np.linspace(0, len(val_idx) - 1, tcfg.val_max_items).round().astype(int)]

    camera = _dataset_camera(dataset)
    if policy_cfg is not None and camera is not None:
        policy_cfg = dataclasses.replace(policy_cfg, **camera)
    js = read_train_state(out_ckpt) if tcfg.resume else None
    init_meta: dict[str, Any] | None = None
    if js is not None:
        _check_resume(js, tcfg, policy_cfg, n_items, str(out_ckpt))
        pcfg = PolicyConfig.from_dict(js["policy_cfg"])
        torch.manual_seed(tcfg.seed)
        model = DeltaPolicy(pcfg, norm_stats=js["norm_stats"])
    else:
        torch.manual_seed(tcfg.seed)
        if init_ckpt is not None:
            init_model, init_meta = load_checkpoint(init_ckpt)
            pcfg = policy_cfg or init_model.cfg
            if pcfg.architecture() != init_model.cfg.architecture():
                raise CheckpointError(f"{init_ckpt}: architecture {init_model.cfg.architecture()} differs from "
                                      f"the requested {pcfg.architecture()}")
            if camera is not None:
                pcfg = dataclasses.replace(pcfg, **camera)
            model = DeltaPolicy(pcfg)
            model.load_state_dict(init_model.state_dict())
            stats = (compute_delta_stats(dataset_deltas(dataset, train_idx)) if tcfg.renormalize
                     else init_model.norm_stats)
            model.set_normalization(stats)
            del init_model
        else:
            if policy_cfg is None:
                raise ValueError("policy_cfg is required when training from scratch")
            pcfg = policy_cfg
            model = DeltaPolicy(pcfg)
            if pcfg.imagenet_weights:
                load_imagenet_safetensors(model.encoder, pcfg.imagenet_weights)
            model.set_normalization(compute_delta_stats(dataset_deltas(dataset, train_idx)))

    model.to(dev)
    if tcfg.freeze_stages:      # before the optimizer and DDP: both take only trainable weights
        model.encoder.freeze_stages(int(tcfg.freeze_stages))
    bf16 = use_bf16(tcfg, dev)
    if dev.type == "cuda" or bf16:      # the bf16 CPU kernels (oneDNN AMX) want NHWC too
        model = model.to(memory_format=torch.channels_last)
    ema = copy.deepcopy(model).requires_grad_(False) if tcfg.ema else None
    opt = torch.optim.AdamW(_param_groups(model, tcfg.weight_decay), lr=tcfg.lr, betas=(0.9, 0.999))
    gen = torch.Generator(device=dev).manual_seed(tcfg.seed + 1)
    start, wall_before, val_history = 0, 0.0, []
    if js is not None:
        restore_train_state(out_ckpt, js, model=model, optimizer=opt, generator=gen, ema=ema)
        start, wall_before = int(js["step"]), float(js.get("wall_s_total", 0.0))
        val_history = list(js.get("val_history", []))
    total = max(int(tcfg.steps), start)
    shipped = ema if ema is not None else model
    recipe = data_recipe if data_recipe is not None else getattr(dataset, "recipe", None)
    if not isinstance(recipe, dict):
        recipe = {}
    if init_ckpt is not None:
        recipe = {**recipe, "init_ckpt": str(init_ckpt)}

    state = {"step": start, "last_loss": float("nan"), "val": val_history[-1]["val"] if val_history else None}

    def summary(cancelled: bool) -> dict[str, Any]:
        wall = time.perf_counter() - t_start
        run = state["step"] - start
        return {"steps": state["step"], "start_step": start, "steps_run": run, "wall_s": wall,
                "wall_s_total": wall_before + wall, "samples_per_s": run * tcfg.batch / wall if wall > 0 else 0.0,
                "final_loss": state["last_loss"], "val": state["val"], "val_history": val_history,
                "device": str(dev), "threads": threads if dev.type == "cpu" else None,
                "cancelled": cancelled, "resumed": js is not None, "out_ckpt": str(out_ckpt),
                "n_train": int(len(train_idx)), "n_val": int(len(val_idx))}

    def save(cancelled: bool = False) -> None:
        if not lead:
            return
        s = summary(cancelled)
        meta = {"train_cfg": tcfg.to_dict(), "policy_cfg": pcfg.to_dict(), "norm_stats": model.norm_stats,
                "n_items": n_items, "seeds": {"seed": tcfg.seed, "generator_seed": tcfg.seed + 1},
                "wall_s_total": s["wall_s_total"], "val_history": val_history, "data_recipe": recipe}
        save_train_state(out_ckpt, step=state["step"], model=model, optimizer=opt, generator=gen, ema=ema, meta=meta)
        ship = {k: v for k, v in s.items() if k != "val_history"}
        save_checkpoint(out_ckpt, shipped, fp16=tcfg.ship_fp16, train_summary=ship, data_recipe=recipe)

    def run_val(step: int) -> dict[str, Any] | None:
        if len(val_idx) == 0 or not lead:
            return None
        m = validate(shipped, val_ds, val_idx, batch=tcfg.batch, n_samples=tcfg.val_samples,
                     seed=tcfg.seed + step, num_workers=tcfg.num_workers)
        val_history.append({"step": step, "val": m})
        state["val"] = m
        return m

    sampler = StepBatchSampler(train_idx, tcfg.batch, tcfg.seed, start, total, rank, world_size)
    loader = DataLoader(dataset, batch_sampler=sampler, num_workers=tcfg.num_workers, collate_fn=_collate,
                        pin_memory=dev.type == "cuda", persistent_workers=False,
                        generator=torch.Generator().manual_seed(tcfg.seed + start))  # keep the global RNG untouched
    use_amp = bf16
    loss_fn = _LossOf(model)
    if world_size > 1:
        # Gradients averaged over the ranks in backward(); every rank then takes the same
        # optimizer step, so weights and EMA stay identical without further traffic.
        loss_fn = DistributedDataParallel(loss_fn, device_ids=[dev.index] if dev.type == "cuda" else None)
    bar = tqdm(total=total, initial=start, disable=not (tcfg.show_progress and lead), desc="train", unit="step",
               dynamic_ncols=True)
    losses: list[float] = []
    cancelled = False
    model.train()
    try:
        for step, batch in zip(range(start, total), loader):
            stop = bool((cancel is not None and cancel.is_set())
                        or (tcfg.max_wall_s and time.perf_counter() - t_start > tcfg.max_wall_s))
            if world_size > 1:      # all ranks stop at the same step (else one waits forever)
                flag = torch.tensor([float(stop)], device=dev)
                dist.all_reduce(flag, op=dist.ReduceOp.MAX)
                stop = bool(flag.item())
                gen.manual_seed(_rank_seed(tcfg.seed, rank, step))
            if stop:
                cancelled = True
                break
            for g in opt.param_groups:
                g["lr"] = lr_at(step, tcfg)
            imgs = batch["images"].to(dev, non_blocking=True)
            x = augment(imgs, pcfg.augment, gen)
            x = model.preprocess(x)
            with torch.autocast(device_type=dev.type, dtype=torch.bfloat16, enabled=use_amp):
                loss = loss_fn(x, batch["delta_p"].to(dev, non_blocking=True), gen,
                               _yaw_weights(batch, tcfg, dev))
            opt.zero_grad(set_to_none=True)
            loss.backward()
            if tcfg.grad_clip > 0:
                torch.nn.utils.clip_grad_norm_(model.parameters(), tcfg.grad_clip)
            opt.step()
            if ema is not None:
                _ema_update(ema, model, min(tcfg.ema_decay, (1 + step) / (10 + step)))
            lv = loss.detach()
            if world_size > 1:      # the logged loss is the mean over the global batch
                lv = lv.clone()
                dist.all_reduce(lv)
                lv = lv / world_size
            losses.append(float(lv))
            state["step"] = step + 1
            bar.update(1)
            done = state["step"]
            val = None
            if tcfg.val_every and (done % tcfg.val_every == 0 or done == total):
                val = run_val(done)
            if done % max(1, tcfg.log_every) == 0 or val is not None or done == total:
                state["last_loss"] = float(np.mean(losses[-max(1, tcfg.log_every):]))
                post = {"loss": f"{state['last_loss']:.4f}"}
                if state["val"] and "mae_xy_mm" in state["val"]:
                    post["val_xy_mm"] = f"{state['val']['mae_xy_mm']:.1f}"
                    if state["val"]["mae_yaw_deg"] is not None:
                        post["val_yaw_deg"] = f"{state['val']['mae_yaw_deg']:.1f}"
                bar.set_postfix(post)
                if progress is not None and lead:
                    progress(done, total, state["last_loss"], val)
            if tcfg.ckpt_every and done % tcfg.ckpt_every == 0 and done != total:
                save()
    finally:
        bar.close()
    if losses:
        state["last_loss"] = float(np.mean(losses[-max(1, tcfg.log_every):]))
    save(cancelled)
    if world_size > 1:
        dist.barrier()              # the checkpoint is written before any rank returns
    return {**summary(cancelled), "world_size": world_size, "rank": rank, "precision": "bf16" if bf16 else "fp32"}
