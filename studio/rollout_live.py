"""An insertion attempt that the studio can watch: `InsertionRollout` with a per-tick hook.

`policy.rollout.InsertionRollout.iterate()` blocks for the simulated motion of one
controller waypoint; it calls ``_track(StepInfo)`` on every control tick. The studio's
hook runs there (on the sim thread): it paces the motion to real time, publishes frames to
the browser, answers read-only commands, and raises to abort on Stop.
"""
from __future__ import annotations

from typing import Callable

from policy.rollout import InsertionRollout


class LiveRollout(InsertionRollout):
    def __init__(self, *args, hook: Callable[[], None], **kw):
        self._hook = hook
        super().__init__(*args, **kw)

    def _track(self, info) -> bool:
        super()._track(info)
        self._hook()
        return False
