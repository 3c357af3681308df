"""Widen a checkpoint's encoder 2x (policy.widen: Net2Net, GroupNorm kept exact) into a new
checkpoint that computes the same Δp, for a wider network to continue training from:

    .venv/bin/python tools/widen.py checkpoints/generalist.safetensors --out runs/wide/init.safetensors
    .venv/bin/studio train --init runs/wide/init.safetensors --data ... --out runs/wide/wide.safetensors

Before saving it checks on random images that the widened encoder's conditioning and the
samples (same noise) match the original's, and prints the largest difference.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import torch  # noqa: E402

from policy.checkpoint import load_checkpoint, save_checkpoint  # noqa: E402
from policy.widen import widen_policy  # noqa: E402


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("checkpoint")
    ap.add_argument("--out", required=True)
    ap.add_argument("--seed", type=int, default=0, help="draws the split of each duplicated channel's weights")
    a = ap.parse_args()
    pol, meta = load_checkpoint(a.checkpoint)
    pol.eval()
    try:
        wide = widen_policy(pol, seed=a.seed).eval()
    except ValueError as e:
        raise SystemExit(f"widen: {e}")
    S = pol.cfg.image_size
    imgs = (torch.rand(4, 2, 3, S, S, generator=torch.Generator().manual_seed(0)) * 255).to(torch.uint8)
    with torch.no_grad():
        x = pol.preprocess(imgs)
        d_cond = float((pol.encode(x) - wide.encode(x)).abs().max())
        s0 = pol.predict(imgs, generator=torch.Generator().manual_seed(1))
        s1 = wide.predict(imgs, generator=torch.Generator().manual_seed(1))
    d_mm = float((s0 - s1)[..., :3].abs().max()) * 1e3
    if d_mm > 0.01:
        raise SystemExit(f"widen: the widened policy's samples differ by {d_mm:.4f} mm: not function-preserving")
    recipe = {"widened_from": {"checkpoint": a.checkpoint, "weights_sha256": meta["weights_sha256"],
                               "width": pol.cfg.width, "seed": a.seed},
              "data_recipe_of_source": meta.get("data_recipe")}
    p = save_checkpoint(a.out, wide, train_summary=meta.get("train_summary"), data_recipe=recipe)
    print(json.dumps({"out": str(p), "width": [pol.cfg.width, wide.cfg.width],
                      "params": [sum(t.numel() for t in m.parameters()) for m in (pol, wide)],
                      "max_cond_diff": d_cond, "max_sample_diff_mm": d_mm}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
