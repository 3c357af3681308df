"""Widen a trained Δp policy's encoder by 2× without changing what it computes (Net2Net,
Chen et al. 2016, adapted to GroupNorm), so that a wider network can continue from a
trained one instead of starting from scratch (issue 13: the capacity lever).

Every encoder channel is duplicated. GroupNorm is kept exact by the channel order: with 16
channels per group at both widths (`policy.resnet.gn_groups`), old group g becomes new
groups 2g (the originals) and 2g + 1 (their copies), so both new groups hold exactly the
values of the old one and normalise them with the same mean and variance. A layer that
reads duplicated channels splits each old input weight between the two copies, r and 1 − r
with r drawn per channel in [0.25, 0.75]: the sum is the old weight (so the output is
unchanged) while the copies' gradients differ (an even split would keep them identical
forever). The Δp head, the normalisation and everything after the projection are copied.

Pure tensors in, tensors out: no IO (tools/widen.py reads and writes the checkpoints).
"""
from __future__ import annotations

import copy

import torch

from policy.model import N_VIEWS, DeltaPolicy
from policy.resnet import gn_groups

PER_GROUP = 16


def channel_map(c_old: int) -> torch.Tensor:
    """(2·c_old,) long: the old channel each new channel copies, group by group."""
    g = gn_groups(c_old)
    if g * PER_GROUP != c_old or gn_groups(2 * c_old) != 2 * g:
        raise ValueError(f"{c_old} channels are not whole groups of {PER_GROUP}: widening would change GroupNorm")
    j = torch.arange(2 * c_old)
    return PER_GROUP * (j // (2 * PER_GROUP)) + j % PER_GROUP


def split_weights(m: torch.Tensor, gen: torch.Generator) -> torch.Tensor:
    """(2·c,) the share of its old channel's weight each new input channel carries: r for
    one copy and 1 − r for the other, so the shares of one old channel sum to 1."""
    c = len(m) // 2
    r = 0.25 + 0.5 * torch.rand(c, generator=gen, dtype=torch.float64)
    share = torch.empty(len(m), dtype=torch.float64)
    first = torch.full((c,), -1, dtype=torch.long)
    for j, o in enumerate(m.tolist()):
        if first[o] < 0:
            first[o] = j
            share[j] = r[o]
        else:
            share[j] = 1.0 - r[o]
    return share


def widen_policy(policy: DeltaPolicy, seed: int = 0) -> DeltaPolicy:
    """A copy of `policy` with the encoder twice as wide (cfg.width · 2) that computes the
    same Δp samples for the same inputs and noise (to float rounding). Either pool: with
    ``"spatial"`` each view's features are the final map flattened channel-major, ``hw``
    cells per channel."""
    cfg = policy.cfg
    hw = policy.encoder.map_hw ** 2 if cfg.pool == "spatial" else 1
    new_cfg = copy.deepcopy(cfg)
    new_cfg.width = 2 * cfg.width
    wide = DeltaPolicy(new_cfg, norm_stats=policy.norm_stats)
    old = policy.state_dict()
    gen = torch.Generator().manual_seed(int(seed))
    maps: dict[int, torch.Tensor] = {}
    shares: dict[int, torch.Tensor] = {}

    def m_of(c: int) -> torch.Tensor:
        if c not in maps:
            maps[c] = channel_map(c)
            shares[c] = split_weights(maps[c], gen)
        return maps[c]

    new = {}
    for k, w in wide.state_dict().items():
        o = old[k]
        if k.startswith("encoder.") and o.dim() == 4:           # conv (out, in, kh, kw)
            mo = m_of(o.shape[0])
            if o.shape[1] == 3:                                  # the stem reads RGB: not duplicated
                new[k] = o[mo].clone()
            else:
                mi = m_of(o.shape[1])
                new[k] = (o[mo][:, mi] * shares[o.shape[1]].to(o.dtype).view(1, -1, 1, 1)).clone()
        elif k.startswith("encoder.") and o.dim() == 1 and o.shape != w.shape:   # GroupNorm affine
            new[k] = o[m_of(o.shape[0])].clone()
        elif k == "proj.0.weight":          # Linear reads [view0 | view1], each (channels, hw cells)
            f = o.shape[1] // N_VIEWS       # old features per view = channels * hw
            c = f // hw
            mi, sh = m_of(c), shares[c]
            cell = torch.arange(hw)
            per_view = (mi.view(-1, 1) * hw + cell.view(1, -1)).flatten()     # (2c * hw,)
            cols = torch.cat([v * f + per_view for v in range(N_VIEWS)])
            w_share = sh.view(-1, 1).expand(-1, hw).flatten().repeat(N_VIEWS)
            new[k] = (o[:, cols] * w_share.to(o.dtype).view(1, -1)).clone()
        else:
            if o.shape != w.shape:
                raise ValueError(f"{k}: no widening rule for shape {tuple(o.shape)} -> {tuple(w.shape)}")
            new[k] = o.clone()
    wide.load_state_dict(new)
    return wide.to(policy.device)
