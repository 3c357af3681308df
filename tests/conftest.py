import os

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np  # noqa: E402
import pytest  # noqa: E402


@pytest.fixture(scope="session")
def tiny_ckpt(tmp_path_factory):
    """An untrained (random-weight) policy checkpoint with plausible Δp normalisation:
    enough to drive every code path that loads and runs a policy, fast."""
    import torch

    from policy.checkpoint import save_checkpoint
    from policy.model import DeltaPolicy, PolicyConfig, compute_delta_stats

    torch.manual_seed(0)
    pol = DeltaPolicy(PolicyConfig(width=8, image_size=96, n_samples=2, hidden=32, cond_dim=32))
    rng = np.random.default_rng(0)
    pol.set_normalization(compute_delta_stats(rng.uniform([-0.1, -0.1, -0.12, -0.7], [0.1, 0.1, 0.0, 0.7], (100, 4))))
    path = tmp_path_factory.mktemp("ckpt") / "tiny.safetensors"
    save_checkpoint(path, pol)
    return path
