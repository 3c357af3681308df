"""The Panda's own visual meshes (Franka's DAE files, shipped by the `example-robot-data`
package) for the page's 3-D view, one GLB per MuJoCo body of `sim.panda`.

Only the page draws them: the physics and the wrist cameras keep `sim.panda`'s shapes
(the capsules are geom group 3, which the wrist cameras never render). `sim.panda`'s link
frames are Franka's (the URDF's `panda_link0` ... `panda_link7`), so each link mesh sits at
identity in its body; the hand is mounted at 0 deg in the sim (Franka: -45 deg), and the
sim's `hand` frame is the URDF's `panda_hand` frame, so the hand mesh is at identity too;
the right finger is the left one turned by pi about z (as in the URDF).

Units: metres; frames: each GLB is in its MuJoCo body's frame.
"""
from __future__ import annotations

import functools
import importlib.metadata
import logging
from pathlib import Path

import numpy as np

log = logging.getLogger(__name__)

#: MuJoCo body name → (DAE file stem, yaw about the body's z axis in rad).
ARM_MESHES = {
    "link0": ("link0", 0.0), "link1": ("link1", 0.0), "link2": ("link2", 0.0), "link3": ("link3", 0.0),
    "link4": ("link4", 0.0), "link5": ("link5", 0.0), "link6": ("link6", 0.0), "link7": ("link7", 0.0),
    "hand": ("hand", 0.0), "left_finger": ("finger", 0.0), "right_finger": ("finger", np.pi),
}
_REL = "cmeel.prefix/share/example-robot-data/robots/panda_description/meshes/visual"


def mesh_dir() -> Path | None:
    """The folder of the Panda's visual DAE files, or None when `example-robot-data` is
    not installed."""
    try:
        dist = importlib.metadata.distribution("example-robot-data")
    except importlib.metadata.PackageNotFoundError:
        return None
    d = Path(dist.locate_file(_REL))
    return d if (d / "link0.dae").is_file() else None


@functools.lru_cache(maxsize=1)
def load_arm_glbs() -> dict[str, bytes] | None:
    """body name → GLB bytes (the DAE's own materials, in the body frame), or None when the
    meshes (or pycollada, trimesh's DAE reader) are missing: the page then keeps the
    capsules. Loaded once per process (about 1 s)."""
    import trimesh

    d = mesh_dir()
    if d is None:
        log.info("example-robot-data not installed: the page draws the arm as capsules")
        return None
    out: dict[str, bytes] = {}
    try:
        for body, (stem, yaw) in ARM_MESHES.items():
            scene = trimesh.load(d / f"{stem}.dae", force="scene")
            if yaw:
                scene.apply_transform(trimesh.transformations.rotation_matrix(yaw, [0, 0, 1]))
            out[body] = scene.export(file_type="glb")
    except Exception as e:          # e.g. no pycollada: a plain page beats no page
        log.warning("could not load the Panda meshes (%s): the page draws the arm as capsules", e)
        return None
    return out
