"""policy.widen: a 2x wider encoder that computes what the trained one did (Net2Net with
GroupNorm kept exact), and whose duplicated channels can learn apart."""
from __future__ import annotations

import numpy as np
import pytest
import torch

from policy.model import DeltaPolicy, PolicyConfig, compute_delta_stats
from policy.widen import channel_map, widen_policy

torch.set_num_threads(min(2, torch.get_num_threads()))


def _trained_like(width: int = 16, seed: int = 0, pool: str = "avg") -> DeltaPolicy:
    """A policy with every weight random (a fresh one has zeroed residual GroupNorms and a
    zeroed head output, which would hide a wrong channel map in layers that then contribute
    nothing, and give the encoder no gradient at all)."""
    torch.manual_seed(seed)
    stats = compute_delta_stats(np.random.default_rng(seed).normal(0, 0.01, (64, 4)))
    pol = DeltaPolicy(PolicyConfig(width=width, image_size=64, n_samples=4, pool=pool), norm_stats=stats)
    with torch.no_grad():
        for name, p in pol.named_parameters():
            if name.startswith("encoder.") and p.dim() == 1:
                p.copy_(torch.randn_like(p) * 0.5 + (1.0 if name.endswith("weight") else 0.0))
            elif not p.any():
                p.copy_(torch.randn_like(p) * 0.05)
    return pol.eval()


def test_channel_map_keeps_each_groupnorm_group_whole():
    m = channel_map(32)           # 2 groups of 16 -> 4 groups of 16
    assert m.tolist() == [*range(16), *range(16), *range(16, 32), *range(16, 32)]
    with pytest.raises(ValueError, match="groups of 16"):
        channel_map(24)


@pytest.mark.parametrize("pool", ["avg", "spatial"])
def test_the_wider_policy_computes_the_same_features_and_samples(pool):
    pol = _trained_like(pool=pool)
    wide = widen_policy(pol, seed=3)
    assert wide.cfg.width == 2 * pol.cfg.width and wide.encoder.out_dim == 2 * pol.encoder.out_dim
    x = torch.rand(3, 2, 3, 64, 64)
    with torch.no_grad():
        c0, c1 = pol.encode(x), wide.encode(x)
        assert torch.allclose(c0, c1, atol=1e-4), (c0 - c1).abs().max()
        imgs = (torch.rand(2, 2, 3, 64, 64) * 255).to(torch.uint8)
        s0 = pol.predict(imgs, generator=torch.Generator().manual_seed(5))
        s1 = wide.predict(imgs, generator=torch.Generator().manual_seed(5))
    assert torch.allclose(s0, s1, atol=1e-4), (s0 - s1).abs().max()
    # the check can fail: an even split reproduces the output too, a wrong map does not
    bad = widen_policy(pol, seed=3)
    with torch.no_grad():
        w = bad.encoder.layer2[0].conv1.weight
        w.copy_(w.roll(1, dims=1))
        assert not torch.allclose(pol.encode(x), bad.encode(x), atol=1e-3)


def test_duplicated_channels_get_different_gradients():
    wide = widen_policy(_trained_like(), seed=1).train()
    x = torch.rand(4, 2, 3, 64, 64)
    wide.loss(x, torch.randn(4, 4) * 0.01, generator=torch.Generator().manual_seed(0)).backward()
    g = wide.encoder.layer1[0].conv1.weight.grad      # out channels j and j + 16 copy one old channel
    assert g is not None and not torch.allclose(g[:16], g[16:32], atol=1e-7)
