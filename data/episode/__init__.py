"""Episode files: one MCAP file per episode (format in docs/DATA_FORMAT.md).

The package is split by job; every public name is re-exported here, so
``from data.episode import X`` is the one import to use:

- `format`: the format's constants (topics, time base, suffixes, JSON schemas, outcomes) and
  small codecs (log time, JPEG, foxglove pose messages, the metadata record).
- `frames`: the viewer frames (format_version 2): foxglove FrameTransforms on ``/tf`` (world,
  tcp, goal, socket, both camera optical frames) and the cameras' CameraCalibration.
- `writer`: `EpisodeWriter` writes ``NAME.mcap.partial`` and, on `close()`, finishes the MCAP
  summary and renames it atomically to ``NAME.mcap``; a SIGKILL loses at most the chunk
  since the last flush (``flush_every_s`` of simulated time, default 1 s).
- `scan` + `reader`: `EpisodeReader` gives random access to samples; an offset table
  (`SampleTable`) is built once by scanning record headers (image payloads skipped) and
  JPEGs are decoded only when an image is asked for.
- `recovery`: `recover(dir)` turns crashed ``*.mcap.partial`` files into valid ``.mcap``
  files (or quarantines them).

Frames / units: poses ``(x, y, z, psi)`` of the TCP in the world frame, m / rad; images
``(H, W, 3)`` uint8 RGB; ``t_sim`` in seconds of simulated time; MCAP log time is
``SIM_EPOCH_NS + round(t_sim * 1e9)`` ns.
"""
from __future__ import annotations

from .format import (EPISODE_JSON_SCHEMA, LABEL_JSON_SCHEMA, LIBRARY, METADATA_NAME, OUTCOME_METADATA_NAME, OUTCOMES,
                     PARTIAL_SUFFIX, QUARANTINE_DIR, RECOVERING_SUFFIX, SAMPLE_TOPICS, SIM_EPOCH_NS,
                     TOPIC_CALIBRATIONS, TOPIC_EPISODE, TOPIC_GOAL, TOPIC_IMAGES, TOPIC_LABEL, TOPIC_OUTCOME,
                     TOPIC_TCP, TOPIC_TF, _metadata_record, _pose_msg, check_outcome, decode_jpeg, encode_jpeg,
                     pose_from_msg, t_to_ns)
from .reader import EpisodeReader, EpisodeSample
from .recovery import RecoveryReport, recover
from .scan import SampleTable, _ByteSource
from .writer import EpisodeWriter

__all__ = [
    "EPISODE_JSON_SCHEMA", "LABEL_JSON_SCHEMA", "LIBRARY", "METADATA_NAME", "OUTCOME_METADATA_NAME", "OUTCOMES",
    "PARTIAL_SUFFIX", "QUARANTINE_DIR", "RECOVERING_SUFFIX", "SAMPLE_TOPICS", "SIM_EPOCH_NS", "TOPIC_CALIBRATIONS",
    "TOPIC_EPISODE", "TOPIC_GOAL", "TOPIC_IMAGES", "TOPIC_LABEL", "TOPIC_OUTCOME", "TOPIC_TCP", "TOPIC_TF",
    "EpisodeReader", "EpisodeSample", "EpisodeWriter", "RecoveryReport", "SampleTable", "check_outcome",
    "decode_jpeg", "encode_jpeg", "pose_from_msg", "recover", "t_to_ns", "_ByteSource", "_metadata_record",
    "_pose_msg",
]
