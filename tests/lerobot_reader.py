"""Runs in .venv-lerobot (tools/lerobot_venv.sh), NOT the project venv: loads a LeRobot
dataset with LeRobot's own reader (`LeRobotDataset`, lerobot-dataset's `ledataset`) and
prints what tests/test_lerobot.py compares against the MCAP source, as one JSON line.

usage: lerobot_reader.py ROOT OUT_DIR INDEX [INDEX ...]
Decoded images of each INDEX go to OUT_DIR/frame_<index>_<cam>.npy, (H, W, 3) uint8 RGB.
"""
import json
import sys
from pathlib import Path

import numpy as np
from ledataset.datasets.lerobot_dataset import LeRobotDataset
from ledataset.datasets.video_utils import get_safe_default_codec

root, out = Path(sys.argv[1]), Path(sys.argv[2])
indices = [int(a) for a in sys.argv[3:]]
ds = LeRobotDataset("easyinsert/export", root=root)  # a local root: no hub access
frames = {}
for i in indices:
    item = ds[i]
    rec = {k: item[k].tolist() for k in ("observation.state", "action", "observation.contact", "timestamp",
                                          "frame_index", "episode_index", "index", "task_index")}
    rec["task"] = item["task"]
    for cam, key in enumerate(ds.meta.video_keys):
        img = (item[key].permute(1, 2, 0).numpy() * 255.0).round().clip(0, 255).astype(np.uint8)
        np.save(out / f"frame_{i}_{cam}.npy", img)
    frames[str(i)] = rec
eps = [{k: ep[k] for k in ("episode_index", "length", "tasks", "object", "goal", "socket", "success",
                           "source_episode_id", "dataset_from_index", "dataset_to_index")}
       for ep in ds.meta.episodes]
print(json.dumps({"len": len(ds), "num_episodes": ds.num_episodes, "fps": ds.fps,
                  "codebase_version": ds.meta.info["codebase_version"], "video_keys": ds.meta.video_keys,
                  "decoder": get_safe_default_codec(), "tasks": list(ds.meta.tasks.index),
                  "stats_keys": sorted(ds.meta.stats), "frames": frames, "episodes": eps}))
