"""Average the weights of checkpoints that share one architecture and one Δp normalisation
(a "model soup": e.g. a generalist and its continuation on fresh data), into a new checkpoint.

    .venv/bin/python tools/soup.py A.safetensors B.safetensors [--weights 0.5,0.5] --out OUT.safetensors

Valid for this model because it has no running statistics (GroupNorm, not BatchNorm): the
averaged weights are a complete model. The first checkpoint's sidecar config (its sampler
settings included) is kept; the data recipe records the ingredients, their sha256 and weights.
Refused with a message naming the difference: other architectures, other normalisation stats
(the outputs would mean different Δp), weights that are not positive or do not sum to 1.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import torch  # noqa: E402

from policy.checkpoint import load_checkpoint, save_checkpoint  # noqa: E402


def soup(paths: list[str], weights: list[float], out: str) -> Path:
    if len(paths) < 2 or len(weights) != len(paths):
        raise SystemExit("soup: give at least two checkpoints and one weight per checkpoint")
    if any(w <= 0 for w in weights) or abs(sum(weights) - 1.0) > 1e-6:
        raise SystemExit(f"soup: weights must be positive and sum to 1, got {weights}")
    loaded = [load_checkpoint(p) for p in paths]
    base, meta0 = loaded[0]
    for p, (pol, meta) in zip(paths[1:], loaded[1:]):
        if pol.cfg.architecture() != base.cfg.architecture():
            raise SystemExit(f"soup: {p} has another architecture: {pol.cfg.architecture()} vs "
                             f"{base.cfg.architecture()}")
        if meta["norm_stats"] != meta0["norm_stats"]:
            raise SystemExit(f"soup: {p} normalises Δp differently from {paths[0]} (norm_stats differ)")
    states = [pol.state_dict() for pol, _ in loaded]
    avg = {}
    for k, v in states[0].items():
        if v.is_floating_point():
            avg[k] = sum(w * s[k].to(torch.float32) for w, s in zip(weights, states)).to(v.dtype)
        else:
            avg[k] = v
    base.load_state_dict(avg, strict=True)
    recipe = {"soup_of": [{"checkpoint": str(p), "weights_sha256": m["weights_sha256"], "weight": w}
                          for p, (_, m), w in zip(paths, loaded, weights)],
              "built_by": "tools/soup.py " + " ".join(paths) + f" --weights {','.join(f'{w:g}' for w in weights)}"}
    return save_checkpoint(out, base, train_summary=meta0.get("train_summary"), data_recipe=recipe)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("checkpoints", nargs="+")
    ap.add_argument("--weights", default=None, help="comma-separated, one per checkpoint (default: equal)")
    ap.add_argument("--out", required=True)
    a = ap.parse_args()
    n = len(a.checkpoints)
    weights = [float(x) for x in a.weights.split(",")] if a.weights else [1.0 / n] * n
    p = soup(a.checkpoints, weights, a.out)
    print(f"soup: wrote {p}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
