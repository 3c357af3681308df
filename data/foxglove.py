"""The Foxglove layout for episode files (docs/foxglove_layout.json, `studio dataset
foxglove-layout`): a 3D panel following the TCP with both camera frusta and images, one image
panel per wrist camera (with its calibration) and a plot of the /label Δp over time.

Topics and frames are the episode format's (docs/DATA_FORMAT.md, data/episode/format.py);
Δp in the plot is /label ``delta_p`` (m and rad, TCP yaw frame, the goal at capture time).
"""
from __future__ import annotations

import json

from .episode import TOPIC_CALIBRATIONS, TOPIC_GOAL, TOPIC_IMAGES, TOPIC_LABEL, TOPIC_TCP, TOPIC_TF

PANEL_3D = "3D!easyinsert"
PANEL_IMAGES = ("Image!wrist_a", "Image!wrist_b")
PANEL_PLOT = "Plot!delta_p"
DELTA_P_NAMES = ("dx (m)", "dy (m)", "dz (m)", "dpsi (rad)")


def foxglove_layout() -> dict:
    """The layout as the dict Foxglove imports (Layouts > Import from file)."""
    image_topics = {
        t: {"visible": True, "cameraInfoTopic": c, "distance": 0.05, "planarProjectionFactor": 1}
        for t, c in zip(TOPIC_IMAGES, TOPIC_CALIBRATIONS)
    }
    three_d = {
        "followTf": "tcp",
        "followMode": "follow-position",
        "scene": {"transforms": {"showLabel": True, "axisScale": 0.6}},
        "transforms": {f"frame:{f}": {"visible": True} for f in ("world", "tcp", "goal", "socket",
                                                                  "wrist_a", "wrist_b")},
        "topics": {
            TOPIC_TF: {"visible": True},
            TOPIC_TCP: {"visible": True, "type": "axis", "axisScale": 0.5},
            TOPIC_GOAL: {"visible": True, "type": "axis", "axisScale": 0.5},
            **image_topics,
        },
        "cameraState": {"distance": 0.45, "perspective": True, "phi": 55, "thetaOffset": 35,
                        "targetOffset": [0, 0, 0], "target": [0, 0, 0], "targetOrientation": [0, 0, 0, 1],
                        "fovy": 45, "near": 0.005, "far": 50},
        "imageMode": {},
    }
    images = {
        pid: {"imageMode": {"imageTopic": t, "calibrationTopic": c}, "cameraState": {}, "scene": {},
              "transforms": {}, "topics": {}}
        for pid, t, c in zip(PANEL_IMAGES, TOPIC_IMAGES, TOPIC_CALIBRATIONS)
    }
    plot = {
        "paths": [{"value": f"{TOPIC_LABEL}.delta_p[{k}]", "enabled": True, "timestampMethod": "receiveTime",
                   "label": name} for k, name in enumerate(DELTA_P_NAMES)],
        "showXAxisLabels": True, "showYAxisLabels": True, "showLegend": True, "legendDisplay": "floating",
        "isSynced": True, "xAxisVal": "timestamp", "sidebarDimension": 240,
    }
    return {
        "configById": {PANEL_3D: three_d, **images, PANEL_PLOT: plot},
        "globalVariables": {},
        "userNodes": {},
        "playbackConfig": {"speed": 1},
        "layout": {
            "direction": "row",
            "first": PANEL_3D,
            "second": {"direction": "column", "first": {"direction": "row", "first": PANEL_IMAGES[0],
                                                        "second": PANEL_IMAGES[1]},
                       "second": PANEL_PLOT, "splitPercentage": 55},
            "splitPercentage": 50,
        },
    }


def layout_json() -> str:
    """The layout as JSON text (what docs/foxglove_layout.json holds)."""
    return json.dumps(foxglove_layout(), indent=2) + "\n"
