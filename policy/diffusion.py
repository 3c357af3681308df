"""DDPM training and DDPM / DDIM sampling for a low-dimensional target (the normalised 4-D Δp).

Conventions (Ho et al. 2020; Song et al. 2021; as diffusers' schedulers used by Diffusion
Policy):
- ``T`` training steps, timesteps ``t ∈ {0, …, T-1}``; ``ᾱ_t = ∏_{s≤t} (1 - β_s)``.
- Squared-cosine schedule (Nichol & Dhariwal 2021, diffusers ``squaredcos_cap_v2``):
  ``β_t = min(1 - ᾱ(t+1)/ᾱ(t), 0.999)`` with ``ᾱ(t) = cos²(((t/T) + s)/(1 + s)·π/2)``.
- Forward process ``x_t = √ᾱ_t·x_0 + √(1-ᾱ_t)·ε``; the network predicts ε ("epsilon").
- ``x_0`` predictions are clipped to ``[-clip, clip]`` during sampling (targets normalised
  to [-1, 1] by min/max → clip 1.0), and ε is re-derived from the clipped ``x_0`` so the
  DDIM update stays self-consistent.
- DDPM: ancestral sampling through all T steps with the posterior variance β̃_t
  ("fixed_small"). DDIM: a strided subset of timesteps, ``eta = 0`` deterministic.
  ``eta = 1`` over all T steps reproduces DDPM exactly (a property the tests check).
- DDIM timesteps use "trailing" spacing (Lin et al. 2024): the first step is ``T-1``, where
  ``ᾱ ≈ 0`` matches the pure-noise start; "leading" (diffusers' default) starts at
  ``T - T/steps`` and so begins from a noise level the model never saw with zero signal.

The denoiser is any callable ``eps = denoiser(x_t (N, D), t (N,) long, cond (N, C))``.
Samplers take ``cond`` of shape ``(B, C)`` and ``n_samples = K`` and return ``(B, K, D)``;
the conditioning is repeated K times so the (expensive) encoder runs once per observation.
"""
from __future__ import annotations

import math
from typing import Callable

import torch
import torch.nn as nn

Denoiser = Callable[[torch.Tensor, torch.Tensor, torch.Tensor], torch.Tensor]


def squared_cosine_betas(train_steps: int, s: float = 0.008, max_beta: float = 0.999) -> torch.Tensor:
    """β_t, t = 0..T-1, of the squared-cosine schedule (float64)."""
    if train_steps < 2:
        raise ValueError(f"train_steps must be >= 2, got {train_steps}")

    def abar(u: float) -> float:
        return math.cos((u + s) / (1 + s) * math.pi / 2) ** 2

    T = train_steps
    betas = [min(1 - abar((i + 1) / T) / abar(i / T), max_beta) for i in range(T)]
    return torch.tensor(betas, dtype=torch.float64)


class NoiseSchedule(nn.Module):
    """Precomputed schedule tensors (float32 buffers, move with ``.to(device)``; not saved:
    they are a pure function of ``train_steps``).

    Args:
        train_steps: T (default 100 as Diffusion Policy).
        clip: bound for clipping predicted x_0 in normalised units; None disables.
    """

    def __init__(self, train_steps: int = 100, clip: float | None = 1.0):
        super().__init__()
        self.train_steps = int(train_steps)
        self.clip = clip
        betas = squared_cosine_betas(self.train_steps)
        alphas = 1.0 - betas
        abar = torch.cumprod(alphas, 0)
        abar_prev = torch.cat([torch.ones(1, dtype=torch.float64), abar[:-1]])
        # posterior q(x_{t-1} | x_t, x_0) variance and mean coefficients
        post_var = betas * (1 - abar_prev) / (1 - abar)
        coef_x0 = betas * abar_prev.sqrt() / (1 - abar)
        coef_xt = alphas.sqrt() * (1 - abar_prev) / (1 - abar)
        for name, v in dict(
            betas=betas, alphas=alphas, abar=abar, abar_prev=abar_prev,
            post_var=post_var, coef_x0=coef_x0, coef_xt=coef_xt,
        ).items():
            self.register_buffer(name, v.to(torch.float32), persistent=False)

    # -- training -------------------------------------------------------------------------
    def add_noise(self, x0: torch.Tensor, noise: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
        """x_t = √ᾱ_t x_0 + √(1-ᾱ_t) ε. x0, noise: (N, D); t: (N,) long."""
        a = self.abar[t].unsqueeze(-1)
        return a.sqrt() * x0 + (1 - a).sqrt() * noise

    def loss(self, denoiser: Denoiser, x0: torch.Tensor, cond: torch.Tensor,
             generator: torch.Generator | None = None, weight: torch.Tensor | None = None) -> torch.Tensor:
        """Epsilon-prediction MSE with t ~ U{0..T-1}. x0: (N, D) normalised; cond: (N, C).
        weight: optional (N, D) per-element weights (0 drops a term); the loss is their
        weighted mean."""
        n = x0.shape[0]
        t = torch.randint(0, self.train_steps, (n,), generator=generator, device=x0.device)
        noise = torch.randn(x0.shape, generator=generator, device=x0.device, dtype=x0.dtype)
        xt = self.add_noise(x0, noise, t)
        eps = denoiser(xt, t, cond)
        se = (eps.float() - noise) ** 2
        return torch.mean(se) if weight is None else (se * weight).sum() / weight.sum().clamp_min(1.0)

    # -- sampling helpers ------------------------------------------------------------------
    def _x0_eps(self, xt: torch.Tensor, eps: torch.Tensor, t: int) -> tuple[torch.Tensor, torch.Tensor]:
        a = self.abar[t]
        x0 = (xt - (1 - a).sqrt() * eps) / a.sqrt()
        if self.clip is not None:
            x0 = x0.clamp(-self.clip, self.clip)
            eps = (xt - a.sqrt() * x0) / (1 - a).sqrt()
        return x0, eps

    def ddim_timesteps(self, steps: int) -> list[int]:
        """Trailing spacing: e.g. T=100, steps=10 → [99, 89, …, 9]."""
        T = self.train_steps
        if not 1 <= steps <= T:
            raise ValueError(f"ddim steps must be in [1, {T}], got {steps}")
        return [int(round(T - i * T / steps)) - 1 for i in range(steps)]

    @staticmethod
    def _expand(cond: torch.Tensor, n_samples: int) -> torch.Tensor:
        return cond.repeat_interleave(n_samples, dim=0)

    @torch.no_grad()
    def sample_ddim(self, denoiser: Denoiser, cond: torch.Tensor, dim: int, n_samples: int = 1,
                    steps: int = 10, eta: float = 0.0,
                    generator: torch.Generator | None = None) -> torch.Tensor:
        """DDIM sampling. cond: (B, C) → (B, K, dim) normalised samples."""
        B = cond.shape[0]
        c = self._expand(cond, n_samples)
        x = torch.randn((B * n_samples, dim), generator=generator, device=cond.device)
        ts = self.ddim_timesteps(steps)
        for i, t in enumerate(ts):
            t_prev = ts[i + 1] if i + 1 < len(ts) else -1
            tt = torch.full((x.shape[0],), t, dtype=torch.long, device=x.device)
            eps = denoiser(x, tt, c).float()
            x0, eps = self._x0_eps(x, eps, t)
            a_t = self.abar[t]
            a_prev = self.abar[t_prev] if t_prev >= 0 else torch.ones((), device=x.device)
            sigma = eta * ((1 - a_prev) / (1 - a_t) * (1 - a_t / a_prev)).clamp(min=0).sqrt()
            x = a_prev.sqrt() * x0 + (1 - a_prev - sigma ** 2).clamp(min=0).sqrt() * eps
            if eta > 0 and t_prev >= 0:
                x = x + sigma * torch.randn(x.shape, generator=generator, device=x.device)
        return x.view(B, n_samples, dim)

    @torch.no_grad()
    def sample_ddpm(self, denoiser: Denoiser, cond: torch.Tensor, dim: int, n_samples: int = 1,
                    generator: torch.Generator | None = None) -> torch.Tensor:
        """Ancestral DDPM sampling through all T steps. cond: (B, C) → (B, K, dim)."""
        B = cond.shape[0]
        c = self._expand(cond, n_samples)
        x = torch.randn((B * n_samples, dim), generator=generator, device=cond.device)
        for t in range(self.train_steps - 1, -1, -1):
            tt = torch.full((x.shape[0],), t, dtype=torch.long, device=x.device)
            eps = denoiser(x, tt, c).float()
            x0, _ = self._x0_eps(x, eps, t)
            x = self.coef_x0[t] * x0 + self.coef_xt[t] * x
            if t > 0:
                x = x + self.post_var[t].sqrt() * torch.randn(x.shape, generator=generator, device=x.device)
        return x.view(B, n_samples, dim)


def timestep_embedding(t: torch.Tensor, dim: int, max_period: float = 10000.0) -> torch.Tensor:
    """Sinusoidal embedding of integer timesteps (N,) → (N, dim) (Transformer / DDPM style)."""
    half = dim // 2
    freqs = torch.exp(-math.log(max_period) * torch.arange(half, device=t.device, dtype=torch.float32) / half)
    args = t.float().unsqueeze(-1) * freqs.unsqueeze(0)
    emb = torch.cat([torch.sin(args), torch.cos(args)], dim=-1)
    if dim % 2:
        emb = torch.cat([emb, torch.zeros_like(emb[:, :1])], dim=-1)
    return emb
