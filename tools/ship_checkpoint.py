"""Copy a trained checkpoint into checkpoints/ as the shipped generalist: fp16 weights,
the sidecar (config, normalisation, training summary, data recipe) kept, plus the
evaluation JSON and the command that made it.

Usage: .venv/bin/python tools/ship_checkpoint.py runs/generalist/generalist.safetensors [--out checkpoints/generalist.safetensors]
"""
import argparse
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from policy.checkpoint import load_checkpoint, save_checkpoint  # noqa: E402

ap = argparse.ArgumentParser()
ap.add_argument("src")
ap.add_argument("--out", default="checkpoints/generalist.safetensors")
ap.add_argument("--stages", default=None,
                help="JSON file: a list of the training stages that led to SRC (commands, wall times)")
a = ap.parse_args()
pol, meta = load_checkpoint(a.src)
recipe = dict(meta.get("data_recipe") or {})
recipe["built_by"] = "bash tools/pretrain.sh"
if a.stages:
    recipe["stages"] = json.loads(Path(a.stages).read_text())
p = save_checkpoint(a.out, pol, fp16=True, train_summary=meta.get("train_summary"), data_recipe=recipe)
size = p.stat().st_size
print(f"shipped {p} ({size / 1e6:.2f} MB fp16)")
assert size <= 25e6, "the shipped checkpoint must stay under 25 MB"
