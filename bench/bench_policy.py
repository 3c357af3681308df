"""Benchmark of the Δp policy: inference tick and training throughput. Prints JSON.

    python bench/bench_policy.py                 # CPU (and CUDA too when available)
    python bench/bench_policy.py --device cpu --quick

Measures, on random data (speed does not depend on the content):
- ``tick``: one controller tick = encoder on both views + DDIM-10 with K samples, against
  DDPM over all T = 100 steps in the same run, and the mse head; at 96 and 128 px; median
  milliseconds over repeats after warm-up, batch = 1 observation.
- ``encoder``: ResNet18-GN forward, and forward + backward, in images/s at 96 px.
- ``train``: full training steps (augmentation, encoder on 2 views, diffusion loss, backward,
  AdamW, EMA update) in samples/s for batch 32 / 64 at 96 px, width 64 and 32, plus the
  implied samples and steps per hour (the budget of the shipped CPU pretraining).
"""
from __future__ import annotations

import argparse
import copy
import json
import platform
import statistics
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from policy.augment import augment  # noqa: E402
from policy.model import DeltaPolicy, PolicyConfig, compute_delta_stats  # noqa: E402
from policy.train import _ema_update, _param_groups, cpu_count  # noqa: E402


def log(*a):
    print(*a, file=sys.stderr, flush=True)


def sync(dev: torch.device):
    if dev.type == "cuda":
        torch.cuda.synchronize(dev)


def timed(fn, dev, repeats: int, warmup: int) -> list[float]:
    for _ in range(warmup):
        fn()
    sync(dev)
    out = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        sync(dev)
        out.append(time.perf_counter() - t)
    return out


def make_policy(dev: torch.device, **kw) -> DeltaPolicy:
    torch.manual_seed(0)
    m = DeltaPolicy(PolicyConfig(**kw))
    m.set_normalization(compute_delta_stats(torch.randn(256, 4).numpy() * 0.03))
    m = m.to(dev)
    if dev.type == "cuda":
        m = m.to(memory_format=torch.channels_last)
    return m.eval()


def bench_tick(dev, repeats, warmup, sizes, k):
    res = []
    for size in sizes:
        m = make_policy(dev, image_size=size)
        mse = make_policy(dev, image_size=size, head="mse")
        x = torch.randint(0, 256, (1, 2, 3, size, size), dtype=torch.uint8)
        g = torch.Generator(device=dev).manual_seed(0)
        row = {"image_size": size, "n_samples": k}
        with torch.no_grad():
            enc = timed(lambda: m.encode(m.preprocess(x)), dev, repeats, warmup)
        ddim = timed(lambda: m.predict(x, n_samples=k, ddim_steps=10, generator=g), dev, repeats, warmup)
        ddpm = timed(lambda: m.predict(x, n_samples=k, sampler="ddpm", generator=g), dev, max(3, repeats // 3), 1)
        msel = timed(lambda: mse.predict(x), dev, repeats, warmup)
        row.update({
            "encoder_2views_ms": 1000 * statistics.median(enc),
            "tick_ddim10_ms": 1000 * statistics.median(ddim),
            "tick_ddpm100_ms": 1000 * statistics.median(ddpm),
            "tick_mse_ms": 1000 * statistics.median(msel),
        })
        log("tick", row)
        res.append(row)
    return res


def bench_encoder(dev, repeats, warmup, batch=64, size=96, widths=(64, 32)):
    res = []
    for w in widths:
        m = make_policy(dev, width=w, image_size=size).encoder.train()
        x = torch.rand(batch, 3, size, size, device=dev)
        if dev.type == "cuda":
            x = x.contiguous(memory_format=torch.channels_last)
        with torch.no_grad():
            fwd = statistics.median(timed(lambda: m(x), dev, repeats, warmup))

        def fb():
            m.zero_grad(set_to_none=True)
            m(x).sum().backward()

        fwdbwd = statistics.median(timed(fb, dev, repeats, warmup))
        row = {"width": w, "image_size": size, "images_per_batch": batch,
               "fwd_images_per_s": batch / fwd, "fwd_bwd_images_per_s": batch / fwdbwd,
               "fwd_bwd_ms_per_batch": 1000 * fwdbwd}
        log("encoder", row)
        res.append(row)
    return res


def bench_train(dev, steps, batches, widths, size=96, amp=True):
    res = []
    for w in widths:
        for b in batches:
            m = make_policy(dev, width=w, image_size=size).train()
            ema = copy.deepcopy(m).requires_grad_(False)
            opt = torch.optim.AdamW(_param_groups(m, 1e-4), lr=1e-4)
            g = torch.Generator(device=dev).manual_seed(0)
            imgs = torch.randint(0, 256, (b, 2, 3, size, size), dtype=torch.uint8)
            dp = torch.randn(b, 4) * 0.03
            use_amp = amp and dev.type == "cuda"

            def step():
                x = m.preprocess(augment(imgs.to(dev), m.cfg.augment, g))
                with torch.autocast(device_type=dev.type, dtype=torch.bfloat16, enabled=use_amp):
                    loss = m.loss(x, dp.to(dev), g)
                opt.zero_grad(set_to_none=True)
                loss.backward()
                torch.nn.utils.clip_grad_norm_(m.parameters(), 1.0)
                opt.step()
                _ema_update(ema, m, 0.999)

            ts = timed(step, dev, steps, 1)
            dt = statistics.median(ts)
            row = {"width": w, "batch": b, "image_size": size, "amp_bf16": use_amp,
                   "step_ms": 1000 * dt, "samples_per_s": b / dt,
                   "samples_per_hour": 3600 * b / dt, "steps_per_hour": 3600 / dt}
            log("train", row)
            res.append(row)
    return res


def run(dev: torch.device, args) -> dict:
    if dev.type == "cpu":
        torch.set_num_threads(args.threads or cpu_count())
    q = args.quick
    out = {"device": str(dev),
           "device_name": torch.cuda.get_device_name(dev) if dev.type == "cuda" else platform.processor() or "cpu",
           "threads": torch.get_num_threads() if dev.type == "cpu" else None}
    out["tick"] = bench_tick(dev, 5 if q else args.repeats, 2, [96] if q else [96, 128], args.samples)
    out["encoder"] = bench_encoder(dev, 2 if q else 3, 1, widths=(64,) if q else (64, 32))
    tr_steps = 2 if q else args.train_steps
    if dev.type == "cuda":
        out["train"] = bench_train(dev, tr_steps * 3, [64, 256], [64], amp=True)
    else:
        out["train"] = bench_train(dev, tr_steps, [32] if q else [32, 64], (64,) if q else (64, 32))
    return out


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--device", default="auto", help="auto | cpu | cuda")
    ap.add_argument("--repeats", type=int, default=15)
    ap.add_argument("--train-steps", type=int, default=3)
    ap.add_argument("--samples", type=int, default=8, help="K diffusion samples per tick")
    ap.add_argument("--threads", type=int, default=0)
    ap.add_argument("--quick", action="store_true")
    args = ap.parse_args()
    if args.device.startswith("cuda") and not torch.cuda.is_available():
        sys.exit(f"bench_policy: --device {args.device}: torch {torch.__version__} sees no CUDA device")
    devs = []
    if args.device in ("auto", "cpu"):
        devs.append(torch.device("cpu"))
    if args.device == "cuda" or (args.device == "auto" and torch.cuda.is_available()):
        devs.append(torch.device("cuda"))
    result = {"torch": torch.__version__, "cpu_count": cpu_count(), "python": platform.python_version(),
              "runs": [run(d, args) for d in devs]}
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
