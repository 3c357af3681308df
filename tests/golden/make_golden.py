"""Generate tests/golden/episode_v1.mcap: one episode, 2 samples, 16x16 images.

The file is committed; the reader must keep reading it. Regenerate only on a deliberate
format change (then bump FORMAT_VERSION and keep the old file as a separate golden).
Run: .venv/bin/python tests/golden/make_golden.py
"""
from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

from data.episode import EpisodeWriter  # noqa: E402
from data.sample import EpisodeMeta, Sample  # noqa: E402

GOLDEN = Path(__file__).with_name("episode_v1.mcap")
EPISODE_ID = "0123456789abcdef0123456789abcdef"
P_GOAL = [0.55, -0.02, 0.031, 0.25]
POSES = [[0.56, -0.01, 0.09, 0.5], [0.555, -0.015, 0.07, 0.4]]
T_SIM = [1.0, 1.0 + 1 / 15]
CONTACT = [False, True]


def pattern(k: int, cam: int, size: int = 16) -> np.ndarray:
    """(size, size, 3) uint8 RGB: smooth gradients, different per sample and camera."""
    y, x = np.mgrid[0:size, 0:size].astype(np.float64) / (size - 1)
    r = 255 * x
    g = 255 * y
    b = np.full_like(x, 60.0 + 120.0 * k + 40.0 * cam)
    return np.clip(np.stack([r, g, b], axis=-1), 0, 255).astype(np.uint8)


def meta() -> EpisodeMeta:
    return EpisodeMeta(episode_id=EPISODE_ID, object_name="usb-a", object_toml='name = "usb-a"\nsymmetry = 2\n',
                       symmetry=2, kind="sweep", split="train", p_goal=P_GOAL,
                       T_world_socket=[0.55, -0.02, 0.02, 0.25], seed=7, hz=15.0, image_size=(16, 16),
                       created_unix=1700000000.0, config={"cam_fov_deg": 60}, tags=["golden"])


def main() -> None:
    GOLDEN.unlink(missing_ok=True)
    with EpisodeWriter(GOLDEN, meta(), jpeg_quality=90) as w:
        for k in range(2):
            w.add(Sample(t_sim=T_SIM[k], T_world_tcp=np.array(POSES[k]),
                         images=(pattern(k, 0), pattern(k, 1)), contact=CONTACT[k]))
    print(f"wrote {GOLDEN} ({GOLDEN.stat().st_size} bytes)")


if __name__ == "__main__":
    main()
