"""Helpers every command group shares: errors, object resolution, progress, numbers,
JSON output and flags derived from the config dataclasses."""
from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any


def die(msg: str, code: int = 2):
    """Print `studio: error: MSG` and exit (2: bad input)."""
    print(f"studio: error: {msg}", file=sys.stderr)
    raise SystemExit(code)


def resolve(name_or_path: str):
    """A library name or an object file path -> ObjectSpec (or a clear error)."""
    from sim.objects import ObjectFileError, resolve_object

    try:
        return note_changes([resolve_object(name_or_path)])[0]
    except ObjectFileError as e:
        die(str(e))


def note_changes(specs: list) -> list:
    """Print what the loader changed in each valid object file (`ObjectSpec.notes`) to
    stderr, once per object, and pass the specs through."""
    for s in specs:
        for n in getattr(s, "notes", ()):
            print(f"studio: note: {n}", file=sys.stderr)
    return specs


def expand(objects: str) -> list:
    """'train' | 'heldout' | NAME_OR_PATH[,...] -> [ObjectSpec] (or a clear error)."""
    from data.recipes import expand_objects
    from sim.objects import ObjectFileError

    try:
        return note_changes(expand_objects(objects.split(",")))
    except ObjectFileError as e:
        die(str(e))


def progress_bar(total: int, desc: str):
    """A tqdm bar on a terminal; plain `progress DONE/TOTAL` lines (2 Hz) when piped, so
    logs and supervising scripts can follow a long job. Returns (bar, callback); the
    callback takes (done, total, info) and follows a changing total."""
    from tqdm import tqdm

    tty = sys.stderr.isatty()
    bar = tqdm(total=total, desc=desc, unit="sample", file=sys.stderr, dynamic_ncols=True,
               disable=not tty)
    last = [0.0]

    def cb(done, tot, info):
        bar.total = tot
        if tty:
            bar.n = done
            bar.set_postfix(info, refresh=False)
            bar.refresh()
        elif time.monotonic() - last[0] >= 0.5 or done >= tot:
            last[0] = time.monotonic()
            print(f"progress {done}/{tot} {desc}", file=sys.stderr, flush=True)

    return bar, cb


def parse_range(s: str, what: str) -> tuple[float, float]:
    """'LO-HI' -> (lo, hi) with 0 <= lo <= hi, finite."""
    try:
        lo, hi = (float(x) for x in s.split("-", 1))
    except ValueError:
        die(f"{what} must look like LO-HI (e.g. 3-6), got {s!r}")
    if not (math.isfinite(lo) and math.isfinite(hi) and 0 <= lo <= hi):
        die(f"{what}: need finite 0 <= LO <= HI, got {s!r}")
    return lo, hi


def write_json(path: str | Path, obj: Any) -> None:
    """Write a result JSON atomically (a crash never leaves half of one)."""
    from sim.files import atomic_write_json

    atomic_write_json(path, obj, indent=1)


def command_line() -> str:
    return " ".join(["studio", *sys.argv[1:]])


class SharedGroups:
    """Nested command groups that several modules add to (`collect`, `dataset`)."""

    def __init__(self, sub):
        self._sub = sub
        self._groups: dict[str, Any] = {}

    def get(self, name: str, help: str):
        if name not in self._groups:
            self._groups[name] = self._sub.add_parser(name, help=help).add_subparsers(dest=f"{name}_cmd",
                                                                                  required=True)
        return self._groups[name]


def config_arg(parser: argparse.ArgumentParser, cls, name: str, help: str | None = None, *,
               flag: str | None = None, **kw) -> None:
    """A flag whose default and type come from the config dataclass field `cls.name`
    (`--some-field`), so the default lives in one place. Booleans that default to False
    become `store_true` switches, those that default to True `--no-some-field` switches."""
    f = {x.name: x for x in dataclasses.fields(cls)}[name]
    default = f.default if f.default is not dataclasses.MISSING else f.default_factory()
    if isinstance(default, bool):
        flag = flag or "--" + ("" if not default else "no-") + name.replace("_", "-")
        parser.add_argument(flag, dest=name, action="store_false" if default else "store_true", help=help, **kw)
        return
    flag = flag or "--" + name.replace("_", "-")
    typ = type(default) if default is not None and not isinstance(default, (tuple, list, dict)) else None
    if typ is not None:
        kw.setdefault("type", typ)
    parser.add_argument(flag, dest=name, default=default,
                        help=(help + " " if help else "") + f"(default: {default})", **kw)


def number(value: float, what: str, lo: float | None = None, hi: float | None = None) -> float:
    """A finite number within [lo, hi], or a clear error."""
    if not math.isfinite(value) or (lo is not None and value < lo) or (hi is not None and value > hi):
        rng = f" within [{lo}, {hi}]" if lo is not None and hi is not None else (
            f" >= {lo}" if lo is not None else (f" <= {hi}" if hi is not None else ""))
        die(f"{what} must be a finite number{rng}, got {value}")
    return value


def die_units(e) -> None:
    """A unit-based build (dataset, rollouts) stopped by a worker failure: finished units stay."""
    die(f"{e} (finished units are kept; rerun the same command to resume)", 1)


def stop_on_signals():
    """An Event that SIGINT, SIGTERM and SIGHUP set (a collection polls it as its cancel)."""
    import signal
    import threading

    ev = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
        signal.signal(sig, lambda *_: ev.set())
    return ev


def run_units(desc: str, build: Callable[..., dict], bad_input: tuple = ()) -> int:
    """Run a resumable unit-based build (a dataset, rollouts) with a progress bar:
    build(progress_callback, cancel_event) -> its summary, printed as JSON. Exit code 1 when
    units failed; a worker failure or an exception of `bad_input` ends with a clear error.
    SIGINT, SIGTERM and SIGHUP stop it between units: no unit is handed out after, the
    units in flight finish (on this process, a unit cut short is redone whole on the next
    run), the summary says so and the exit code is 3."""
    from data.workers import WorkerError

    stop = stop_on_signals()
    bar, cb = progress_bar(1, desc)
    try:
        res = build(cb, stop)
    except bad_input as e:
        die(str(e))
    except WorkerError as e:
        die_units(e)
    finally:
        bar.close()
    res["stopped_by_signal"] = stop.is_set()
    print(json.dumps(res))
    if stop.is_set():
        print(f"studio: {desc} stopped by a signal with {res['done_samples']} of {res['samples_target']} samples "
              f"in finished units; run the same command again to finish it", file=sys.stderr)
        return 3
    return 0 if not res["failures"] else 1


def print_json(obj: Any) -> None:
    print(json.dumps(obj, default=str))
