"""The policy tick (one controller iteration's inference: encoder on both wrist views +
DDIM-10 with K samples, batch = one observation) under the options the issue lists,
against the plain ``torch.no_grad`` baseline in the same run. Prints JSON.

    python bench/bench_tick.py [--checkpoint checkpoints/generalist.safetensors] [--out F]

Rows: the shipped checkpoint (its width) and a width-64 (ResNet18) model with random
weights (speed does not depend on the weights); each under no_grad, inference_mode,
channels_last + inference_mode. Rounds alternate the variants, so a load change on the
machine hits them alike; medians of the rounds' medians, milliseconds. `max_abs_diff` is
the largest difference of the Δp samples from the baseline's (same generator seed).
"""
from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from policy.checkpoint import DEFAULT_CHECKPOINT, load_checkpoint  # noqa: E402
from policy.model import DeltaPolicy, PolicyConfig, compute_delta_stats  # noqa: E402

VARIANTS = ("no_grad", "inference_mode", "channels_last+inference_mode")


def tick(pol: DeltaPolicy, x: torch.Tensor, variant: str, k: int) -> torch.Tensor:
    g = torch.Generator().manual_seed(0)
    with torch.no_grad() if variant == "no_grad" else torch.inference_mode():
        return pol.predict(x, n_samples=k, ddim_steps=10, generator=g)


def measure(pol: DeltaPolicy, k: int, rounds: int, repeats: int) -> dict:
    x = torch.from_numpy(np.random.default_rng(0).integers(0, 255, size=(1, 2, 3, pol.cfg.image_size,
                                                                          pol.cfg.image_size), dtype=np.uint8))
    ref = tick(pol, x, "no_grad", k)
    ms: dict[str, list[float]] = {v: [] for v in VARIANTS}
    diff: dict[str, float] = {}
    for _ in range(rounds):
        for v in VARIANTS:
            pol.to(memory_format=torch.channels_last if v.startswith("channels_last") else torch.contiguous_format)
            for _ in range(3):
                out = tick(pol, x, v, k)
            diff[v] = float((out - ref).abs().max())
            ts = []
            for _ in range(repeats):
                t = time.perf_counter()
                tick(pol, x, v, k)
                ts.append((time.perf_counter() - t) * 1000)
            ms[v].append(statistics.median(ts))
    pol.to(memory_format=torch.contiguous_format)
    return {v: {"ms": round(statistics.median(ms[v]), 2), "max_abs_diff": diff[v]} for v in VARIANTS}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--checkpoint", default=str(DEFAULT_CHECKPOINT))
    ap.add_argument("--samples", type=int, default=8)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--repeats", type=int, default=20)
    ap.add_argument("--out", default=None)
    a = ap.parse_args()
    torch.set_num_threads(a.threads)
    shipped, _ = load_checkpoint(a.checkpoint, device="cpu")
    torch.manual_seed(0)
    wide = DeltaPolicy(PolicyConfig(width=64)).eval()
    wide.set_normalization(compute_delta_stats(np.random.default_rng(1).normal(size=(100, 4)).astype(np.float32)))
    res = {"torch": torch.__version__, "threads": a.threads, "n_samples": a.samples, "ddim_steps": 10,
           "rows": [{"model": f"shipped ({Path(a.checkpoint).name}, width {shipped.cfg.width})",
                     **measure(shipped.eval(), a.samples, a.rounds, a.repeats)},
                    {"model": "width 64 (ResNet18), random weights", **measure(wide, a.samples, a.rounds, a.repeats)}]}
    text = json.dumps(res, indent=1)
    print(text)
    if a.out:
        from sim.files import atomic_write_text

        atomic_write_text(a.out, text + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
