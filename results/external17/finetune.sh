#!/usr/bin/env bash
# One-click fine-tuning (from the default u9) of external17's five weakest files at zero-shot,
# then the fine-tuned checkpoint over 10 moved scenes (seed 0). Resumable.
SEEDS=${SEEDS:-0} exec bash "$(dirname "$0")/../external15/finetune.sh" results/external17 \
  usb-a jack-3-5mm l-bracket-corner hex-key-5 lego-2x2-studs
