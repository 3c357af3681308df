"""The Δp policy: two wrist views → Δp = p_goal ⊖ p (SPEC §1, §5; paper §III-D).

``DeltaPolicy`` = one ResNet18-GN encoder shared by both views (the same weights run on
view 0 "wrist_a" and view 1 "wrist_b"), the two pooled feature vectors concatenated in view
order (the position in the vector already tells the head which view is which, so no
separate view embedding is needed), a linear projection to the conditioning vector, and
one of two heads:

- ``"diffusion"``: a FiLM-conditioned residual MLP that predicts the noise ε added to the
  normalised 4-D Δp, with a sinusoidal timestep embedding; trained as DDPM (T = 100,
  squared-cosine), sampled with DDIM (default 10 steps, eta 0) or DDPM (all T steps).
  Several samples per observation give the spread shown in the UI as uncertainty.
- ``"mse"``: a residual MLP regressing the normalised Δp directly (the paper's ablation).

Units and frames: Δp = (Δx, Δy, Δz, Δψ) in metres / radians in the *current TCP yaw
frame* (SPEC §1). The network works on normalised Δp: ``(Δp - center) / scale`` per
component, where center/scale come from the training set (min/max → [-1, 1], the Diffusion
Policy default, or mean/std) and are stored as buffers in the weights *and* in the JSON
sidecar of every checkpoint.

Images: ``(B, 2, 3, H, W)`` uint8 RGB (the dataset item of docs/INTERFACES.md, batched).
Images whose size differs from ``cfg.image_size`` are resized (bilinear, antialiased)
inside :meth:`DeltaPolicy.preprocess`, so a dataset rendered at another resolution still works.

Known limitation: samples are averaged per component, so for a symmetric object whose true
Δψ sits at the wrap boundary ±π/n a bimodal set of yaw samples averages towards 0; the
controller's coarse phase (|Δψ| > 20°) rotates away from that boundary on the next tick.
"""
from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F

from .augment import AugmentConfig, to_float
from .diffusion import NoiseSchedule, timestep_embedding
from .resnet import ResNet18GN

DELTA_DIM = 4
N_VIEWS = 2


#: How the K diffusion samples of one observation become the controller's Δp (PolicyConfig.aggregate).
AGGREGATES = ("mean", "median", "trimmed")


@dataclass
class PolicyConfig:
    """Everything needed to rebuild a :class:`DeltaPolicy` (serialised with each checkpoint).

    Architecture: head ("diffusion" | "mse"), encoder ``width`` (64 = ResNet18), input
    ``image_size`` (px, square), ``cond_dim`` (projected image features), ``hidden`` and
    ``n_blocks`` of the head MLP, ``time_dim`` (timestep embedding).
    Diffusion: ``train_steps`` (T), ``ddim_steps`` and ``ddim_eta`` (defaults for
    :meth:`DeltaPolicy.predict`), ``n_samples`` (K per observation), ``clip_sample`` (bound
    on predicted x_0 in normalised units; 0 disables).
    Normalisation: ``norm`` = "minmax" (→ [-1, 1]) or "std" (zero mean, unit std).
    ``pool``: "avg" (global average of the encoder map) or "spatial" (the 3 x 3 map at 96 px
    kept, flattened). Training recipe carried with the model: ``augment`` (colour/shift flags),
    ``imagenet_weights`` (path of a local torchvision-format safetensors file, or None).
    Cameras the policy was trained on (set by training from its data; a workcell built to run
    the policy uses them, see :meth:`camera`): ``cam_fovy_deg`` (vertical fov, degrees) and
    ``cam_offsamples`` (MSAA samples). Checkpoints from before these fields had 90 and 0.
    Inference: ``aggregate``, how a controller reduces the K samples to one Δp (one of
    `AGGREGATES`: "mean", the per-component "median", or "trimmed", the mean of the half
    nearest the median; yaw always on its symmetry circle; policy.rollout.aggregate_delta).
    Checkpoints from before this field used the mean.
    """

    head: str = "diffusion"
    width: int = 64
    image_size: int = 96
    cond_dim: int = 256
    hidden: int = 256
    n_blocks: int = 3
    time_dim: int = 128
    train_steps: int = 100
    ddim_steps: int = 10
    ddim_eta: float = 0.0
    n_samples: int = 8
    clip_sample: float = 1.0
    norm: str = "minmax"
    augment: AugmentConfig = field(default_factory=AugmentConfig)
    imagenet_weights: str | None = None
    pool: str = "avg"
    cam_fovy_deg: float = 90.0
    cam_offsamples: int = 0
    aggregate: str = "mean"

    def __post_init__(self):
        if isinstance(self.augment, dict):
            self.augment = AugmentConfig(**self.augment)
        if self.head not in ("diffusion", "mse"):
            raise ValueError(f"PolicyConfig.head must be 'diffusion' or 'mse', got {self.head!r}")
        if self.pool not in ("avg", "spatial"):
            raise ValueError(f"PolicyConfig.pool must be 'avg' or 'spatial', got {self.pool!r}")
        if self.aggregate not in AGGREGATES:
            raise ValueError(f"PolicyConfig.aggregate must be one of {AGGREGATES}, got {self.aggregate!r}")
        if self.norm not in ("minmax", "std"):
            raise ValueError(f"PolicyConfig.norm must be 'minmax' or 'std', got {self.norm!r}")
        if not 32 <= self.image_size <= 512:
            raise ValueError(f"PolicyConfig.image_size must be in [32, 512] (96–224 intended), got {self.image_size}")
        if self.n_samples < 1 or self.ddim_steps < 1 or self.ddim_steps > self.train_steps:
            raise ValueError("PolicyConfig: need n_samples >= 1 and 1 <= ddim_steps <= train_steps")

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "PolicyConfig":
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = set(d) - known
        if unknown:
            raise ValueError(f"PolicyConfig: unknown fields {sorted(unknown)}")
        return cls(**d)

    def camera(self) -> dict[str, Any]:
        """WorkcellConfig fields that make the wrist views this policy was trained on."""
        return {"image_size": self.image_size, "cam_fovy_deg": self.cam_fovy_deg,
                "cam_offsamples": self.cam_offsamples}

    def architecture(self) -> dict[str, Any]:
        """The fields that determine the weight tensors (must match to load/fine-tune)."""
        return {k: getattr(self, k) for k in ("head", "width", "cond_dim", "hidden", "n_blocks", "time_dim", "pool")}


def compute_delta_stats(delta_p: np.ndarray) -> dict[str, Any]:
    """Per-component stats of Δp (N, 4) in m / rad, JSON-serialisable lists."""
    d = np.asarray(delta_p, dtype=np.float64).reshape(-1, DELTA_DIM)
    if len(d) == 0:
        raise ValueError("cannot compute Δp statistics of an empty dataset")
    return {
        "count": int(len(d)),
        "mean": d.mean(0).tolist(),
        "std": d.std(0).tolist(),
        "min": d.min(0).tolist(),
        "max": d.max(0).tolist(),
    }


def _center_scale(stats: dict[str, Any], norm: str) -> tuple[torch.Tensor, torch.Tensor]:
    if norm == "minmax":
        lo, hi = np.asarray(stats["min"]), np.asarray(stats["max"])
        center, scale = (hi + lo) / 2, (hi - lo) / 2
    else:
        center, scale = np.asarray(stats["mean"]), np.asarray(stats["std"])
    # A constant component (e.g. Δψ ≡ 0 on an all-round dataset): scale 1 keeps it finite.
    scale = np.where(scale > 1e-6, scale, 1.0)
    return torch.tensor(center, dtype=torch.float32), torch.tensor(scale, dtype=torch.float32)


class FiLMBlock(nn.Module):
    """Residual MLP block: h + W2·mish(W1·mish(FiLM(LN(h); cond))). The output layer is
    zero-initialised so every block starts as identity (stable early training)."""

    def __init__(self, dim: int, cond_dim: int):
        super().__init__()
        self.norm = nn.LayerNorm(dim, elementwise_affine=False)
        self.film = nn.Linear(cond_dim, 2 * dim)
        self.fc1 = nn.Linear(dim, dim)
        self.fc2 = nn.Linear(dim, dim)
        nn.init.zeros_(self.fc2.weight)
        nn.init.zeros_(self.fc2.bias)

    def forward(self, h: torch.Tensor, cond: torch.Tensor) -> torch.Tensor:
        scale, shift = self.film(cond).chunk(2, dim=-1)
        z = self.norm(h) * (1 + scale) + shift
        return h + self.fc2(F.mish(self.fc1(F.mish(z))))


class DiffusionHead(nn.Module):
    """ε-predictor over the normalised Δp: (x_t (N, 4), t (N,), cond (N, C)) → ε (N, 4)."""

    def __init__(self, cond_dim: int, hidden: int, n_blocks: int, time_dim: int):
        super().__init__()
        self.time_dim = time_dim
        self.time_mlp = nn.Sequential(nn.Linear(time_dim, time_dim), nn.Mish(), nn.Linear(time_dim, time_dim))
        self.inp = nn.Linear(DELTA_DIM, hidden)
        self.blocks = nn.ModuleList(FiLMBlock(hidden, cond_dim + time_dim) for _ in range(n_blocks))
        self.out = nn.Sequential(nn.LayerNorm(hidden), nn.Mish(), nn.Linear(hidden, DELTA_DIM))

    def forward(self, x: torch.Tensor, t: torch.Tensor, cond: torch.Tensor) -> torch.Tensor:
        c = torch.cat([cond, self.time_mlp(timestep_embedding(t, self.time_dim))], dim=-1)
        h = self.inp(x)
        for b in self.blocks:
            h = b(h, c)
        return self.out(h)


class MSEHead(nn.Module):
    """Direct regression of the normalised Δp: cond (N, C) → (N, 4)."""

    def __init__(self, cond_dim: int, hidden: int, n_blocks: int):
        super().__init__()
        self.inp = nn.Linear(cond_dim, hidden)
        self.blocks = nn.ModuleList(
            nn.Sequential(nn.LayerNorm(hidden), nn.Linear(hidden, hidden), nn.Mish(), nn.Linear(hidden, hidden))
            for _ in range(n_blocks)
        )
        self.out = nn.Sequential(nn.LayerNorm(hidden), nn.Mish(), nn.Linear(hidden, DELTA_DIM))

    def forward(self, cond: torch.Tensor) -> torch.Tensor:
        h = self.inp(cond)
        for b in self.blocks:
            h = h + b(h)
        return self.out(h)


class DeltaPolicy(nn.Module):
    """Dual-view Δp regressor; see the module docstring.

    Buffers ``norm_center`` / ``norm_scale`` (4,) float32 hold the Δp normalisation; call
    :meth:`set_normalization` with :func:`compute_delta_stats` output before training.
    ``norm_stats`` (a plain dict) keeps the full stats for the checkpoint sidecar.
    """

    def __init__(self, cfg: PolicyConfig, norm_stats: dict[str, Any] | None = None):
        super().__init__()
        self.cfg = cfg
        self.encoder = ResNet18GN(width=cfg.width, pool=cfg.pool, image_size=cfg.image_size)
        feat = self.encoder.out_dim * N_VIEWS
        cond_dim = cfg.cond_dim
        self.proj = nn.Sequential(nn.Linear(feat, cond_dim), nn.LayerNorm(cond_dim), nn.Mish())
        if cfg.head == "diffusion":
            self.head: nn.Module = DiffusionHead(cond_dim, cfg.hidden, cfg.n_blocks, cfg.time_dim)
            self.schedule = NoiseSchedule(cfg.train_steps, clip=cfg.clip_sample if cfg.clip_sample > 0 else None)
        else:
            self.head = MSEHead(cond_dim, cfg.hidden, cfg.n_blocks)
            self.schedule = None
        self.register_buffer("norm_center", torch.zeros(DELTA_DIM))
        self.register_buffer("norm_scale", torch.ones(DELTA_DIM))
        self.norm_stats: dict[str, Any] | None = None
        if norm_stats is not None:
            self.set_normalization(norm_stats)

    # -- normalisation -----------------------------------------------------------------------
    def set_normalization(self, stats: dict[str, Any]) -> None:
        """Set the Δp normalisation from ``compute_delta_stats`` output (m / rad)."""
        c, s = _center_scale(stats, self.cfg.norm)
        self.norm_center.copy_(c)
        self.norm_scale.copy_(s)
        self.norm_stats = json.loads(json.dumps(stats))  # deep copy, JSON-clean

    def _require_norm(self) -> None:
        if self.norm_stats is None:
            raise RuntimeError("DeltaPolicy has no Δp normalisation: call set_normalization(compute_delta_stats(...)) "
                               "or load a checkpoint")

    def normalize(self, delta_p: torch.Tensor) -> torch.Tensor:
        return (delta_p - self.norm_center) / self.norm_scale

    def denormalize(self, z: torch.Tensor) -> torch.Tensor:
        return z * self.norm_scale + self.norm_center

    # -- encoder -----------------------------------------------------------------------------
    @property
    def device(self) -> torch.device:
        return self.norm_center.device

    def preprocess(self, images: torch.Tensor) -> torch.Tensor:
        """uint8 or [0, 1] float (B, 2, 3, H, W) → float32 (B, 2, 3, S, S) on the model's
        device, S = cfg.image_size."""
        if images.dim() != 5 or images.shape[1] != N_VIEWS or images.shape[2] != 3:
            raise ValueError(f"expected images (B, {N_VIEWS}, 3, H, W), got {tuple(images.shape)}")
        x = to_float(images.to(self.device, non_blocking=True))
        S = self.cfg.image_size
        if x.shape[-2:] != (S, S):
            B = x.shape[0]
            x = F.interpolate(x.flatten(0, 1), size=(S, S), mode="bilinear", antialias=True, align_corners=False)
            x = x.view(B, N_VIEWS, 3, S, S)
        return x

    def encode(self, x: torch.Tensor) -> torch.Tensor:
        """Float images (B, 2, 3, S, S) in [0, 1] → conditioning (B, cond_dim). Both views go
        through the encoder as one batch of 2B images (same weights, one kernel launch)."""
        B = x.shape[0]
        xi = x.flatten(0, 1)
        if xi.is_cuda or self.encoder.conv1.weight.is_contiguous(memory_format=torch.channels_last):
            # a model in channels_last (CUDA, bf16 on CPU) gets NHWC input: no layout flips per layer
            xi = xi.contiguous(memory_format=torch.channels_last)
        f = self.encoder(xi).float().view(B, -1)  # (B, 2·F): [view0 | view1]
        with torch.autocast(device_type=f.device.type, enabled=False):
            return self.proj(f)

    # -- training ----------------------------------------------------------------------------
    def loss(self, x: torch.Tensor, delta_p: torch.Tensor, generator: torch.Generator | None = None,
             yaw_weight: torch.Tensor | None = None) -> torch.Tensor:
        """Training loss on (augmented) float images (B, 2, 3, S, S) and true Δp (B, 4) m/rad.
        Diffusion: ε-MSE at a random timestep; mse: MSE of the normalised Δp.
        yaw_weight: (B,) weight of each sample's Δψ term (0 drops it: round pairs; the
        x, y, z terms keep weight 1); None = all 1."""
        self._require_norm()
        cond = self.encode(x)
        z0 = self.normalize(delta_p.to(cond.device, torch.float32))
        # The head stays fp32 even under AMP: it is tiny, and sub-millimetre targets in
        # normalised units (~1e-2) would lose most of their bits in bf16.
        with torch.autocast(device_type=cond.device.type, enabled=False):
            cond = cond.float()
            w = None
            if yaw_weight is not None:
                w = torch.ones_like(z0)
                w[:, 3] = yaw_weight.to(z0.device, z0.dtype)
            if self.cfg.head == "diffusion":
                return self.schedule.loss(self.head, z0, cond, generator, weight=w)
            se = (self.head(cond).float() - z0) ** 2
            return torch.mean(se) if w is None else (se * w).sum() / w.sum()

    # -- inference ---------------------------------------------------------------------------
    @torch.no_grad()
    def predict(self, images: torch.Tensor | np.ndarray, n_samples: int | None = None,
                ddim_steps: int | None = None, sampler: str = "ddim",
                generator: torch.Generator | None = None) -> torch.Tensor:
        """Δp samples for a batch of observations.

        Args:
            images: (B, 2, 3, H, W) uint8 (or float in [0, 1]), torch or numpy.
            n_samples: K diffusion samples per observation (default cfg.n_samples); the
                mse head always returns K = 1.
            ddim_steps: DDIM steps (default cfg.ddim_steps); ignored for sampler="ddpm".
            sampler: "ddim" or "ddpm" (all cfg.train_steps steps).
            generator: torch.Generator on the model's device for reproducible samples.
        Returns:
            (B, K, 4) float32 CPU tensor, Δp in m / rad in the current TCP yaw frame.
        """
        self._require_norm()
        if isinstance(images, np.ndarray):
            images = torch.from_numpy(images)
        cond = self.encode(self.preprocess(images))
        if self.cfg.head == "mse":
            z = self.head(cond).float().unsqueeze(1)
        else:
            K = int(n_samples or self.cfg.n_samples)
            if sampler == "ddim":
                z = self.schedule.sample_ddim(self.head, cond, DELTA_DIM, K, int(ddim_steps or self.cfg.ddim_steps),
                                              self.cfg.ddim_eta, generator)
            elif sampler == "ddpm":
                z = self.schedule.sample_ddpm(self.head, cond, DELTA_DIM, K, generator)
            else:
                raise ValueError(f"sampler must be 'ddim' or 'ddpm', got {sampler!r}")
        return self.denormalize(z).cpu()

    @torch.no_grad()
    def predict_one(self, img_a: np.ndarray, img_b: np.ndarray, n_samples: int | None = None,
                    generator: torch.Generator | None = None) -> tuple[np.ndarray, np.ndarray]:
        """One observation (two (H, W, 3) uint8 RGB images, as in ``Sample.images``; (3, H, W)
        also accepted) → (mean (4,), spread (4,)) float64 numpy, m / rad. ``spread`` is the
        per-component std over the K samples (zeros for the mse head or K = 1)."""
        views = []
        for im in (img_a, img_b):
            t = torch.as_tensor(np.ascontiguousarray(im))
            if t.dim() != 3:
                raise ValueError(f"expected an (H, W, 3) image, got shape {tuple(t.shape)}")
            if t.shape[-1] == 3 and t.shape[0] != 3:
                t = t.permute(2, 0, 1)
            views.append(t)
        s = self.predict(torch.stack(views).unsqueeze(0), n_samples=n_samples, generator=generator)[0].double()
        spread = s.std(0, unbiased=False) if s.shape[0] > 1 else torch.zeros(DELTA_DIM, dtype=torch.float64)
        return s.mean(0).numpy(), spread.numpy()
