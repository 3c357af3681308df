"""Scene frames of an episode for viewers (Foxglove): `foxglove.FrameTransforms` on ``/tf`` and
`foxglove.CameraCalibration` per wrist camera (format_version 2, docs/DATA_FORMAT.md).

Frames (all right-handed, metres):
    world            z up, table top z = 0.
    tcp              the plug tip, R_world_tcp = Rz(psi) (the tool points straight down).
    goal, socket     the registered goal TCP pose and the ground-truth socket top (x, y, z_top, yaw).
    wrist_a/wrist_b  camera *optical* frames (x right, y down, z along the view), the frame_id of
                     the images and calibrations, rigidly mounted on the hand.

The camera mount comes from the simulator's own description (`sim.scene.camera_xml`, placed in
the hand, which carries the tcp body at hand z = tcp_z, flipped about x) so the transforms match
what MuJoCo rendered; the intrinsics are the pinhole of MuJoCo's `fovy` (square pixels,
principal point at the image centre, ROS pixel-centre convention).
"""
from __future__ import annotations

import math
import xml.etree.ElementTree as ET

import numpy as np
from foxglove_schemas_protobuf.CameraCalibration_pb2 import CameraCalibration
from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms

from ..sample import EpisodeMeta

FRAME_WORLD, FRAME_TCP, FRAME_GOAL, FRAME_SOCKET = "world", "tcp", "goal", "socket"
#: MuJoCo camera frame (x right, y up, looking along -z) -> optical frame (y down, looking along +z).
_R_MJCAM_OPTICAL = np.diag([1.0, -1.0, -1.0])


def _quat_xyzw(R: np.ndarray) -> np.ndarray:
    """(3, 3) rotation -> (4,) unit quaternion (x, y, z, w), w >= 0."""
    m = np.asarray(R, dtype=np.float64)
    t = np.trace(m)
    if t > 0:
        s = math.sqrt(t + 1.0) * 2
        q = [(m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s, 0.25 * s]
    else:
        i = int(np.argmax(np.diag(m)))
        j, k = (i + 1) % 3, (i + 2) % 3
        s = math.sqrt(1.0 + m[i, i] - m[j, j] - m[k, k]) * 2
        q = [0.0, 0.0, 0.0, 0.0]
        q[i] = 0.25 * s
        q[j] = (m[j, i] + m[i, j]) / s
        q[k] = (m[k, i] + m[i, k]) / s
        q[3] = (m[k, j] - m[j, k]) / s
    q = np.asarray(q)
    q /= np.linalg.norm(q)
    return -q if q[3] < 0 else q


def matrix_from_pose4(pose4) -> np.ndarray:
    """(x, y, z, psi) m / rad -> (4, 4) homogeneous transform, rotation Rz(psi)."""
    x, y, z, psi = (float(v) for v in pose4)
    c, s = math.cos(psi), math.sin(psi)
    T = np.eye(4)
    T[:3, :3] = [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]
    T[:3, 3] = [x, y, z]
    return T


def matrix_from_transform(tf) -> np.ndarray:
    """A decoded foxglove.FrameTransform -> (4, 4) T_parent_child."""
    q = tf.rotation
    x, y, z, w = q.x, q.y, q.z, q.w
    R = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                  [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                  [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = [tf.translation.x, tf.translation.y, tf.translation.z]
    return T


def _tcp_z_m(meta: EpisodeMeta) -> float | None:
    """Hand-frame z of the plug tip (m) for the episode's object, as sim.scene builds it;
    None when the object cannot be resolved (a stub TOML not in the library)."""
    from sim import panda
    from sim.objects import ObjectFileError, grip_mm, parse_object, resolve_object

    spec = None
    try:
        spec = parse_object(meta.object_toml) if meta.object_toml else None
    except (ObjectFileError, ValueError, KeyError, TypeError):
        spec = None
    if spec is None:
        try:
            spec = resolve_object(meta.object_name)
        except (ObjectFileError, ValueError):
            return None
    return panda.FINGERTIP_Z - grip_mm(spec) / 1000.0 + spec.plug.length_mm / 1000.0


def camera_fovy_deg(meta: EpisodeMeta) -> float:
    """The wrist cameras' vertical field of view (deg): the recorded workcell config's
    ``cam_fovy_deg`` (also accepted flat in ``meta.config``), else the WorkcellConfig default."""
    from sim.scene import WorkcellConfig

    cfg = meta.config if isinstance(meta.config, dict) else {}
    for d in (cfg.get("workcell") if isinstance(cfg.get("workcell"), dict) else {}, cfg):
        v = d.get("cam_fovy_deg")
        if isinstance(v, (int, float)) and 1.0 <= float(v) < 180.0:
            return float(v)
    return float(WorkcellConfig.cam_fovy_deg)


def _axis_angle(axis, angle: float) -> np.ndarray:
    """(3, 3) rotation by ``angle`` rad about ``axis`` (Rodrigues)."""
    k = np.asarray(axis, dtype=np.float64)
    k = k / max(np.linalg.norm(k), 1e-12)
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + math.sin(angle) * K + (1 - math.cos(angle)) * K @ K


def camera_mounts(meta: EpisodeMeta) -> dict[str, np.ndarray]:
    """{camera name: (4, 4) T_tcp_camera (optical frame)} for both wrist cameras; {} when the
    object's plug length (hence the tcp position in the hand) is unknown.

    A scene's camera mount jitter is applied when the episode records it, as
    ``meta.config["camera_jitter"]`` (or ``meta.config["scene"]["camera_jitter"]``) in the form
    `sim.workcell.Workcell.jitter_cameras` returns ({sim camera name: {dpos_mm, rot_deg, axis}});
    otherwise the mount is the nominal one."""
    from sim.scene import CAMERA_NAMES, camera_xml

    tcp_z = _tcp_z_m(meta)
    if tcp_z is None:
        return {}
    T_hand_tcp = np.eye(4)
    T_hand_tcp[:3, :3] = np.diag([1.0, -1.0, -1.0])  # MJCF quat "0 1 0 0": half turn about x
    T_hand_tcp[2, 3] = tcp_z
    T_tcp_hand = np.linalg.inv(T_hand_tcp)
    out = {}
    cfg = meta.config if isinstance(meta.config, dict) else {}
    jitter = cfg.get("camera_jitter") or (cfg.get("scene") or {}).get("camera_jitter") or {}
    root = ET.fromstring(f"<r>{camera_xml(tcp_z, camera_fovy_deg(meta))}</r>")
    by_sim_name = {}
    for el in root.iter("camera"):
        pos = np.array([float(v) for v in el.get("pos").split()])
        ax = np.array([float(v) for v in el.get("xyaxes").split()])
        x = ax[:3] / np.linalg.norm(ax[:3])
        y = ax[3:] - x * float(x @ ax[3:])
        y /= np.linalg.norm(y)
        R = np.column_stack([x, y, np.cross(x, y)])
        j = jitter.get(el.get("name"))
        if isinstance(j, dict):  # the scene's mount jitter (sim.workcell.Workcell.jitter_cameras)
            pos = pos + np.asarray(j.get("dpos_mm", [0, 0, 0]), dtype=np.float64) / 1000.0
            R = _axis_angle(j.get("axis", [0, 0, 1]), math.radians(float(j.get("rot_deg", 0.0)))) @ R
        T_hand_cam = np.eye(4)
        T_hand_cam[:3, :3] = R @ _R_MJCAM_OPTICAL
        T_hand_cam[:3, 3] = pos
        by_sim_name[el.get("name")] = T_tcp_hand @ T_hand_cam
    # cam 0 / cam 1 of the episode are the simulator's CAMERA_NAMES in order
    for name, sim_name in zip(meta.camera_names, CAMERA_NAMES):
        if sim_name in by_sim_name:
            out[name] = by_sim_name[sim_name]
    return out


def intrinsics(image_size, fovy_deg: float) -> np.ndarray:
    """(3, 3) pinhole K (px) of a MuJoCo camera: f = (H / 2) / tan(fovy / 2) on both axes,
    principal point ((W - 1) / 2, (H - 1) / 2) with pixel centres at integers."""
    h, w = (int(v) for v in image_size)
    f = 0.5 * h / math.tan(math.radians(float(fovy_deg)) / 2.0)
    return np.array([[f, 0.0, (w - 1) / 2.0], [0.0, f, (h - 1) / 2.0], [0.0, 0.0, 1.0]])


def calibration_msg(meta: EpisodeMeta, cam: int, log_time: int) -> bytes:
    """Serialized foxglove.CameraCalibration of camera ``cam`` (0, 1): no distortion."""
    h, w = meta.image_size
    K = intrinsics(meta.image_size, camera_fovy_deg(meta))
    m = CameraCalibration(frame_id=meta.camera_names[cam], width=int(w), height=int(h),
                          distortion_model="plumb_bob")
    m.timestamp.seconds, m.timestamp.nanos = divmod(int(log_time), 10**9)
    m.D.extend([0.0] * 5)
    m.K.extend(K.reshape(-1).tolist())
    m.R.extend(np.eye(3).reshape(-1).tolist())
    P = np.zeros((3, 4))
    P[:, :3] = K
    m.P.extend(P.reshape(-1).tolist())
    return m.SerializeToString()


def _add(msg: FrameTransforms, log_time: int, parent: str, child: str, T: np.ndarray) -> None:
    tf = msg.transforms.add()
    tf.timestamp.seconds, tf.timestamp.nanos = divmod(int(log_time), 10**9)
    tf.parent_frame_id, tf.child_frame_id = parent, child
    tf.translation.x, tf.translation.y, tf.translation.z = (float(v) for v in T[:3, 3])
    q = _quat_xyzw(T[:3, :3])
    tf.rotation.x, tf.rotation.y, tf.rotation.z, tf.rotation.w = (float(v) for v in q)


def transforms_msg(log_time: int, *, p_goal, T_world_socket, mounts: dict[str, np.ndarray],
                   T_world_tcp=None) -> bytes:
    """Serialized foxglove.FrameTransforms: world->goal, world->socket, tcp->each camera and,
    when given, world->tcp. Every /tf message carries the whole tree, so a viewer that jumps
    to any time has every frame from that one message."""
    msg = FrameTransforms()
    if T_world_tcp is not None:
        _add(msg, log_time, FRAME_WORLD, FRAME_TCP, matrix_from_pose4(T_world_tcp))
    _add(msg, log_time, FRAME_WORLD, FRAME_GOAL, matrix_from_pose4(p_goal))
    _add(msg, log_time, FRAME_WORLD, FRAME_SOCKET, matrix_from_pose4(T_world_socket))
    for name, T in mounts.items():
        _add(msg, log_time, FRAME_TCP, name, T)
    return msg.SerializeToString()
