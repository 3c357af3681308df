"""The episode format's constants and its small codecs (no IO): topics, time, JPEG,
foxglove pose messages, the metadata record.

Frames / units: poses ``(x, y, z, psi)`` of the TCP in the world frame, m / rad; images
``(H, W, 3)`` uint8 RGB; ``t_sim`` in seconds of simulated time; MCAP log time is
``SIM_EPOCH_NS + round(t_sim * 1e9)`` ns. The format itself: docs/DATA_FORMAT.md.
"""
from __future__ import annotations

import math
import os
from pathlib import Path

import cv2
import numpy as np
from foxglove_schemas_protobuf.PoseInFrame_pb2 import PoseInFrame

from sim.pose import wrap_angle

from ..sample import EpisodeMeta

SIM_EPOCH_NS = 1_577_836_800 * 10**9  # 2020-01-01T00:00:00Z; log_time = epoch + t_sim
TOPIC_IMAGES = ("/wrist_a/image", "/wrist_b/image")  # cam 0, cam 1
TOPIC_TCP = "/tcp"
TOPIC_GOAL = "/goal"
TOPIC_LABEL = "/label"
TOPIC_EPISODE = "/episode"
TOPIC_TF = "/tf"  # foxglove.FrameTransforms, format_version >= 2 (data/episode/frames.py)
TOPIC_CALIBRATIONS = ("/wrist_a/calibration", "/wrist_b/calibration")  # foxglove.CameraCalibration, v >= 2
TOPIC_OUTCOME = "/outcome"  # json easyinsert.Outcome, v >= 2: the episode's success / failure label
OUTCOMES = ("success", "failure")
OUTCOME_METADATA_NAME = "outcome"
SAMPLE_TOPICS = (TOPIC_IMAGES[0], TOPIC_IMAGES[1], TOPIC_TCP, TOPIC_LABEL)
METADATA_NAME = "episode"
LIBRARY = "easyinsert-studio data.episode"
PARTIAL_SUFFIX = ".partial"
RECOVERING_SUFFIX = ".recovering"
QUARANTINE_DIR = "quarantine"

LABEL_JSON_SCHEMA = {
    "title": "easyinsert.Label",
    "description": "Per-sample label data. Poses in the world frame, m / rad.",
    "type": "object",
    "properties": {
        "t_sim": {"type": "number", "description": "simulated time of capture, s"},
        "T_world_tcp": {"type": "array", "items": {"type": "number"}, "minItems": 4, "maxItems": 4,
                        "description": "measured TCP pose (x, y, z, psi), m / rad"},
        "contact": {"type": "boolean", "description": "the plug touches anything"},
        "delta_p": {"type": "array", "items": {"type": "number"}, "minItems": 4, "maxItems": 4,
                    "description": "p_goal ⊖ T_world_tcp with the goal at capture time, in the TCP yaw "
                                   "frame, m / rad (convenience; readers recompute it)"},
    },
    "required": ["t_sim", "T_world_tcp", "contact"],
}
EPISODE_JSON_SCHEMA = {
    "title": "easyinsert.EpisodeMeta",
    "description": "Episode metadata (data/sample.py EpisodeMeta.to_dict()).",
    "type": "object",
    "required": ["episode_id", "object_name", "symmetry", "kind", "p_goal", "hz", "image_size"],
}

OUTCOME_JSON_SCHEMA = {
    "title": "easyinsert.Outcome",
    "description": "Success / failure label of the episode, given when it ended (last message wins).",
    "type": "object",
    "properties": {
        "outcome": {"enum": list(OUTCOMES)},
        "t_sim": {"type": "number", "description": "simulated time the label was given, s"},
        "note": {"type": "string"},
    },
    "required": ["outcome"],
}


def check_outcome(outcome) -> str | None:
    """None or one of OUTCOMES (case-insensitive); ValueError naming the allowed values."""
    if outcome is None:
        return None
    if isinstance(outcome, str) and outcome.strip().lower() in OUTCOMES:
        return outcome.strip().lower()
    raise ValueError(f"outcome must be one of {OUTCOMES} or None, got {outcome!r}")


_CODEC = {"": 0, "zstd": 1, "lz4": 2}

_OP_HEADER, _OP_FOOTER, _OP_SCHEMA, _OP_CHANNEL, _OP_MESSAGE, _OP_CHUNK = 1, 2, 3, 4, 5, 6
_OP_METADATA, _OP_DATA_END = 0x0C, 0x0F
_MAGIC = b"\x89MCAP0\r\n"


def t_to_ns(t_sim: float) -> int:
    """Simulated time (s) -> MCAP log time (ns since the fixed SIM_EPOCH_NS)."""
    return SIM_EPOCH_NS + int(round(float(t_sim) * 1e9))


def encode_jpeg(rgb: np.ndarray, quality: int = 90) -> bytes:
    """(H, W, 3) uint8 RGB -> JPEG bytes (cv2, BGR order inside the codec)."""
    ok, buf = cv2.imencode(".jpg", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    if not ok:
        raise ValueError("JPEG encoding failed")
    return buf.tobytes()


def decode_jpeg(data: bytes) -> np.ndarray:
    """JPEG bytes -> (H, W, 3) uint8 RGB. Raises ValueError if the bytes do not decode."""
    img = cv2.imdecode(np.frombuffer(data, dtype=np.uint8), cv2.IMREAD_COLOR)
    if img is None:
        raise ValueError(f"image data ({len(data)} bytes) does not decode as JPEG")
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)


def _pose_msg(pose4, log_time: int) -> bytes:
    """(x, y, z, psi) -> serialized foxglove.PoseInFrame in frame "world"."""
    x, y, z, psi = (float(v) for v in pose4)
    m = PoseInFrame()
    m.timestamp.seconds, m.timestamp.nanos = divmod(int(log_time), 10**9)
    m.frame_id = "world"
    m.pose.position.x, m.pose.position.y, m.pose.position.z = x, y, z
    m.pose.orientation.z = math.sin(psi / 2.0)
    m.pose.orientation.w = math.cos(psi / 2.0)
    return m.SerializeToString()


def pose_from_msg(data: bytes) -> np.ndarray:
    """Serialized foxglove.PoseInFrame -> (4,) (x, y, z, psi), psi in (-pi, pi]."""
    m = PoseInFrame.FromString(data)
    q = m.pose.orientation
    psi = 2.0 * math.atan2(q.z, q.w) if (q.z or q.w) else 0.0
    return np.array([m.pose.position.x, m.pose.position.y, m.pose.position.z,
                     float(wrap_angle(psi, 1))])


def read_varint(buf, pos: int) -> tuple[int, int]:
    """A protobuf base-128 varint at buf[pos] -> (value, position after it)."""
    value = shift = 0
    while True:
        b = buf[pos]
        pos += 1
        value |= (b & 0x7F) << shift
        shift += 7
        if b < 0x80:
            return value, pos


def _pb_len_field(buf, pos: int, end: int, fieldno: int) -> tuple[int, int]:
    """Locate the first length-delimited protobuf field `fieldno` in buf[pos:end].

    Returns (absolute start, length) of its bytes; (-1, 0) if absent. Used to find the
    JPEG bytes inside a foxglove.CompressedImage without parsing or copying it.
    """
    while pos < end:
        tag, pos = read_varint(buf, pos)
        wt = tag & 7
        if wt == 0:
            while buf[pos] & 0x80:
                pos += 1
            pos += 1
        elif wt == 1:
            pos += 8
        elif wt == 5:
            pos += 4
        elif wt == 2:
            ln, pos = read_varint(buf, pos)
            if tag >> 3 == fieldno:
                return pos, ln
            pos += ln
        else:
            return -1, 0
    return -1, 0


def _fsync_dir(path: Path) -> None:
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def _final_path(path) -> Path:
    p = Path(path)
    if p.name.endswith(PARTIAL_SUFFIX):
        p = p.with_name(p.name[: -len(PARTIAL_SUFFIX)])
    if not p.name.endswith(".mcap"):
        raise ValueError(f"episode path must end with .mcap, got {str(path)!r}")
    return p


def _metadata_record(meta: EpisodeMeta, **extra: str) -> dict[str, str]:
    """MCAP metadata record 'episode': the full meta JSON plus a few flat keys for tools."""
    d = {
        "meta": meta.to_json(),
        "episode_id": meta.episode_id,
        "object_name": meta.object_name,
        "kind": meta.kind,
        "split": meta.split,
        "symmetry": str(meta.symmetry),
        "hz": repr(meta.hz),
        "format_version": str(meta.to_dict()["format_version"]),
    }
    d.update({k: str(v) for k, v in extra.items()})
    return d

