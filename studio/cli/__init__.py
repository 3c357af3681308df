"""`studio`: the one command-line entry point, one module per command group.

Each group module has ``register(sub, groups)``: it adds its commands to the top-level
subparsers ``sub``; ``groups`` hands out nested groups that several modules share (e.g.
``collect``: sweep and wiggle from ``data``, rollouts from ``policy``). Commands are thin:
they parse, call the layer that owns the work, and print (JSON as the last line where
``--json`` is given). To add a group: a module here with ``register``, named in GROUPS.
"""
from __future__ import annotations

import argparse
import importlib
import os
import sys

os.environ.setdefault("MUJOCO_GL", "egl")

GROUPS = ("objects", "sim", "data", "dataset_tools", "policy", "experiments", "serve")


def build_parser(command: str | None = None) -> argparse.ArgumentParser:
    """The parser of every command, or only of the group modules that add `command` (a
    module's ``COMMANDS``): registering derives flags from config dataclasses whose modules
    import torch and MuJoCo, 2-3 s that `studio objects` or `studio sim` need not wait for."""
    from studio.cli.common import SharedGroups

    p = argparse.ArgumentParser(prog="studio", description="EasyInsert Studio")
    sub = p.add_subparsers(dest="cmd", required=True)
    groups = SharedGroups(sub)
    modules = [importlib.import_module(f"studio.cli.{name}") for name in GROUPS]
    wanted = [m for m in modules if command in m.COMMANDS] or modules
    for m in wanted:
        m.register(sub, groups)
    return p


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    first = next((a for a in argv if not a.startswith("-")), None)     # the command, when given
    args = build_parser(first).parse_args(argv)
    try:
        return int(args.fn(args) or 0)
    except KeyboardInterrupt:
        print("studio: interrupted", file=sys.stderr)
        return 130
