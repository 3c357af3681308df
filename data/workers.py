"""Ray glue: spread independent units of work (evaluation trials, dataset scenes) over
worker processes of a local Ray cluster or an existing one. The only module that imports
ray, and it does so lazily: the default one-worker paths never start it.

The model is one actor per worker: each runs ``setup(*args)`` once (load a policy, say)
and keeps what it returns as its state; every unit is then ``fn(state, item)`` on
whichever actor is free. ``setup`` and ``fn`` must be module-level functions (Ray pickles
them by reference, so the worker imports their module) and items and results must be
picklable. Units are dispatched one at a time per actor, so a slow unit never holds back
the others, and results come back to the driver, which alone reports progress.

Safety: a local cluster binds every port to 127.0.0.1 and starts no dashboard. Ray has no
authentication of its own beyond its token; it must only run on trusted networks
(docs/SCALE.md says how to point it at a cluster started with ``ray start --head``).

Failures: an actor that dies (a killed worker) is restarted once and its unit retried,
so unit functions must be idempotent (the dataset units redo an unfinished unit whole).
A unit that raises is reported as :class:`WorkerError` naming the unit.
"""
from __future__ import annotations

import os
import re
import sys
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager, suppress
from typing import Any

# An address is "auto" (the cluster `ray start` started on this machine), HOST:PORT, or
# ray://HOST:PORT (Ray Client).
_ADDRESS = re.compile(r"^(auto|(ray://)?[A-Za-z0-9_.\-\[\]:]+:\d{1,5})$")


class WorkerError(RuntimeError):
    """A unit failed in a worker, or the cluster could not be reached or used."""


def check_workers(workers: int, address: str | None = None) -> None:
    """Validate --workers / --ray-address before anything starts (ValueError names the problem)."""
    if not isinstance(workers, int) or isinstance(workers, bool) or workers < 1:
        raise ValueError(f"--workers must be an integer >= 1, got {workers!r}")
    if address is not None:
        if not _ADDRESS.match(address):
            raise ValueError(f"--ray-address must be 'auto', HOST:PORT or ray://HOST:PORT, got {address!r}")
        port = int(address.rsplit(":", 1)[1]) if address != "auto" else 1
        if not 1 <= port <= 65535:
            raise ValueError(f"--ray-address: port {port} is out of range")


def uses_ray(workers: int, address: str | None) -> bool:
    """Whether (workers, address) asks for Ray at all (one local worker runs in process)."""
    return workers > 1 or address is not None


@contextmanager
def cluster(workers: int, address: str | None = None, *, connect_timeout_s: float = 15.0) -> Iterator[dict]:
    """Connect this process to Ray for the duration of the block: a fresh local cluster of
    `workers` CPUs on loopback, or the existing cluster at `address` (it must offer at
    least `workers` CPUs). Yields {"address", "init_s", "cpus", "local"}. Leaves a
    connection that was already open (e.g. a test session's) as it was."""
    check_workers(workers, address)
    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")   # no phoning home
    import ray

    t0 = time.perf_counter()
    mine = not ray.is_initialized()
    if mine:
        kw: dict[str, Any] = {"include_dashboard": False, "log_to_driver": True, "configure_logging": False}
        if address is None:
            # Everything on loopback; a small object store (units move only small records).
            kw.update(num_cpus=workers, _node_ip_address="127.0.0.1", object_store_memory=128 * 1024 ** 2)
        else:
            kw.update(address=address)
        try:
            _init_with_timeout(ray, kw, connect_timeout_s if address is not None else None)
        except WorkerError:
            raise
        except Exception as e:  # noqa: BLE001 - ray raises ConnectionError, RuntimeError, ValueError...
            with suppress(Exception):
                ray.shutdown()
            where = f"the Ray cluster at {address!r}" if address else "a local Ray cluster"
            raise WorkerError(f"cannot connect to {where}: {type(e).__name__}: {e}") from None
    try:
        cpus = int(ray.cluster_resources().get("CPU", 0))
        if cpus < workers:
            raise WorkerError(f"the Ray cluster has {cpus} CPUs, fewer than --workers {workers}")
        yield {"address": address or "local", "init_s": round(time.perf_counter() - t0, 2), "cpus": cpus,
               "local": address is None}
    finally:
        if mine:
            ray.shutdown()


def _init_with_timeout(ray, kw: dict, timeout_s: float | None) -> None:
    """ray.init, bounded in time when joining a cluster (a wrong address otherwise keeps
    retrying for a minute or more)."""
    if timeout_s is None:
        ray.init(**kw)
        return
    box: dict[str, BaseException | None] = {"err": None}

    def go():
        try:
            ray.init(**kw)
        except BaseException as e:      # noqa: BLE001 - re-raised in the caller's thread
            box["err"] = e

    th = threading.Thread(target=go, daemon=True)
    th.start()
    th.join(timeout_s)
    if th.is_alive():
        raise WorkerError(f"cannot connect to the Ray cluster at {kw.get('address')!r}: "
                          f"no answer within {timeout_s:.0f} s")
    if box["err"] is not None:
        raise box["err"]


class _Host:
    """One worker process: its state from `setup`, and the units run on it."""

    def __init__(self, setup: Callable, args: tuple, threads: int):
        if threads > 0:
            # Several workers share the cores: one intra-op thread each (oversubscribed
            # OpenMP threads stall each other). Set before the setup imports torch.
            for var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS"):
                os.environ[var] = str(threads)
            if "torch" in sys.modules or _torch_available():
                import torch

                torch.set_num_threads(threads)
        self.state = setup(*args)

    def run(self, fn: Callable, item: Any) -> Any:
        return fn(self.state, item)

    def pid(self) -> int:
        return os.getpid()


def _torch_available() -> bool:
    import importlib.util

    return importlib.util.find_spec("torch") is not None


def map_units(setup: Callable, setup_args: tuple, fn: Callable, items: Sequence[Any], *, workers: int,
              address: str | None = None, threads: int = 1, on_result: Callable[[int, Any], None] | None = None,
              ordered: bool = True, cancel: threading.Event | None = None,
              label: Callable[[Any], str] = repr) -> list[Any]:
    """Run ``fn(state, item)`` for every item on `workers` Ray actors (each with
    ``state = setup(*setup_args)``). Returns the results in item order (None for items
    not run because `cancel` was set).

    on_result(index, result) is called in the driver, in item order when `ordered`
    (a result waits for those before it), else as units finish.
    Raises WorkerError naming the first unit that failed (after stopping the others)."""
    check_workers(workers, address)
    items = list(items)
    results: list[Any] = [None] * len(items)
    if not items:
        return results
    with cluster(workers, address):
        import ray

        Host = ray.remote(num_cpus=1, max_restarts=1, max_task_retries=1)(_Host)
        n_actors = min(workers, len(items))
        actors = [Host.remote(setup, setup_args, threads) for _ in range(n_actors)]
        pending: dict[Any, tuple[int, Any]] = {}     # ObjectRef -> (item index, actor)
        nxt = 0
        for a in actors:
            if nxt < len(items):
                pending[a.run.remote(fn, items[nxt])] = (nxt, a)
                nxt += 1
        done = [False] * len(items)
        emitted = 0
        try:
            while pending:
                ready, _ = ray.wait(list(pending), num_returns=1)
                ref = ready[0]
                i, actor = pending.pop(ref)
                try:
                    results[i] = ray.get(ref)
                except ray.exceptions.RayTaskError as e:
                    raise WorkerError(f"unit {label(items[i])} failed in a worker: {e.cause!r}") from None
                except ray.exceptions.RayError as e:
                    raise WorkerError(f"unit {label(items[i])} lost: {type(e).__name__}: {e}") from None
                done[i] = True
                if (cancel is None or not cancel.is_set()) and nxt < len(items):
                    pending[actor.run.remote(fn, items[nxt])] = (nxt, actor)
                    nxt += 1
                if on_result is not None:
                    if ordered:
                        while emitted < len(items) and done[emitted]:
                            on_result(emitted, results[emitted])
                            emitted += 1
                    else:
                        on_result(i, results[i])
            if on_result is not None and ordered:   # after a cancel: what finished, in order
                for j in range(emitted, len(items)):
                    if done[j]:
                        on_result(j, results[j])
        finally:
            for a in actors:        # also ends units still in flight (cancel, error)
                ray.kill(a, no_restart=True)
    return results
