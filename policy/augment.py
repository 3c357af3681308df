"""Batch image augmentation in torch for the Δp policy (SPEC §5, paper §III-D).

Everything runs on whole batches on the images' device (CPU or CUDA); each image of each
view draws its own parameters, so the two wrist views of one sample are augmented
independently (the policy must not rely on the two views sharing colour or registration).

Colour (the paper's "strong jittering, random grayscale"): brightness, contrast, saturation
and hue are all (per image) affine maps of the RGB vector, so they are composed into one
3×3 matrix + offset and applied with a single batched matmul (no HSV round trip, so it is
cheap on CPU). Differences from torchvision's ``ColorJitter``: a fixed
order (brightness → contrast → saturation → hue → grayscale), hue rotated in YIQ space (a
linear approximation of the HSV hue shift) and a single clamp to [0, 1] at the end instead
of one after each step.

Geometry: pad by ``shift_px`` (edge replicate, so no black borders the network could key
on) and crop back at a random integer offset: a shift of up to ±``shift_px`` pixels per
image. Shifts are small on purpose: a shifted view looks like a slightly mis-aimed camera,
which is label noise for a millimetre-precise regressor (at 96 px, 4 px ≈ 4 % of the view).

Shapes: ``(B, V, 3, H, W)`` (or ``(N, 3, H, W)``) uint8 in [0, 255] or float in [0, 1] →
same shape, float32 in [0, 1].
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import torch
import torch.nn.functional as F

# Rec. 601 luma, as torchvision's rgb_to_grayscale.
_LUMA = (0.299, 0.587, 0.114)
# RGB -> YIQ (FCC); rows Y, I, Q.
_RGB2YIQ = ((0.299, 0.587, 0.114), (0.595716, -0.274453, -0.321263), (0.211456, -0.522591, 0.311135))


@dataclass
class AugmentConfig:
    """Training-time augmentation. ``enabled=False`` switches everything off;
    ``color=False`` is the paper's "no colour augmentation" ablation (keeps shifts).

    brightness/contrast/saturation: factor drawn from U[max(0, 1-a), 1+a].
    hue: shift drawn from U[-hue, hue] in turns (torchvision semantics, max 0.5).
    grayscale_p: probability that an image is converted to grayscale (3 equal channels).
    shift_px: maximum random translation in pixels (pad-and-crop), 0 = none.
    """

    enabled: bool = True
    color: bool = True
    brightness: float = 0.4
    contrast: float = 0.4
    saturation: float = 0.6
    hue: float = 0.1
    grayscale_p: float = 0.2
    shift_px: int = 4

    def __post_init__(self):
        for name in ("brightness", "contrast", "saturation"):
            if getattr(self, name) < 0:
                raise ValueError(f"AugmentConfig.{name} must be >= 0")
        if not 0.0 <= self.hue <= 0.5:
            raise ValueError("AugmentConfig.hue must be in [0, 0.5]")
        if not 0.0 <= self.grayscale_p <= 1.0:
            raise ValueError("AugmentConfig.grayscale_p must be in [0, 1]")
        if self.shift_px < 0:
            raise ValueError("AugmentConfig.shift_px must be >= 0")


def to_float(images: torch.Tensor) -> torch.Tensor:
    """uint8 [0, 255] → float32 [0, 1]; float input is passed through as float32."""
    if images.dtype == torch.uint8:
        return images.to(torch.float32).div_(255.0)
    return images.to(torch.float32)


def _uniform(n: int, lo: float, hi: float, gen, device) -> torch.Tensor:
    return torch.rand(n, generator=gen, device=device) * (hi - lo) + lo


def color_matrices(n: int, cfg: AugmentConfig, gen: torch.Generator | None, device) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Draw per-image colour transforms ``y = M·x + k·mean_luma(x)·1`` then grayscale.

    With brightness b, contrast c, saturation s, hue h (torchvision semantics):
    brightness ``x·b``; contrast ``c·(b·x) + (1-c)·b·m`` (m = mean luma of x); saturation
    and hue are linear maps that fix grey vectors, so the contrast offset passes through
    them unchanged. Hence ``M = H(h)·S(s)·(b·c)`` and ``k = (1-c)·b``.

    Returns ``(M (n, 3, 3), k (n,), gray (n,) bool)``.
    """
    eye = torch.eye(3, device=device).expand(n, 3, 3)
    b = _uniform(n, max(0.0, 1 - cfg.brightness), 1 + cfg.brightness, gen, device)
    c = _uniform(n, max(0.0, 1 - cfg.contrast), 1 + cfg.contrast, gen, device)
    s = _uniform(n, max(0.0, 1 - cfg.saturation), 1 + cfg.saturation, gen, device)
    h = _uniform(n, -cfg.hue, cfg.hue, gen, device)
    gray = torch.rand(n, generator=gen, device=device) < cfg.grayscale_p

    luma = torch.tensor(_LUMA, device=device)
    G = luma.view(1, 3).expand(3, 3)  # every output channel = luma
    S = s.view(n, 1, 1) * eye + (1 - s).view(n, 1, 1) * G  # blend with grayscale
    # hue: rotate the chroma (I, Q) plane of YIQ by 2π·h; the luma axis stays fixed.
    T = torch.tensor(_RGB2YIQ, device=device)
    Tinv = torch.linalg.inv(T)
    th = 2 * math.pi * h
    R = torch.zeros(n, 3, 3, device=device)
    R[:, 0, 0] = 1
    R[:, 1, 1] = torch.cos(th)
    R[:, 1, 2] = -torch.sin(th)
    R[:, 2, 1] = torch.sin(th)
    R[:, 2, 2] = torch.cos(th)
    M = (Tinv @ R @ T) @ S * (b * c).view(n, 1, 1)
    return M, (1 - c) * b, gray


def augment(images: torch.Tensor, cfg: AugmentConfig, generator: torch.Generator | None = None) -> torch.Tensor:
    """Augment a batch of images; see the module docstring.

    Args:
        images: ``(B, V, 3, H, W)`` or ``(N, 3, H, W)``, uint8 or float in [0, 1].
        cfg: what to apply.
        generator: torch.Generator on the images' device, for reproducible draws.
    Returns:
        float32 tensor of the same shape, values in [0, 1].
    """
    x = to_float(images)
    if not cfg.enabled:
        return x
    shape = x.shape
    if x.dim() < 4 or shape[-3] != 3:
        raise ValueError(f"expected (..., 3, H, W) images, got {tuple(shape)}")
    x = x.reshape(-1, 3, shape[-2], shape[-1])
    n, _, hh, ww = x.shape
    dev = x.device

    if cfg.color:
        M, k, gray = color_matrices(n, cfg, generator, dev)
        luma = torch.tensor(_LUMA, device=dev)
        flat = x.reshape(n, 3, -1)
        m = torch.einsum("c,ncp->n", luma, flat) / flat.shape[-1]  # mean luma per image
        y = torch.baddbmm((k * m).view(n, 1, 1).expand(n, 3, 1), M, flat)
        if gray.any():
            g = torch.einsum("c,ncp->np", luma, y).unsqueeze(1).expand(n, 3, -1)
            y = torch.where(gray.view(n, 1, 1), g, y)
        x = y.reshape(n, 3, hh, ww).clamp_(0.0, 1.0)

    s = int(cfg.shift_px)
    if s > 0:
        padded = F.pad(x, (s, s, s, s), mode="replicate")
        dy = torch.randint(0, 2 * s + 1, (n,), generator=generator, device=dev).tolist()
        dx = torch.randint(0, 2 * s + 1, (n,), generator=generator, device=dev).tolist()
        # A Python loop of views + one stack measured ~4x faster on CPU than one
        # advanced-indexing gather (4 vs 19 ms for 128 images at 96 px).
        x = torch.stack([padded[i, :, dy[i]:dy[i] + hh, dx[i]:dx[i] + ww] for i in range(n)])
    return x.reshape(shape)
