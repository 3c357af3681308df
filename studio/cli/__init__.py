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


def build_parser() -> argparse.ArgumentParser:
    from studio.cli.common import SharedGroups

    p = argparse.ArgumentParser(prog="studio", description="EasyInsert Studio")
    sub = p.add_subparsers(dest="cmd", required=True)
    groups = SharedGroups(sub)
    for name in GROUPS:
        importlib.import_module(f"studio.cli.{name}").register(sub, groups)
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return int(args.fn(args) or 0)
    except KeyboardInterrupt:
        print("studio: interrupted", file=sys.stderr)
        return 130
