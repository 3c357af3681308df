"""The studio's browser panels, one module per panel (viser GUI).

Each panel builds its widgets once (`build`, inside its tab), turns clicks into commands
on the studio's queue (`PanelContext.run`: never touching the simulation), and updates
its text / progress from the published snapshot (`refresh`, UI thread, 4 Hz). Hooks from
the sim thread (`on_workcell`, `on_tick`, ...) only move existing handles.
"""
from __future__ import annotations

from web_panels.base import Panel, PanelContext
from web_panels.dataset import DatasetPanel
from web_panels.finetune import FinetunePanel
from web_panels.goal import GoalPanel
from web_panels.record import RecordPanel
from web_panels.run import RunPanel
from web_panels.scene import ScenePanel
from web_panels.sweep import SweepPanel
from web_panels.teleop import TeleopPanel

PANEL_CLASSES = [ScenePanel, TeleopPanel, GoalPanel, RecordPanel, SweepPanel, FinetunePanel, RunPanel, DatasetPanel]

__all__ = ["PANEL_CLASSES", "Panel", "PanelContext"]
