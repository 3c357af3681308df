"""Policy checkpoints and resumable training state — safetensors + JSON, never pickle.

Layout for a checkpoint ``CKPT = runs/gen/policy`` (any path ending in ``.safetensors``):

``policy.safetensors``
    The weights (``DeltaPolicy.state_dict()``; after training these are the EMA weights),
    float32, or float16 when saved with ``fp16=True`` (the shipped file is then half the
    size; every floating tensor except the Δp normalisation buffers is cast to fp16 on save
    and back to fp32 on load). The safetensors header metadata repeats the config so the
    file is self-describing.
``policy.json`` (the sidecar, "CKPT.json")
    ``format``, ``format_version``, ``weights_file``, ``weights_sha256`` (ties the sidecar to
    exactly one weights file), ``dtype``, ``config`` (PolicyConfig), ``norm_stats``
    (Δp statistics, m / rad), ``code_version`` (``git describe`` or the package version),
    ``created_utc``, ``n_params``, ``train_summary``, ``data_recipe``.
``policy.train/`` (the sidecar dir: full training state, for resume)
    ``state.json`` — the commit point: step, seeds, configs, optimizer param groups and
    non-tensor state, the name of the tensor file; ``state-<step>.safetensors`` — raw
    weights, EMA weights, optimizer tensors, RNG states (uint8 tensors).

Every file is written atomically: to a temporary file in the same directory, flushed,
``fsync``-ed, then ``os.replace``-d over the target, and the directory fsync-ed. The
sidecar is written after the weights, and ``state.json`` after its tensor file, so a crash
leaves either the previous consistent pair or a sha256 mismatch that :func:`load_checkpoint`
reports (it never loads a half-written file silently).
"""
from __future__ import annotations

import datetime as _dt
import functools
import hashlib
import json
import os
import subprocess
from pathlib import Path
from typing import Any

import torch
from safetensors import SafetensorError
from safetensors.torch import load as st_load
from safetensors.torch import save as st_save

from .model import DeltaPolicy, PolicyConfig

CKPT_FORMAT = "easyinsert-policy"
STATE_FORMAT = "easyinsert-train-state"
FORMAT_VERSION = 1
# Tensors kept in fp32 even in an fp16 checkpoint: Δp normalisation must be exact.
_KEEP_FP32 = ("norm_center", "norm_scale")


# The shipped generalist: what `studio eval`, fine-tuning and the studio use by default.
DEFAULT_CHECKPOINT = Path(__file__).resolve().parents[1] / "checkpoints" / "generalist.safetensors"


class CheckpointError(RuntimeError):
    """A checkpoint is missing, corrupt, or does not match its sidecar / config."""


# -- paths -----------------------------------------------------------------------------------
def weights_path(ckpt: str | os.PathLike) -> Path:
    """Normalise a checkpoint name (``X``, ``X.safetensors`` or ``X.json``) to ``X.safetensors``."""
    p = Path(ckpt)
    if p.suffix in (".json", ".train"):
        p = p.with_suffix("")
    if p.suffix != ".safetensors":
        p = p.with_name(p.name + ".safetensors")
    return p


def sidecar_path(ckpt: str | os.PathLike) -> Path:
    return weights_path(ckpt).with_suffix(".json")


def state_dir(ckpt: str | os.PathLike) -> Path:
    return weights_path(ckpt).with_suffix(".train")


# -- atomic IO: one helper for the whole tree (sim/files.py) ----------------------------------
from sim.files import atomic_write_bytes, atomic_write_json  # noqa: E402,F401  (re-exported)
from sim.files import json_default as _json_default  # noqa: E402,F401


def _sha256(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


@functools.lru_cache(maxsize=1)
def source_digest() -> str:
    """sha256 (first 16 hex) over the simulator, data and policy sources and the object
    library: what a simulated result depends on, unlike ``code_version``, which any commit
    (or a results file being rewritten) changes."""
    import hashlib

    root = Path(__file__).resolve().parents[1]
    h = hashlib.sha256()
    for sub in ("sim", "data", "policy"):
        for f in sorted((root / sub).rglob("*")):
            if f.is_file() and f.suffix in (".py", ".toml", ".json") and "__pycache__" not in f.parts:
                h.update(str(f.relative_to(root)).encode())
                h.update(f.read_bytes())
    return h.hexdigest()[:16]


@functools.lru_cache(maxsize=1)
def code_version() -> str:
    """``git describe --always --dirty`` of the source tree, else the package version."""
    here = Path(__file__).resolve().parent
    try:
        r = subprocess.run(["git", "describe", "--always", "--dirty", "--tags"], cwd=here,
                           capture_output=True, text=True, timeout=5)
        if r.returncode == 0 and r.stdout.strip():
            return "git:" + r.stdout.strip()
    except (OSError, subprocess.SubprocessError):
        pass
    try:
        from importlib.metadata import version
        return "pkg:" + version("easyinsert-studio")
    except Exception:  # noqa: BLE001 - not installed as a package
        return "unknown"


def _read_json(path: Path, what: str) -> dict[str, Any]:
    if not path.is_file():
        raise CheckpointError(f"{what} not found: {path}")
    try:
        obj = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise CheckpointError(f"{what} {path} is not valid JSON (corrupt or truncated?): {e}") from e
    if not isinstance(obj, dict):
        raise CheckpointError(f"{what} {path} is not a JSON object")
    return obj


def _read_tensors(path: Path, what: str, sha256: str | None) -> dict[str, torch.Tensor]:
    if not path.is_file():
        raise CheckpointError(f"{what} not found: {path}")
    data = path.read_bytes()
    if sha256 is not None and _sha256(data) != sha256:
        raise CheckpointError(
            f"{what} {path} does not match its sidecar (sha256 differs): the files come from different "
            f"saves (an interrupted save?) or the weights are corrupt"
        )
    try:
        return st_load(data)
    except (SafetensorError, ValueError, RuntimeError) as e:
        raise CheckpointError(f"{what} {path} is not a readable safetensors file (corrupt?): {e}") from e


# -- policy checkpoint ---------------------------------------------------------------------------
def save_checkpoint(path: str | os.PathLike, policy: DeltaPolicy, *, fp16: bool = False,
                    train_summary: dict[str, Any] | None = None,
                    data_recipe: dict[str, Any] | None = None) -> Path:
    """Save ``policy`` (weights + sidecar) atomically; returns the weights path."""
    wp = weights_path(path)
    if policy.norm_stats is None:
        raise CheckpointError("refusing to save a policy without Δp normalisation stats (set_normalization)")
    tensors: dict[str, torch.Tensor] = {}
    for k, v in policy.state_dict().items():
        v = v.detach().to("cpu")
        if fp16 and v.is_floating_point() and not k.endswith(_KEEP_FP32):
            v = v.to(torch.float16)
        tensors[k] = v.contiguous()
    cfg = policy.cfg.to_dict()
    data = st_save(tensors, metadata={"format": CKPT_FORMAT, "config": json.dumps(cfg)})
    meta = {
        "format": CKPT_FORMAT,
        "format_version": FORMAT_VERSION,
        "weights_file": wp.name,
        "weights_sha256": _sha256(data),
        "dtype": "float16" if fp16 else "float32",
        "config": cfg,
        "norm_stats": policy.norm_stats,
        "code_version": code_version(),
        "created_utc": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
        "n_params": int(sum(p.numel() for p in policy.parameters())),
        "train_summary": train_summary or {},
        "data_recipe": data_recipe or {},
    }
    atomic_write_bytes(wp, data)
    atomic_write_json(sidecar_path(wp), meta)
    return wp


def read_meta(path: str | os.PathLike) -> dict[str, Any]:
    """The sidecar of a checkpoint, validated for format (does not read the weights)."""
    sp = sidecar_path(path)
    meta = _read_json(sp, "checkpoint sidecar")
    if meta.get("format") != CKPT_FORMAT:
        raise CheckpointError(f"{sp}: not an EasyInsert policy checkpoint (format={meta.get('format')!r})")
    if int(meta.get("format_version", 0)) > FORMAT_VERSION:
        raise CheckpointError(f"{sp}: format_version {meta['format_version']} is newer than this code ({FORMAT_VERSION})")
    for key in ("config", "norm_stats", "weights_sha256"):
        if key not in meta:
            raise CheckpointError(f"{sp}: sidecar lacks {key!r}")
    return meta


def _load_into(model: torch.nn.Module, tensors: dict[str, torch.Tensor], where: Path) -> None:
    """Strict load with an error that names missing/unexpected/mis-shaped tensors."""
    own = model.state_dict()
    missing = sorted(set(own) - set(tensors))
    unexpected = sorted(set(tensors) - set(own))
    shapes = [f"{k}: file {tuple(tensors[k].shape)} vs model {tuple(own[k].shape)}"
              for k in own if k in tensors and tuple(tensors[k].shape) != tuple(own[k].shape)]
    if missing or unexpected or shapes:
        parts = []
        if missing:
            parts.append(f"missing {missing[:5]}{' …' if len(missing) > 5 else ''}")
        if unexpected:
            parts.append(f"unexpected {unexpected[:5]}{' …' if len(unexpected) > 5 else ''}")
        if shapes:
            parts.append(f"shape mismatch {shapes[:3]}")
        raise CheckpointError(f"{where}: weights do not match the model config: " + "; ".join(parts))
    model.load_state_dict({k: v.to(own[k].dtype) for k, v in tensors.items()}, strict=True)


def load_checkpoint(path: str | os.PathLike, device: str | torch.device = "cpu",
                    verify: bool = True) -> tuple[DeltaPolicy, dict[str, Any]]:
    """Load a policy checkpoint → (policy in fp32 on ``device``, sidecar dict).

    Raises :class:`CheckpointError` naming the problem (missing file, invalid JSON, wrong
    format, sha mismatch between sidecar and weights, corrupt safetensors, weights that do
    not fit the config). ``verify=False`` skips the sha256 check.
    """
    wp = weights_path(path)
    meta = read_meta(wp)
    try:
        cfg = PolicyConfig.from_dict(meta["config"])
    except (TypeError, ValueError) as e:
        raise CheckpointError(f"{sidecar_path(wp)}: invalid config: {e}") from e
    tensors = _read_tensors(wp, "checkpoint weights", meta["weights_sha256"] if verify else None)
    policy = DeltaPolicy(cfg)
    _load_into(policy, tensors, wp)
    policy.norm_stats = meta["norm_stats"]
    policy.eval()
    return policy.to(device), meta


# -- training state ------------------------------------------------------------------------------
def _flatten_optimizer(opt: torch.optim.Optimizer) -> tuple[dict[str, torch.Tensor], dict[str, Any]]:
    sd = opt.state_dict()
    tensors: dict[str, torch.Tensor] = {}
    scalars: dict[str, Any] = {}
    for pid, st in sd["state"].items():
        for k, v in st.items():
            if torch.is_tensor(v):
                tensors[f"opt.{pid}.{k}"] = v.detach().to("cpu").contiguous()
            else:
                scalars[f"{pid}.{k}"] = v
    return tensors, {"param_groups": sd["param_groups"], "scalars": scalars}


def _unflatten_optimizer(tensors: dict[str, torch.Tensor], js: dict[str, Any]) -> dict[str, Any]:
    state: dict[int, dict[str, Any]] = {}
    for k, v in tensors.items():
        if k.startswith("opt."):
            _, pid, name = k.split(".", 2)
            state.setdefault(int(pid), {})[name] = v
    for k, v in js.get("scalars", {}).items():
        pid, name = k.split(".", 1)
        state.setdefault(int(pid), {})[name] = v
    groups = []
    for g in js["param_groups"]:
        g = dict(g)
        if isinstance(g.get("betas"), list):
            g["betas"] = tuple(g["betas"])
        groups.append(g)
    return {"state": state, "param_groups": groups}


def save_train_state(ckpt: str | os.PathLike, *, step: int, model: torch.nn.Module,
                     optimizer: torch.optim.Optimizer, generator: torch.Generator,
                     ema: torch.nn.Module | None = None, meta: dict[str, Any] | None = None) -> Path:
    """Write the full training state to ``state_dir(ckpt)``; ``state.json`` commits it.

    Tensors: ``model.*`` (fp32 raw weights), ``ema.*``, ``opt.<param id>.<name>``,
    ``rng.gen`` (the training generator: augmentation, timesteps, noise),
    ``rng.torch_cpu`` and, on CUDA, ``rng.cuda``. ``meta`` (JSON) is stored as given plus
    the step, optimizer groups and format.
    """
    d = state_dir(ckpt)
    tensors: dict[str, torch.Tensor] = {f"model.{k}": v.detach().to("cpu").contiguous()
                                        for k, v in model.state_dict().items()}
    if ema is not None:
        tensors.update({f"ema.{k}": v.detach().to("cpu").contiguous() for k, v in ema.state_dict().items()})
    opt_t, opt_js = _flatten_optimizer(optimizer)
    tensors.update(opt_t)
    tensors["rng.gen"] = generator.get_state()
    tensors["rng.torch_cpu"] = torch.get_rng_state()
    if torch.cuda.is_available() and generator.device.type == "cuda":
        tensors["rng.cuda"] = torch.cuda.get_rng_state(generator.device)
    data = st_save(tensors, metadata={"format": STATE_FORMAT})
    fname = f"state-{int(step):08d}.safetensors"
    atomic_write_bytes(d / fname, data)
    js = dict(meta or {})
    js.update({"format": STATE_FORMAT, "format_version": FORMAT_VERSION, "step": int(step),
               "tensors_file": fname, "tensors_sha256": _sha256(data), "optimizer": opt_js,
               "has_ema": ema is not None, "code_version": code_version(),
               "saved_utc": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")})
    atomic_write_json(d / "state.json", js)
    for old in d.glob("state-*.safetensors"):  # keep only the committed one
        if old.name != fname:
            try:
                old.unlink()
            except OSError:
                pass
    return d / "state.json"


def read_train_state(ckpt: str | os.PathLike) -> dict[str, Any] | None:
    """The committed ``state.json`` of a run, or None when there is no training state."""
    p = state_dir(ckpt) / "state.json"
    if not p.exists():
        return None
    js = _read_json(p, "training state")
    if js.get("format") != STATE_FORMAT:
        raise CheckpointError(f"{p}: not an EasyInsert training state (format={js.get('format')!r})")
    return js


def restore_train_state(ckpt: str | os.PathLike, js: dict[str, Any], *, model: torch.nn.Module,
                        optimizer: torch.optim.Optimizer, generator: torch.Generator,
                        ema: torch.nn.Module | None = None) -> None:
    """Load the tensors that ``js`` (from :func:`read_train_state`) commits into the given
    objects, in place. The model/optimizer must have been built from the same configs."""
    d = state_dir(ckpt)
    t = _read_tensors(d / js["tensors_file"], "training state tensors", js.get("tensors_sha256"))
    _load_into(model, {k[6:]: v for k, v in t.items() if k.startswith("model.")}, d)
    if ema is not None:
        if not js.get("has_ema"):
            raise CheckpointError(f"{d}: training state has no EMA weights but EMA is enabled")
        _load_into(ema, {k[4:]: v for k, v in t.items() if k.startswith("ema.")}, d)
    try:
        optimizer.load_state_dict(_unflatten_optimizer(t, js["optimizer"]))
    except (ValueError, KeyError) as e:
        raise CheckpointError(f"{d}: optimizer state does not match the model: {e}") from e
    generator.set_state(t["rng.gen"])
    torch.set_rng_state(t["rng.torch_cpu"])
    if "rng.cuda" in t and generator.device.type == "cuda":
        torch.cuda.set_rng_state(t["rng.cuda"], generator.device)
