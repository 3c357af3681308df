"""How far each object file holds its plug axis from the profile's centroid (mm), and how
far outside the material it lies (0 inside), per folder or glob.

    .venv/bin/python results/universe/u10/axis_offsets.py "DIR/*.toml" [...]
"""
import glob
import math
import sys
from pathlib import Path

import numpy as np
from shapely.geometry import Point

sys.path.insert(0, str(Path(__file__).resolve().parents[3]))
from sim.geometry import profile_polygon  # noqa: E402
from sim.objects import load_object_file  # noqa: E402

for pat in sys.argv[1:]:
    files = sorted(glob.glob(pat))
    if not files:
        print(pat, "no files")
        continue
    off, out = [], []
    for f in files:
        g = profile_polygon(load_object_file(f).plug.profile)
        off.append(math.hypot(g.centroid.x, g.centroid.y))
        out.append(0.0 if g.contains(Point(0, 0)) else g.exterior.distance(Point(0, 0)))
    off, out = np.array(off), np.array(out)
    print(f"{pat}: {len(files)} files; centroid > 5 mm: {(off > 5).sum()}, > 10 mm: {(off > 10).sum()}, "
          f"> 15 mm: {(off > 15).sum()}, max {off.max():.1f} mm; axis > 2 mm outside: {(out > 2).sum()}, "
          f"max {out.max():.1f} mm")
