"""What a studio command is: the queued request (`Command`) and the registered kind
(`CommandSpec`). Pure data: no simulation, no IO.

Every command the browser, the API or the CLI can send is one `CommandSpec` in one of the
``studio.ops_*`` modules' ``OPS`` tables (scene, teleop, recording, run, dataset);
`studio.app.StudioApp` registers them all and checks each one against the studio's state
in its one gate before ``fn(app, **args)`` runs on the sim thread.
"""
from __future__ import annotations

from collections.abc import Callable
from concurrent.futures import Future
from dataclasses import dataclass, field


@dataclass
class Command:
    """One queued request: the command's name, its arguments, who sent it (a client id:
    "api", a browser's, "cli"), and the future its result or refusal is delivered to."""
    op: str
    args: dict
    client: str
    future: Future = field(default_factory=Future)


@dataclass(frozen=True)
class CommandSpec:
    """A command kind. fn(app, **args) runs on the sim thread and returns a JSON-able dict.

    mutating: drives the robot or the scene, so it needs the control lease.
    live_ok: may run while an insertion runs. rec_ok: may run while a recording runs.
    stop: a stop, accepted from every client at any time and never refused.
    what: the action in plain words, for refusals ("change the scene")."""
    fn: Callable
    mutating: bool = True
    live_ok: bool = False
    rec_ok: bool = True
    stop: bool = False
    what: str = ""


#: A command that only reads or touches files (never the robot): any time, any client.
def read_only(fn: Callable, what: str = "") -> CommandSpec:
    return CommandSpec(fn, mutating=False, live_ok=True, what=what)
