"""MJCF assembly of the insertion workcell (SPEC §2, §9): pure text generation, no IO.

World frame: z up, table top at z = 0, robot base at the origin. The robot is the first
top-level body (pinocchio's MJCF parser reads only that one). The socket and the
distractors are mocap bodies so randomisation and perturbation move them without
recompiling; colours and lights are randomised on the compiled model's arrays.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from sim import geometry, panda
from sim.objects import ObjectSpec, grip_mm

N_DISTRACTOR_SLOTS = 8
CAMERA_NAMES = ("wrist_a", "wrist_b")
#: Geom group of the socket, plug and distractors in segmentation / visibility checks.
SOCKET_GROUP = 1
#: A contact within this much simulated time before now counts as touching (s): a plug
#: sliding on a surface loses and regains contact from one 2 ms step to the next.
TOUCH_WINDOW_S = 0.02


@dataclass
class WorkcellConfig:
    """Everything that shapes the simulated workcell; saved with every run and episode."""

    image_size: int = 96                 # wrist camera resolution (square, px); 96..224
    # Wrist cameras: 60 deg resolves the socket's edges from contact height and still sees it
    # from every sweep-box corner; MSAA keeps edge positions below a pixel (docs/RESULTS.md).
    cam_fovy_deg: float = 60.0           # wrist camera vertical fov (deg)
    cam_offsamples: int = 4              # MSAA samples of the offscreen buffer (0 = aliased edges)
    timestep: float = 0.002              # physics step (s)
    ctrl_dt: float = 0.01                # control tick: IK + servo targets (s)
    max_lin_speed: float = 0.15          # TCP waypoint following (m/s)
    max_yaw_speed: float = 1.2           # (rad/s)
    # Commanded tip never more than this below measured (about 5 N of push; more lets
    # friction on the top face hold the plug against the c2f wiggle, docs/RESULTS.md).
    max_push_m: float = 0.003
    # Integral tracking of the commanded tip in x, y, yaw (1/s; 0 = the bare joint servo):
    # the joint-space servo turns the downward push into a sideways lean that a real arm's
    # Cartesian impedance does not have (docs/RESULTS.md, "The arm's lean under a push").
    track_gain: float = 20.0
    # Horizontal error the tracking loop leaves alone (m): within it the tip keeps the bare
    # servo's sideways compliance, so the chamfer can still steer a plug into a tight hole
    # (docs/RESULTS.md, "The arm's lean under a push").
    track_deadband_m: float = 0.0015
    kp: tuple[float, ...] = (450.0, 450.0, 350.0, 350.0, 200.0, 200.0, 200.0)
    kv_ratio: float = 0.1                # joint damping gain = kv_ratio * kp
    friction: float = 0.4
    distractors: tuple[int, int] = (3, 8)
    clearance_mm: float | None = None    # override the object's clearance (experiments)
    randomize_appearance: bool = True
    # Training-only randomisation (0 / "file" keep evaluation scenes as they were):
    # "file": plug and housing keep their object file's colours (a user's object looks like
    # itself); "random": both drawn over the whole hue range per scene, with a random
    # housing texture tint, so a policy cannot key on one object's colour.
    object_colors: str = "file"
    # Per-scene jitter of each wrist camera's mount (uniform within ± mm, and a rotation of
    # up to deg about a random axis): a real camera's mount is never exactly where the CAD
    # puts it. Recorded with every episode (Workcell.scene_extras).
    cam_jitter_mm: float = 0.0
    cam_jitter_deg: float = 0.0
    socket_x: tuple[float, float] = (0.45, 0.65)
    socket_y: tuple[float, float] = (-0.15, 0.15)

    def __post_init__(self):
        if self.object_colors not in ("file", "random"):
            raise ValueError(f"object_colors must be 'file' or 'random', got {self.object_colors!r}")
        if not (0.0 <= self.cam_jitter_mm <= 10.0 and 0.0 <= self.cam_jitter_deg <= 10.0):
            raise ValueError(f"cam_jitter_mm and cam_jitter_deg must be within 0..10, got "
                             f"{self.cam_jitter_mm} and {self.cam_jitter_deg}")

    def to_dict(self) -> dict:
        return asdict(self)

    def camera(self) -> dict:
        """The fields that make the wrist views (what a policy must be trained on)."""
        return {"image_size": self.image_size, "cam_fovy_deg": self.cam_fovy_deg,
                "cam_offsamples": self.cam_offsamples}

    @classmethod
    def from_dict(cls, d: dict) -> "WorkcellConfig":
        known = {f for f in cls.__dataclass_fields__}
        kw = {k: (tuple(v) if isinstance(v, list) else v) for k, v in d.items() if k in known}
        return cls(**kw)


def _fmt(a) -> str:
    return " ".join(f"{x:.6g}" for x in np.ravel(a))


def _mesh_assets(prefix: str, pieces: list[np.ndarray]) -> tuple[str, list[str]]:
    xml, names = [], []
    for i, v in enumerate(pieces):
        n = f"{prefix}{i}"
        xml.append(f'<mesh name="{n}" vertex="{_fmt(v)}"/>')
        names.append(n)
    return "\n".join(xml), names


def lookat_xyaxes(pos: np.ndarray, target: np.ndarray, up_hint: np.ndarray) -> str:
    """MJCF `xyaxes` for a camera at pos looking at target (camera looks along its -z)."""
    f = target - pos
    f = f / np.linalg.norm(f)
    x = np.cross(f, up_hint)
    x /= np.linalg.norm(x)
    y = np.cross(x, f)
    return _fmt(np.concatenate([x, y]))


def camera_xml(tcp_z: float, fovy: float) -> str:
    """Two wrist cameras in the hand frame (z along the tool), placed asymmetrically
    (front-left, back-right) and aimed 4 cm beyond the plug tip (SPEC §9)."""
    target = np.array([0.0, 0.0, tcp_z + 0.04])
    up = np.array([0.0, 0.0, -1.0])  # image "up" towards the flange
    cams = []
    for name, pos in zip(CAMERA_NAMES, (np.array([0.06, 0.012, 0.055]),
                                        np.array([-0.06, -0.008, 0.065]))):
        cams.append(f'<camera name="{name}" pos="{_fmt(pos)}" '
                    f'xyaxes="{lookat_xyaxes(pos, target, up)}" fovy="{fovy}"/>')
    return "\n".join(cams)


def build_mjcf(spec: ObjectSpec, cfg: WorkcellConfig, seed: int = 0, *, arm_only: bool = False,
               socket_spec: ObjectSpec | None = None) -> str:
    """The workcell MJCF text for one object. `seed` draws the distractor shapes.

    arm_only=True returns only the robot (with the plug and cameras), the model that
    pinocchio loads for IK, so both simulators see the very same kinematic tree.
    socket_spec: build the socket of another object (mismatched pairs, collision tests).
    """
    rng = np.random.default_rng(seed)
    spec = effective_spec(spec, cfg)
    socket_spec = spec if socket_spec is None else effective_spec(socket_spec, cfg)
    plug_pcs = geometry.plug_pieces(spec)
    plug_assets, plug_names = _mesh_assets("plug", plug_pcs)
    L = spec.plug.length_mm / 1000.0
    tcp_z = panda.FINGERTIP_Z - grip_mm(spec) / 1000.0 + L
    ymax = max(abs(v[:, 1]).max() for v in plug_pcs)
    prgba = _fmt(spec.plug.rgba)
    plug_geoms = "\n".join(
        f'<geom name="plug_{i}" class="plug" type="mesh" mesh="{n}" rgba="{prgba}"/>'
        for i, n in enumerate(plug_names))
    robot = panda.panda_body_xml(tcp_z, plug_geoms, camera_xml(tcp_z, cfg.cam_fovy_deg),
                                 finger_half_gap=ymax + 0.005)
    actuators = "\n".join(
        f'<position name="act{i + 1}" joint="joint{i + 1}" kp="{kp}" kv="{cfg.kv_ratio * kp}" '
        f'ctrlrange="{panda.Q_LOWER[i] - 0.3} {panda.Q_UPPER[i] + 0.3}"/>'
        for i, kp in enumerate(cfg.kp))
    actuators += ('\n<position name="finger1" joint="finger_joint1" kp="200" kv="5" ctrlrange="0 0.04"/>'
                  '\n<position name="finger2" joint="finger_joint2" kp="200" kv="5" ctrlrange="0 0.04"/>')
    common_head = f"""
<compiler angle="radian" autolimits="true"/>
<option timestep="{cfg.timestep}" integrator="implicitfast" cone="pyramidal" iterations="100"
        tolerance="1e-8" ls_iterations="20">
  <flag multiccd="enable"/>
</option>
<default>
  {panda.panda_defaults_xml()}
  <default class="plug">
    <!-- margin stays 0: even margin = gap (inactive contacts) changes MuJoCo's convex
         collision path and jammed 0.2 mm fits at the lip (0/19 vs 19/19 guided). -->
    <geom group="{SOCKET_GROUP}" contype="1" conaffinity="1" condim="3" mass="0" density="0"/>
  </default>
  <default class="socket">
    <geom group="{SOCKET_GROUP}" contype="1" conaffinity="1" condim="3"/>
  </default>
  <geom solref="0.004 1" solimp="0.95 0.99 0.0005" friction="{cfg.friction} 0.005 0.0001" margin="0"/>
</default>"""
    if arm_only:
        return f"""<mujoco model="panda_arm">{common_head}
<asset>{plug_assets}</asset>
<worldbody>{robot}</worldbody>
</mujoco>"""

    sock = geometry.socket_geometry(socket_spec)
    sock_assets, sock_names = _mesh_assets("sock", sock.pieces)
    srgba = _fmt(socket_spec.socket.rgba)
    sock_geoms = "\n".join(
        f'<geom name="socket_{i}" class="socket" type="mesh" mesh="{n}" rgba="{srgba}"/>'
        for i, n in enumerate(sock_names))
    top_z = socket_spec.socket.outer_mm[2] / 1000.0
    distractors = []
    for k in range(N_DISTRACTOR_SLOTS):
        kind = rng.choice(["box", "cylinder", "sphere", "capsule", "ellipsoid"])
        s = rng.uniform(0.008, 0.022, size=3)
        if kind == "box":
            g = f'type="box" size="{s[0]:.4f} {s[1]:.4f} {s[2] * 0.8:.4f}" pos="0 0 {s[2] * 0.8:.4f}"'
        elif kind == "cylinder":
            g = f'type="cylinder" size="{s[0]:.4f} {s[2]:.4f}" pos="0 0 {s[2]:.4f}"'
        elif kind == "sphere":
            g = f'type="sphere" size="{s[0]:.4f}" pos="0 0 {s[0]:.4f}"'
        elif kind == "capsule":
            g = f'type="capsule" size="{s[0] * 0.6:.4f} {s[1]:.4f}" pos="0 0 {s[0] * 0.6:.4f}" euler="0 1.5708 0"'
        else:
            g = f'type="ellipsoid" size="{s[0]:.4f} {s[1]:.4f} {s[2] * 0.6:.4f}" pos="0 0 {s[2] * 0.6:.4f}"'
        distractors.append(
            f'<body name="distractor{k}" mocap="true" pos="{3 + k} 3 -1">'
            f'<geom name="distractor{k}" {g} group="{SOCKET_GROUP}" contype="1" conaffinity="1" '
            f'rgba="0.5 0.5 0.5 1"/></body>')
    return f"""<mujoco model="easyinsert_workcell">{common_head}
<statistic extent="1.5" center="0.4 0 0.3"/>
<visual>
  <quality shadowsize="0" offsamples="{int(cfg.cam_offsamples)}"/>
  <!-- near plane = znear * extent = 7.5 mm: the plug is ~7 cm from the wrist cameras -->
  <map znear="0.005" zfar="20"/>
  <global offwidth="640" offheight="480"/>
  <headlight ambient="0.35 0.35 0.35" diffuse="0.45 0.45 0.45" specular="0.1 0.1 0.1"/>
</visual>
<asset>
  {plug_assets}
  {sock_assets}
  <texture name="table_tex" type="2d" builtin="checker" rgb1="0.55 0.5 0.45" rgb2="0.45 0.42 0.38"
           width="256" height="256" mark="random" random="0.05" markrgb="0.3 0.3 0.3"/>
  <material name="table_mat" texture="table_tex" texrepeat="6 8" rgba="1 1 1 1"/>
  <texture name="floor_tex" type="2d" builtin="flat" rgb1="0.3 0.3 0.32" width="16" height="16"/>
  <material name="floor_mat" texture="floor_tex"/>
</asset>
<worldbody>
{robot}
  <light name="key" pos="0.6 -0.4 1.2" dir="-0.1 0.3 -1" directional="false" diffuse="0.6 0.6 0.6" castshadow="false"/>
  <light name="fill" pos="0.2 0.5 1.0" dir="0.3 -0.4 -1" directional="true" diffuse="0.3 0.3 0.3" castshadow="false"/>
  <geom name="table" type="box" pos="0.55 0 -0.02" size="0.35 0.45 0.02" material="table_mat"
        group="0" contype="1" conaffinity="1"/>
  <geom name="floor" type="plane" pos="0 0 -0.75" size="3 3 0.1" material="floor_mat" contype="0" conaffinity="0"/>
  <body name="socket" mocap="true" pos="0.55 0 {top_z:.6f}">
    {sock_geoms}
    <site name="socket_top" pos="0 0 0" size="0.002" rgba="0 1 0 0"/>
  </body>
  {"".join(distractors)}
</worldbody>
<contact>
  <exclude body1="left_finger" body2="tcp"/>
  <exclude body1="right_finger" body2="tcp"/>
  <exclude body1="hand" body2="tcp"/>
</contact>
<actuator>
{actuators}
</actuator>
</mujoco>"""


def _with_clearance(spec: ObjectSpec, clearance_mm: float) -> ObjectSpec:
    from dataclasses import replace

    return replace(spec, socket=replace(spec.socket, clearance_mm=float(clearance_mm)))


def effective_spec(spec: ObjectSpec, cfg: WorkcellConfig) -> ObjectSpec:
    """The object as simulated: the config may override its clearance."""
    return spec if cfg.clearance_mm is None else _with_clearance(spec, cfg.clearance_mm)
