"""Ray glue: spread independent units of work (evaluation trials, dataset scenes) over
worker processes of a local Ray cluster or an existing one. The only module that imports
ray, and it does so lazily: the default one-worker paths never start it.

The model is one actor per worker: each runs ``setup(*args)`` once (load a policy, say)
and keeps what it returns as its state; every unit is then ``fn(state, item)`` on
whichever actor is free. ``setup`` and ``fn`` must be module-level functions (Ray pickles
them by reference, so the worker imports their module) and items and results must be
picklable. Units are dispatched one at a time per actor, so a slow unit never holds back
the others, and results come back to the driver, which alone reports progress.

Without an address the driver process is one of the workers (map_units): it runs units
from the start while a local cluster of N - 1 actors comes up, so Ray's start-up is not
paid up front (`prestart` begins it even earlier, before the caller's heavy imports).

Safety: a local cluster starts no dashboard, but Ray binds its gRPC ports on every
interface whatever it is told; what guards them is Ray's token (RAY_AUTH_MODE=token, its
default), so a local cluster is refused when that is off. Ray must only run on trusted
networks (docs/SCALE.md says how to point it at a cluster started with ``ray start --head``).

Failures: an actor that dies (a killed worker) is restarted once and its unit retried,
so unit functions must be idempotent (the dataset units redo an unfinished unit whole).
A unit that raises is reported as :class:`WorkerError` naming the unit. A local cluster
that does not come up (:class:`ClusterStartError`; Ray's node start-up times out on a
heavily loaded machine) is logged and leaves every unit to the driver: slower, same results.
A cluster at an address that cannot be joined is an error.
"""
from __future__ import annotations

import logging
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


class ClusterStartError(WorkerError):
    """Ray could not start a local cluster or join the one at an address."""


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


def _ray_env() -> None:
    """Ray's settings for this process, before Ray is first imported (it reads them then)."""
    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")   # no phoning home
    # Ray's core worker would otherwise install absl's failure-signal handler in the driver,
    # which takes SIGTERM from the command's own handler (stop between units, keep what is
    # done) and aborts the process with a stack dump instead.
    os.environ.setdefault("RAY_DISABLE_FAILURE_SIGNAL_HANDLER", "1")


@contextmanager
def cluster(workers: int, address: str | None = None, *, connect_timeout_s: float = 15.0) -> Iterator[dict]:
    """Connect this process to Ray for the duration of the block: a fresh local cluster of
    `workers` CPUs (or the one `prestart` began), or the existing cluster at `address` (it must offer at
    least `workers` CPUs). Yields {"address", "init_s", "cpus", "local"}. Leaves a
    connection that was already open (e.g. a test session's) as it was."""
    check_workers(workers, address)
    _ray_env()
    import ray

    t0 = time.perf_counter()
    started = _adopt_prestarted(workers, address)
    mine = started is not None or not ray.is_initialized()
    if mine and started is None:
        kw = _init_kwargs(workers, address)
        try:
            _init_with_timeout(ray, kw, connect_timeout_s if address is not None else None)
        except WorkerError:
            raise
        except Exception as e:  # noqa: BLE001 - ray raises ConnectionError, RuntimeError, ValueError...
            with suppress(Exception):
                ray.shutdown()
            raise _connect_error(address, e) from None
    try:
        cpus = int(ray.cluster_resources().get("CPU", 0))
        if cpus < workers:
            raise WorkerError(f"the Ray cluster has {cpus} CPUs, fewer than --workers {workers}")
        yield {"address": address or "local", "init_s": round(time.perf_counter() - t0, 2), "cpus": cpus,
               "local": address is None}
    finally:
        if started is not None:     # its own thread shuts it down
            started["stop"].set()
            started["thread"].join()
        elif mine:
            ray.shutdown()


def _init_kwargs(cpus: int, address: str | None) -> dict[str, Any]:
    """ray.init's arguments: a local cluster of `cpus` CPUs, or the cluster at `address`."""
    kw: dict[str, Any] = {"include_dashboard": False, "log_to_driver": True, "configure_logging": False}
    if address is None:
        # No dashboard, a small object store (units move only small records). Ray 2.61
        # maps 127.0.0.1 to the node's address and binds its gRPC ports on all
        # interfaces whatever it is told, so what guards them is Ray's token
        # (_require_token_auth), not the address.
        _require_token_auth()
        kw.update(num_cpus=cpus, object_store_memory=128 * 1024 ** 2)
    else:
        kw.update(address=address)
    return kw


class _NotMainThreadNote(logging.Filter):
    """Drops Ray's warning that a ray.init outside the main thread sets no SIGTERM
    handler: the main thread keeps the command's own, which is what we want."""

    def filter(self, record: logging.LogRecord) -> bool:
        return "SIGTERM handler is not set" not in record.getMessage()


logging.getLogger("ray._private.worker").addFilter(_NotMainThreadNote())
_log = logging.getLogger(__name__)


def _require_token_auth() -> None:
    """Refuse to start a local cluster whose ports would be open without a token."""
    from ray._raylet import AuthenticationMode, get_authentication_mode

    if get_authentication_mode() != AuthenticationMode.TOKEN:
        raise WorkerError("Ray token authentication is off (RAY_AUTH_MODE=disabled): a local cluster's ports "
                          "listen on every interface, so the studio starts one only with RAY_AUTH_MODE=token "
                          "(Ray's default); unset RAY_AUTH_MODE or pass --ray-address to a cluster you run")


def _connect_error(address: str | None, e: BaseException) -> ClusterStartError:
    where = f"the Ray cluster at {address!r}" if address else "a local Ray cluster"
    return ClusterStartError(f"cannot connect to {where}: {type(e).__name__}: {e}")


# A local cluster being brought up in the background (prestart), adopted by the next
# cluster() that asks for the same CPUs: {"thread", "cpus", "err"}.
_prestarted: dict[str, Any] = {}
_prestart_lock = threading.Lock()


def local_actors(workers: int, address: str | None) -> int:
    """How many Ray actors a local run of `workers` workers starts: the driver process
    is one of the workers (it starts on the units at once, while Ray comes up), so
    workers - 1; with --ray-address every worker is an actor of that cluster."""
    return workers if address is not None else workers - 1


def prestart(workers: int, address: str | None = None) -> None:
    """Start bringing up the local Ray cluster that a later ``map_units(workers=...)``
    will use, in a background thread, so that Ray's start-up (about 2 s here) overlaps
    the caller's own imports and model loading. Does nothing for one worker or for
    --ray-address (joining a cluster is quick). Errors surface in map_units."""
    check_workers(workers, address)
    if address is not None or workers < 2:
        return
    with _prestart_lock:
        if _prestarted:
            return
        _ray_env()
        import ray

        if ray.is_initialized():
            return
        cpus = local_actors(workers, address)
        box: dict[str, Any] = {"cpus": cpus, "err": None, "ready": threading.Event(), "stop": threading.Event()}

        def own():
            # One thread starts the cluster and stops it: Ray's processes die with the
            # thread that started them (PR_SET_PDEATHSIG), so it lives as long as they do.
            try:
                ray.init(**_init_kwargs(cpus, None))
            except BaseException as e:      # noqa: BLE001 - re-raised by the adopter
                box["err"] = e
                return
            finally:
                box["ready"].set()
            box["stop"].wait()
            ray.shutdown()

        box["thread"] = threading.Thread(target=own, name="ray-prestart", daemon=True)
        box["thread"].start()
        _prestarted.update(box)


def _adopt_prestarted(cpus: int, address: str | None) -> dict | None:
    """Wait for a prestarted local cluster of `cpus` CPUs; its record if this call now owns it."""
    with _prestart_lock:
        box = dict(_prestarted) if address is None and _prestarted.get("cpus") == cpus else None
        if box is not None:
            _prestarted.clear()
    if box is None:
        return None
    box["ready"].wait()
    if box["err"] is not None:
        box["thread"].join()
        if isinstance(box["err"], WorkerError):
            raise box["err"]
        raise _connect_error(None, box["err"])
    return box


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
        raise ClusterStartError(f"cannot connect to the Ray cluster at {kw.get('address')!r}: "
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


class _Units:
    """The shared queue of one map_units call: which unit is next, what finished, the
    first failure, and reporting (in item order when `ordered`). The driver's own loop
    and the Ray dispatch loop take from it alike; on_result runs under its lock."""

    def __init__(self, items: list, on_result, ordered: bool, cancel: threading.Event | None, label):
        self.items, self.on_result, self.ordered, self.cancel, self.label = items, on_result, ordered, cancel, label
        self.results: list[Any] = [None] * len(items)
        self.done = [False] * len(items)
        self.lock = threading.Lock()
        self.nxt = self.emitted = 0
        self.error: BaseException | None = None

    def take(self) -> int | None:
        """The index of the next unit to run, or None: all handed out, cancelled or failed."""
        with self.lock:
            if self.error is not None or (self.cancel is not None and self.cancel.is_set()) \
                    or self.nxt >= len(self.items):
                return None
            self.nxt += 1
            return self.nxt - 1

    def finish(self, i: int, result: Any) -> None:
        with self.lock:
            self.results[i], self.done[i] = result, True
            if self.on_result is None:
                return
            if not self.ordered:
                self.on_result(i, result)
            while self.emitted < len(self.items) and self.done[self.emitted]:
                if self.ordered:
                    self.on_result(self.emitted, self.results[self.emitted])
                self.emitted += 1

    def fail(self, err: BaseException) -> None:
        with self.lock:
            if self.error is None:
                self.error = err

    def exhausted(self) -> bool:
        """No unit will be handed out any more (all taken, cancelled or failed)."""
        with self.lock:
            return self.error is not None or (self.cancel is not None and self.cancel.is_set()) \
                or self.nxt >= len(self.items)

    def stopped(self) -> bool:
        return self.error is not None

    def flush(self) -> None:
        """After a cancel: report, in order, what finished behind a unit never run."""
        with self.lock:
            if self.on_result is not None and self.ordered:
                for j in range(self.emitted, len(self.items)):
                    if self.done[j]:
                        self.on_result(j, self.results[j])
            self.emitted = len(self.items)


def map_units(setup: Callable, setup_args: tuple, fn: Callable, items: Sequence[Any], *, workers: int,
              address: str | None = None, threads: int = 1, on_result: Callable[[int, Any], None] | None = None,
              ordered: bool = True, cancel: threading.Event | None = None,
              label: Callable[[Any], str] = repr, local_state: Any = None,
              teardown: Callable[[Any], None] | None = None) -> list[Any]:
    """Run ``fn(state, item)`` for every item over `workers` workers, each with
    ``state = setup(*setup_args)``. Returns the results in item order (None for items
    not run because `cancel` was set).

    Without `address` the driver process is one of the workers: it runs units from the
    first second, in this thread, while a local Ray cluster of workers - 1 actors comes
    up in another (started earlier by `prestart`, if called); units go to whichever
    worker is free, so a job shorter than Ray's start-up simply finishes here. With an
    `address` every worker is an actor of that cluster. local_state: the driver's state
    if the caller has built it already (else setup(*setup_args) here); teardown(state)
    closes it at the end.

    on_result(index, result) is called in item order when `ordered` (a result waits for
    those before it), else as units finish; from the driver's thread or the Ray thread,
    one call at a time. Raises WorkerError naming the first unit that failed (after
    stopping the others)."""
    check_workers(workers, address)
    units = _Units(list(items), on_result, ordered, cancel, label)
    if not units.items:
        return units.results
    if address is not None:
        _dispatch_on_ray(units, setup, setup_args, fn, workers, address, threads)
    else:
        ray_side = threading.Thread(target=_dispatch_on_ray, name="ray-dispatch", daemon=True,
                                    args=(units, setup, setup_args, fn, local_actors(workers, None), None, threads))
        ray_side.start()
        try:
            _run_in_driver(units, setup, setup_args, fn, threads, local_state, teardown)
        except BaseException as e:      # KeyboardInterrupt: stop the Ray side too
            units.fail(e)
            raise
        finally:
            ray_side.join()
    if units.error is not None:
        raise units.error
    units.flush()
    return units.results


@contextmanager
def _torch_threads(n: int) -> Iterator[None]:
    """Run the block with n intra-op torch threads (the driver shares the cores with the
    actors), restoring the process's setting after (a studio job runs in a process that
    has other work)."""
    torch = sys.modules.get("torch")
    if n <= 0 or torch is None:
        yield
        return
    old = torch.get_num_threads()
    torch.set_num_threads(n)
    try:
        yield
    finally:
        torch.set_num_threads(old)


def _run_in_driver(units: _Units, setup, setup_args, fn, threads, state, teardown) -> None:
    """The driver's share: take units until none are left."""
    with _torch_threads(threads):
        if state is None:
            state = setup(*setup_args)
        try:
            while (i := units.take()) is not None:
                try:
                    r = fn(state, units.items[i])
                except Exception as e:  # noqa: BLE001 - reported as the unit's failure
                    units.fail(WorkerError(f"unit {units.label(units.items[i])} failed: {e!r}"))
                    return
                units.finish(i, r)
        finally:
            if teardown is not None:
                teardown(state)


def _dispatch_on_ray(units: _Units, setup, setup_args, fn, n_actors: int, address: str | None,
                     threads: int) -> None:
    """The Ray share: up to n_actors actors, each taking a unit once it is ready (so a
    unit never waits on an actor still importing while the driver could run it)."""
    if n_actors < 1 or units.exhausted():
        return
    try:
        with cluster(n_actors, address):
            import ray

            if units.exhausted():
                return
            Host = ray.remote(num_cpus=1, max_restarts=1, max_task_retries=1)(_Host)
            actors = [Host.remote(setup, setup_args, threads) for _ in range(min(n_actors, len(units.items)))]
            pending: dict[Any, tuple[int | None, Any]] = {a.pid.remote(): (None, a) for a in actors}
            try:
                while pending and not units.stopped():
                    ready, _ = ray.wait(list(pending), num_returns=1, timeout=0.2)
                    if not ready:
                        if all(i is None for i, _ in pending.values()) and units.exhausted():
                            return      # the driver ran out of units before any actor was ready
                        continue
                    i, actor = pending.pop(ready[0])
                    try:
                        res = ray.get(ready[0])
                    except ray.exceptions.RayTaskError as e:
                        what = f"unit {units.label(units.items[i])}" if i is not None else "a worker's setup"
                        units.fail(WorkerError(f"{what} failed in a worker: {e.cause!r}"))
                        return
                    except ray.exceptions.RayError as e:
                        what = f"unit {units.label(units.items[i])}" if i is not None else "a worker"
                        units.fail(WorkerError(f"{what} lost: {type(e).__name__}: {e}"))
                        return
                    if i is not None:
                        units.finish(i, res)
                    j = units.take()
                    if j is not None:
                        pending[actor.run.remote(fn, units.items[j])] = (j, actor)
            finally:
                for a in actors:        # also ends units still in flight (error) and idle actors
                    ray.kill(a, no_restart=True)
    except BaseException as e:      # noqa: BLE001 - the cluster would not start: the caller raises it
        err = e if isinstance(e, WorkerError) else _connect_error(address, e)
        if address is None and isinstance(err, ClusterStartError):
            # The driver is a worker too: a local cluster that will not come up (Ray's node
            # start-up timing out on a loaded machine, say) costs speed, not the run.
            _log.warning("%s; running the remaining units in this process", err)
            return
        units.fail(err)
