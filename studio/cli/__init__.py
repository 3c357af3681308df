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


def wanted_modules(modules: list, command: str | None, subcommand: str | None = None) -> list:
    """The group modules that `studio COMMAND SUBCOMMAND` needs: those whose ``COMMANDS``
    name the command (all of them for no or an unknown command). Of a group that several
    modules add to (``collect``), a module that declares its own subcommands of it
    (``SUBCOMMANDS``) is left out when the subcommand is another module's, so `studio
    collect sweep` does not import torch for `collect rollouts`; with no or an unknown
    subcommand every module of the group registers, so help and errors list all."""
    hits = [m for m in modules if command in m.COMMANDS]
    narrow = [m for m in hits if subcommand in getattr(m, "SUBCOMMANDS", {}).get(command, (subcommand,))]
    return narrow or hits or modules


def build_parser(command: str | None = None, subcommand: str | None = None) -> argparse.ArgumentParser:
    """The parser of every command, or only of the group modules that add `command` (a
    module's ``COMMANDS``, narrowed by ``SUBCOMMANDS``, `wanted_modules`): registering
    derives flags from config dataclasses whose modules import torch and MuJoCo, 2-3 s that
    `studio objects`, `studio sim` or `studio collect dataset` need not wait for."""
    from studio.cli.common import SharedGroups

    p = argparse.ArgumentParser(prog="studio", description="EasyInsert Studio")
    sub = p.add_subparsers(dest="cmd", required=True)
    groups = SharedGroups(sub)
    modules = [importlib.import_module(f"studio.cli.{name}") for name in GROUPS]
    for m in wanted_modules(modules, command, subcommand):
        m.register(sub, groups)
    return p


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    words = [a for a in argv if not a.startswith("-")]
    # the command and the word after it (a subcommand where the command is a group), when given
    args = build_parser(*(words[:2] + [None, None])[:2]).parse_args(argv)
    try:
        return int(args.fn(args) or 0)
    except KeyboardInterrupt:
        print("studio: interrupted", file=sys.stderr)
        return 130
