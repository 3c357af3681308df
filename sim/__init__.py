"""The simulated insertion workcell (MuJoCo + pinocchio). Knows nothing about data files,
torch or the web."""
import os

# Offscreen rendering without a display: EGL (Mesa's software rasteriser on CPU machines).
os.environ.setdefault("MUJOCO_GL", "egl")
