"""Franka Emika Panda kinematics as an MJCF body tree (pure text generation, no IO).

Link frames, joint axes and limits follow Franka's published kinematics (the same chain as
MuJoCo Menagerie's `franka_emika_panda`), written out here so nothing is downloaded. Link
shapes are capsules (visual only, geom group 3, which the wrist cameras do not render);
the hand and fingers collide. The hand is mounted at 0 deg to the flange (Franka mounts it
at -45 deg) so that the TCP yaw is centred in joint 7's range: psi = 0 at q7 = 0. The plug body `tcp` is a rigid child of the hand: its frame
is the TCP (plug tip), z up, so that R_world_tcp = Rz(psi) when the tool points down.
"""
from __future__ import annotations

import numpy as np

#: Joint limits (rad), Franka datasheet.
Q_LOWER = np.array([-2.8973, -1.7628, -2.8973, -3.0718, -2.8973, -0.0175, -2.8973])
Q_UPPER = np.array([2.8973, 1.7628, 2.8973, -0.0698, 2.8973, 3.7525, 2.8973])
#: A comfortable tool-down configuration over the workspace; the IK's posture bias.
Q_NOMINAL = np.array([0.0, 0.35, 0.0, -2.15, 0.0, 2.5, 0.0])
JOINT_NAMES = [f"joint{i}" for i in range(1, 8)]
#: Distance (m) from the flange to the hand frame origin along the flange z axis.
FLANGE_TO_HAND = 0.107
#: Hand-frame z (m) of the fingertips; fingers hold the plug between FINGERTIP - grip and here.
FINGERTIP_Z = 0.1034
#: Arm bodies (used for gravity compensation and for hiding the arm from wrist cameras).
ARM_BODIES = ["link1", "link2", "link3", "link4", "link5", "link6", "link7", "hand"]

# (mass kg, diag inertia kg m^2, com) rounded from Franka's published dynamic parameters.
_INERTIAL = {
    "link1": (4.97, (0.70e-1, 0.70e-1, 0.91e-2), (0.003875, 0.002081, -0.04762)),
    "link2": (0.647, (0.79e-2, 0.28e-1, 0.26e-1), (-0.003141, -0.02872, 0.003495)),
    "link3": (3.23, (0.37e-1, 0.36e-1, 0.11e-1), (0.027518, 0.039252, -0.066502)),
    "link4": (3.59, (0.26e-1, 0.30e-1, 0.27e-1), (-0.05317, 0.104419, 0.027454)),
    "link5": (1.23, (0.36e-1, 0.35e-1, 0.51e-2), (-0.011953, 0.041065, -0.038437)),
    "link6": (1.67, (0.20e-2, 0.44e-2, 0.55e-2), (0.060149, -0.014117, -0.010517)),
    "link7": (0.735, (0.12e-1, 0.10e-1, 0.48e-2), (0.010517, -0.004252, 0.061597)),
    "hand": (0.73, (0.25e-2, 0.18e-2, 0.24e-2), (-0.01, 0.0, 0.03)),
}


def _inertial(name: str) -> str:
    m, (ix, iy, iz), com = _INERTIAL[name]
    return (f'<inertial mass="{m}" pos="{com[0]} {com[1]} {com[2]}" '
            f'diaginertia="{ix} {iy} {iz}"/>')


def _cap(fromto: str, r: float) -> str:
    return f'<geom class="arm_visual" type="capsule" fromto="{fromto}" size="{r}"/>'


def panda_body_xml(tcp_z: float, plug_geoms: str, camera_xml: str, finger_half_gap: float) -> str:
    """The robot subtree (`link0` ... `hand` ... `tcp`) as MJCF text.

    tcp_z: hand-frame z (m) of the plug tip (the hand z axis points along the tool).
    plug_geoms: geoms placed in the `tcp` body (plug frame, z up from the tip).
    camera_xml: the wrist cameras, in the hand frame.
    finger_half_gap: the finger pad distance from the hand axis (m) that holds the plug.
    """
    L = _cap
    return f"""
<body name="link0" childclass="panda">
  <geom class="arm_visual" type="cylinder" pos="0 0 0.06" size="0.07 0.06"/>
  <body name="link1" pos="0 0 0.333" gravcomp="1">
    {_inertial("link1")}
    <joint name="joint1" range="{Q_LOWER[0]} {Q_UPPER[0]}"/>
    {L("0 0 -0.20 0 0 -0.05", 0.06)}
    <body name="link2" quat="1 -1 0 0" gravcomp="1">
      {_inertial("link2")}
      <joint name="joint2" range="{Q_LOWER[1]} {Q_UPPER[1]}"/>
      {L("0 0 -0.05 0 0 0.05", 0.06)}{L("0 0 0 0 -0.2 0", 0.06)}
      <body name="link3" pos="0 -0.316 0" quat="1 1 0 0" gravcomp="1">
        {_inertial("link3")}
        <joint name="joint3" range="{Q_LOWER[2]} {Q_UPPER[2]}"/>
        {L("0 0 -0.12 0 0 -0.02", 0.055)}{L("0.0825 0 -0.03 0.0825 0 0.03", 0.055)}
        <body name="link4" pos="0.0825 0 0" quat="1 1 0 0" gravcomp="1">
          {_inertial("link4")}
          <joint name="joint4" range="{Q_LOWER[3]} {Q_UPPER[3]}"/>
          {L("0 0 0 -0.0825 0.08 0", 0.055)}{L("-0.0825 0.08 0 -0.0825 0.2 0", 0.055)}
          <body name="link5" pos="-0.0825 0.384 0" quat="1 -1 0 0" gravcomp="1">
            {_inertial("link5")}
            <joint name="joint5" range="{Q_LOWER[4]} {Q_UPPER[4]}"/>
            {L("0 0 -0.25 0 0 -0.12", 0.05)}{L("0 0.07 -0.12 0 0.07 -0.01", 0.04)}
            <body name="link6" quat="1 1 0 0" gravcomp="1">
              {_inertial("link6")}
              <joint name="joint6" range="{Q_LOWER[5]} {Q_UPPER[5]}"/>
              {L("0 0 -0.02 0 0 0.02", 0.05)}{L("0 0 0 0.088 0 0", 0.045)}
              <body name="link7" pos="0.088 0 0" quat="1 1 0 0" gravcomp="1">
                {_inertial("link7")}
                <joint name="joint7" range="{Q_LOWER[6]} {Q_UPPER[6]}"/>
                {L("0 0 0.04 0 0 0.1", 0.045)}
                <body name="hand" pos="0 0 {FLANGE_TO_HAND}" gravcomp="1">
                  {_inertial("hand")}
                  <geom class="arm_visual" type="box" pos="0 0 0.03" size="0.025 0.095 0.03"/>
                  <geom class="hand_collision" type="box" pos="0 0 0.035" size="0.022 0.09 0.02"/>
                  {camera_xml}
                  <body name="left_finger" pos="0 0 0.0584" gravcomp="1">
                    <inertial mass="0.015" pos="0 0 0.02" diaginertia="2e-6 2e-6 1e-6"/>
                    <joint name="finger_joint1" type="slide" axis="0 1 0" range="0 0.04" damping="10"/>
                    <geom class="finger" type="box" pos="0 {finger_half_gap} 0.025" size="0.006 0.005 0.0225"/>
                  </body>
                  <body name="right_finger" pos="0 0 0.0584" gravcomp="1">
                    <inertial mass="0.015" pos="0 0 0.02" diaginertia="2e-6 2e-6 1e-6"/>
                    <joint name="finger_joint2" type="slide" axis="0 -1 0" range="0 0.04" damping="10"/>
                    <geom class="finger" type="box" pos="0 {-finger_half_gap} 0.025" size="0.006 0.005 0.0225"/>
                  </body>
                  <body name="tcp" pos="0 0 {tcp_z:.6f}" quat="0 1 0 0">
                    <inertial mass="0.02" pos="0 0 0.01" diaginertia="1e-6 1e-6 1e-6"/>
                    {plug_geoms}
                  </body>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>
  </body>
</body>"""


def panda_defaults_xml() -> str:
    return """
<default class="panda">
  <joint armature="0.1" damping="1" axis="0 0 1"/>
  <default class="arm_visual">
    <geom group="3" contype="0" conaffinity="0" rgba="0.95 0.95 0.95 1" mass="0" density="0"/>
  </default>
  <default class="hand_collision">
    <geom group="4" contype="1" conaffinity="1" rgba="0.9 0.9 0.9 0.3" mass="0" density="0"/>
  </default>
  <default class="finger">
    <geom group="2" contype="1" conaffinity="1" rgba="0.55 0.55 0.58 1" mass="0" density="0"/>
  </default>
</default>"""
