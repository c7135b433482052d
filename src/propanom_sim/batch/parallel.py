"""Where per-trial work runs: this process, a local process pool, or a Dask cluster.

The batch tools (``propanom-generate``, ``propanom-fit-detector``, ``propanom-relabel``,
``propanom-experiment``) split their work into tasks that are pure functions of their
arguments, and combine the results on the caller in a fixed order. That makes the output the
same bytes whoever ran the tasks: one process, ``workers`` local processes, or the workers of
a Dask distributed cluster given by ``scheduler`` (``tcp://host:8786``), provided the workers
run the same versions of the packages that compute (checked on connecting, :data:`PINNED`).
Workers need only the installed package: tasks carry their data and return their results,
nothing is shared through a filesystem.

On a cluster a worker can die mid-task. Dask then runs the task again on another worker (up
to ``distributed.scheduler.allowed-failures`` times); the caller receives each result once
and :attr:`TaskPool.retried` names the tasks that were re-run, and on which lost worker.
"""

from __future__ import annotations

import contextlib
import itertools
import multiprocessing
import pickle
import sys
import time
import uuid
from collections.abc import Callable, Hashable, Iterable, Iterator, Mapping
from concurrent.futures import FIRST_COMPLETED, CancelledError, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, field
from typing import Any

from propanom_sim.errors import SchedulerError

#: Distributions whose versions decide the bytes of a result: workers must match the caller.
PINNED = ("propanom", "numpy", "numba", "scipy", "rosbags", "backports.zstd", "mcap")
#: Modules the local pool's fork server imports once (the tasks' own, and what they import).
#: A module of a package above this one whose functions run as tasks adds itself with
#: :func:`preload` when it is imported, so this ground-floor module names none of them.
PRELOAD: list[str] = ["propanom_sim.batch.generate", "propanom_sim.data.bag2data"]
#: Seconds a run waits for a cluster with no workers (at the start, or after losing them all).
WORKER_TIMEOUT_S = 60.0
#: Dask settings for the scheduler and workers that serve these tasks (seconds each). Dask's
#: defaults poll for its diagnostics many times a second in every process: the 20 ms
#: event-loop tick, the 10 ms statistical profiler, the 100 ms memory monitor and the 500 ms
#: system monitor kept 0.15 cores busy on an idle 2-worker cluster here (docs/scale.md), 0.03
#: with these. Give them to ``dask scheduler`` and ``dask worker`` as environment variables
#: (:func:`dask_env`); memory limits, spilling and the profiler stay on, at a coarser pace.
DASK_CONFIG = {
    "distributed.admin.tick.interval": "1s",
    "distributed.admin.system-monitor.interval": "2s",
    "distributed.worker.memory.monitor-interval": "1s",
    "distributed.worker.profile.interval": "100ms",
    "distributed.worker.profile.cycle": "10s",
}
#: Failures of a task's environment rather than of its inputs: reported in one line.
_ENVIRONMENT_ERRORS = (
    ImportError,
    pickle.PickleError,
    EOFError,
    BrokenProcessPool,
    CancelledError,
)


def preload(module: str) -> None:
    """Have the local pool's fork server import ``module`` (a task module: ``__name__``).

    Takes effect for a fork server started afterwards (see :func:`_context`); the modules a
    caller submits tasks of are imported by then, so theirs are listed.
    """
    if module not in PRELOAD:
        PRELOAD.append(module)


@dataclass(frozen=True)
class Retry:
    """A task that ran again because the worker running it (or holding its result) was lost."""

    task: Hashable
    worker: str


@dataclass
class TaskPool:
    """Runs tasks in-process (``workers <= 1``), on local processes, or on a Dask cluster.

    Use as a context manager; nested ``with`` blocks share one connection (or process pool),
    released when the outermost ends, and :meth:`map` enters it for its own duration if the
    caller did not. ``client`` lets a caller pass a connected ``distributed.Client`` instead of
    an address (tests, notebooks); it is not closed. Task keys (the ``tasks`` mapping's keys)
    should say what the task is: they name the tasks that ran again after a worker was lost.
    """

    workers: int = 1
    scheduler: str | None = None
    client: Any = None
    worker_timeout_s: float = WORKER_TIMEOUT_S
    retried: list[Retry] = field(default_factory=list)

    def __post_init__(self) -> None:
        self._pool: ProcessPoolExecutor | None = None
        self._own_client = False
        self._run = uuid.uuid4().hex
        self._keys = itertools.count()  # unique Dask keys over every map of this pool
        self._shared: dict[int, tuple[Any, Any]] = {}
        self._depth = 0  # nested with-blocks

    def describe(self) -> str:
        """Where the tasks run, e.g. ``Dask cluster at tcp://10.0.0.5:8786 (16 workers, 16
        threads)``; on a cluster, call it inside the ``with`` block."""
        if self.client is not None:
            threads = self.client.nthreads()
            return (
                f"Dask cluster at {self.client.scheduler.address} ({len(threads)} workers, "
                f"{sum(threads.values())} threads)"
            )
        if self.workers > 1:
            return f"{self.workers} local processes"
        return "this process"

    def __enter__(self) -> TaskPool:
        self._depth += 1
        if self._depth > 1:
            return self
        try:
            if self.client is None and self.scheduler is not None:
                self._connect()
            elif self.client is None and self.workers > 1:
                self._pool = ProcessPoolExecutor(max_workers=self.workers, mp_context=_context())
        except BaseException:
            self._depth -= 1
            raise
        return self

    def _connect(self) -> None:
        from distributed import Client

        try:
            # Waits distributed.comm.timeouts.connect (30 s; environment variable
            # DASK_DISTRIBUTED__COMM__TIMEOUTS__CONNECT) for the scheduler.
            self.client = Client(self.scheduler)
        except (OSError, TimeoutError, ValueError) as exc:
            raise SchedulerError(
                f"cannot reach the Dask scheduler at {self.scheduler}: {exc}"
            ) from None
        self._own_client = True
        try:
            self._check_workers()
        except BaseException:
            self._close_client()
            raise

    def _check_workers(self) -> None:
        """At least one worker within the timeout, and the caller's :data:`PINNED` versions."""
        try:
            self.client.wait_for_workers(1, timeout=self.worker_timeout_s)
        except TimeoutError:
            raise SchedulerError(
                f"the Dask scheduler at {self.scheduler} has no workers after "
                f"{self.worker_timeout_s:.0f} s"
            ) from None
        mine = _versions()
        for worker, theirs in self.client.run(_versions).items():
            differ = version_mismatch(mine, theirs)
            if differ:
                raise SchedulerError(
                    f"worker {worker} runs other package versions ({differ}): results would "
                    "not be the same bytes; install the same environment on the workers"
                )

    def _close_client(self) -> None:
        if self._own_client:
            self.client.close()
            self.client = None
            self._own_client = False

    def __exit__(self, *exc_info) -> None:
        self._depth -= 1
        if self._depth > 0:
            return
        if self._pool is not None:
            self._pool.shutdown(cancel_futures=True)
            self._pool = None
        self._shared.clear()
        self._close_client()

    def share(self, value: Any) -> Any:
        """A handle to pass ``value`` (a detector) to many tasks of this ``with`` block.

        On a cluster it is sent to every worker (so a lost worker loses no copy), once per
        value object; elsewhere it is the value itself. Changing the value afterwards does
        not change what the workers hold.
        """
        if self.client is None:
            if self.scheduler is not None:
                raise RuntimeError("TaskPool.share() needs the pool's with block (connected)")
            return value
        if id(value) not in self._shared:
            handle = self.client.scatter(value, broadcast=True, hash=False)
            self._shared[id(value)] = (value, handle)  # the value kept: its id stays unique
        return self._shared[id(value)][1]

    def map(
        self,
        fn: Callable[..., Any],
        tasks: Mapping[Hashable, tuple] | Iterable[tuple[Hashable, tuple]],
        progress: Callable[[Hashable, Any], object] | None = None,
    ) -> Iterator[tuple[Hashable, Any]]:
        """Run ``fn(*args)`` for every ``(key, args)`` of ``tasks``; yields ``(key, result)``.

        Results come as tasks finish (in order in-process); every key is yielded exactly once.
        ``tasks`` is consumed lazily, a few tasks ahead of the running ones, so a generator
        can read each task's data (a memmap chunk) only when it is sent. A task's arguments
        travel with it (and stay on the scheduler while it runs): keep each to tens of MB and
        let the number of tasks carry the volume. ``progress(key, result)`` is called before
        each yield. A task that fails for reasons of its environment (a worker without the
        package, a killed local process) raises :class:`SchedulerError`.
        """
        items = iter(tasks.items() if isinstance(tasks, Mapping) else tasks)
        with self:
            if self.client is None and self._pool is None:
                for key, args in items:
                    result = fn(*args)
                    if progress is not None:
                        progress(key, result)
                    yield key, result
                return
            yield from self._map_pool(fn, items, progress)

    def map_ordered(
        self,
        fn: Callable[..., Any],
        tasks: Mapping[Hashable, tuple] | Iterable[tuple[Hashable, tuple]],
    ) -> Iterator[tuple[Hashable, Any]]:
        """:meth:`map`, but the results in the order of ``tasks`` (buffered as they finish)."""
        items = iter(tasks.items() if isinstance(tasks, Mapping) else tasks)
        order: list[Hashable] = []

        def recorded() -> Iterator[tuple[Hashable, tuple]]:
            for key, args in items:
                order.append(key)
                yield key, args

        done: dict[Hashable, Any] = {}
        sent = 0
        for key, result in self.map(fn, recorded()):
            done[key] = result
            while sent < len(order) and order[sent] in done:
                yield order[sent], done.pop(order[sent])
                sent += 1

    def _map_pool(self, fn, items, progress):
        if self.client is not None:
            import dask

            backend = _DaskBackend(self, fn)
            # Task data travels with the task (no shared filesystem, and a retry re-runs from
            # it), so a task may be larger than Dask's 10 MB "large graph" warning.
            config = dask.config.set({"distributed.admin.large-graph-warning-threshold": "1GB"})
        else:
            backend = _LocalBackend(self._pool, self.workers, fn)
            config = contextlib.nullcontext()
        pending: dict[Any, Hashable] = {}

        def submit_next() -> None:
            item = next(items, None)
            if item is not None:
                key, args = item
                pending[backend.submit(key, *args)] = key

        with config:
            for _ in range(backend.limit):
                submit_next()
            try:
                while pending:
                    for future in backend.wait_any(pending):
                        key = pending.pop(future)
                        result = self._result(key, future)
                        submit_next()
                        if progress is not None:
                            progress(key, result)
                        yield key, result
            finally:
                for future in pending:
                    future.cancel()
                backend.finish()

    def _result(self, key: Hashable, future: Any) -> Any:
        try:
            if self.client is not None and future.status == "finished":
                # From the worker that holds it, not relayed through the scheduler (Dask's
                # default): a shard's bag crosses the network once, and the scheduler carries
                # none of them. ``distributed.client.direct-to-workers: false`` relays them, for
                # a caller that can reach only the scheduler.
                result = self.client.gather(future, direct=_direct(self.client))
            else:
                result = future.result()
        except _ENVIRONMENT_ERRORS as exc:
            raise SchedulerError(
                f"task {key!r} failed on {self.describe()}: {type(exc).__name__}: {exc}"
            ) from None
        except Exception as exc:
            if self.client is not None:
                _raise_cluster_error(key, exc)
            raise
        if self.client is not None:
            future.release()
        return result

    def retry_summary(self) -> str | None:
        """One line naming the lost workers and the re-run tasks, or None if none were."""
        if not self.retried:
            return None
        workers = sorted({r.worker for r in self.retried})
        tasks = ", ".join(str(r.task) for r in self.retried)
        return (
            f"{len(workers)} worker(s) lost ({', '.join(workers)}); rescheduled "
            f"{len(self.retried)} task(s) on the others: {tasks}; every result was kept once"
        )


def _direct(client: Any) -> bool:
    """Gather results straight from the workers, unless the client says not (its
    ``direct_to_workers``, by default ``distributed.client.direct-to-workers``, unset: None)."""
    return True if client.direct_to_workers is None else bool(client.direct_to_workers)


def dask_env() -> dict[str, str]:
    """:data:`DASK_CONFIG` as environment variables, e.g.
    ``DASK_DISTRIBUTED__ADMIN__TICK__INTERVAL=1s`` (for ``dask scheduler`` / ``dask worker``)."""
    return {
        "DASK_" + "__".join(part.upper().replace("-", "_") for part in key.split(".")): str(value)
        for key, value in DASK_CONFIG.items()
    }


def _context() -> multiprocessing.context.BaseContext:
    """fork (children start at once, with the caller's modules and compiled kernels), unless
    numba's parallel threads already run here: OpenMP is not fork-safe, so then forkserver,
    with the task modules imported once in the server (the caller's ``__main__`` needs the
    ``if __name__ == "__main__":`` guard, as for any forkserver or spawn pool)."""
    parallel = sys.modules.get("numba.np.ufunc.parallel")
    if parallel is None or not getattr(parallel, "_is_initialized", False):
        return multiprocessing.get_context("fork")
    ctx = multiprocessing.get_context("forkserver")
    ctx.set_forkserver_preload(list(PRELOAD))  # no effect once the server runs
    return ctx


def _raise_cluster_error(key: Hashable, exc: Exception) -> None:
    """Raise :class:`SchedulerError` for the cluster's own failures; return for others."""
    from distributed.client import FutureCancelledError
    from distributed.scheduler import KilledWorker

    if isinstance(exc, KilledWorker):
        raise SchedulerError(
            f"task {key!r} killed every worker it ran on ({exc}); giving up"
        ) from None
    if isinstance(exc, FutureCancelledError):
        raise SchedulerError(f"task {key!r} was cancelled on the cluster") from None


class _LocalBackend:
    """Submits to a local process pool."""

    def __init__(self, pool: ProcessPoolExecutor, workers: int, fn: Callable[..., Any]) -> None:
        self.pool, self.limit, self.fn = pool, 2 * workers, fn

    def submit(self, key: Hashable, *args) -> Future:
        return self.pool.submit(self.fn, *args)

    def wait_any(self, pending: Iterable[Future]) -> set[Future]:
        return wait(pending, return_when=FIRST_COMPLETED).done

    def finish(self) -> None:
        pass


class _DaskBackend:
    """Submits to a Dask cluster; watches for lost workers and for a cluster left empty."""

    def __init__(self, pool: TaskPool, fn: Callable[..., Any]) -> None:
        self.pool, self.client, self.fn = pool, pool.client, fn
        self.name = getattr(fn, "__name__", "task")
        threads = self.client.nthreads()
        self.limit = max(4, 2 * sum(threads.values()))
        self.workers = set(threads)
        self.since = self.client.run_on_scheduler(_scheduler_time)
        self.keys: dict[str, Hashable] = {}  # Dask key -> task key, to name lost tasks
        self.reported: set[tuple[str, str]] = set()

    def submit(self, key: Hashable, *args) -> Any:
        dask_key = f"propanom-{self.name}-{self.pool._run}-{next(self.pool._keys)}"
        self.keys[dask_key] = key
        return self.client.submit(self.fn, *args, key=dask_key, pure=False)

    def wait_any(self, pending: Mapping[Any, Hashable]) -> list[Any]:
        from distributed import wait as dask_wait

        empty_since = None
        while True:
            try:
                done = dask_wait(list(pending), timeout=5.0, return_when="FIRST_COMPLETED").done
            except TimeoutError:
                done = set()
            self._watch_workers()
            if done:
                return [f for f in pending if f in done]
            if self.workers:
                empty_since = None
            elif empty_since is None:
                empty_since = time.monotonic()
            elif time.monotonic() - empty_since > self.pool.worker_timeout_s:
                raise SchedulerError(
                    f"{self.pool.describe()}: no workers left for "
                    f"{self.pool.worker_timeout_s:.0f} s; run the same command to resume"
                )

    def _watch_workers(self) -> None:
        """Read the lost tasks whenever a worker left (the scheduler's event log is finite)."""
        now = set(self.client.nthreads())
        if self.workers - now:
            self._collect_retries()
        self.workers = now

    def _collect_retries(self) -> None:
        lost = self.client.run_on_scheduler(_lost_tasks, since=self.since, keys=list(self.keys))
        for dask_key, worker in lost:
            if (dask_key, worker) not in self.reported:
                self.reported.add((dask_key, worker))
                self.pool.retried.append(Retry(self.keys[dask_key], worker))

    def finish(self) -> None:
        self._collect_retries()


def version_mismatch(mine: Mapping[str, str | None], theirs: Mapping[str, str | None]) -> str:
    """The :data:`PINNED` packages whose versions differ, e.g. ``numba 0.61 here, 0.60 there``
    ('' when none do)."""
    return ", ".join(
        f"{name} {mine.get(name)} here, {theirs.get(name)} there"
        for name in PINNED
        if mine.get(name) != theirs.get(name)
    )


def _versions() -> dict[str, str | None]:
    """Installed versions of :data:`PINNED` (None: not installed)."""
    from importlib import metadata

    out: dict[str, str | None] = {}
    for name in PINNED:
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = None
    return out


def _scheduler_time(dask_scheduler=None) -> float:
    return time.time()


def _lost_tasks(since: float, keys: list[str], dask_scheduler=None) -> list[tuple[str, str]]:
    """On the scheduler: ``(task key, worker)`` for each of ``keys`` a removed worker held.

    Read there, not through ``Client.get_events``: other events of the "all" topic may hold
    objects that cannot be sent back.
    """
    wanted = set(keys)
    lost = []
    for when, event in dask_scheduler.get_events("all"):
        if when < since or not isinstance(event, dict):
            continue
        if event.get("action") != "remove-worker":
            continue
        held = set(event.get("processing-tasks", ())) | set(event.get("lost-computed-tasks", ()))
        lost += [(key, str(event.get("worker", "?"))) for key in sorted(held & wanted)]
    return lost


def say_where(tool: str, pool: TaskPool) -> None:
    """``TOOL: per-trial work on <where>`` on stderr, for runs on a cluster (inside ``with``)."""
    if pool.client is not None:
        print(f"{tool}: per-trial work on {pool.describe()}", file=sys.stderr)


def say_retries(tool: str, pool: TaskPool) -> None:
    """``TOOL: <retry summary>`` on stderr, if any task ran again."""
    if pool.retried:
        print(f"{tool}: {pool.retry_summary()}", file=sys.stderr)


def add_arguments(parser, workers: int | None = None) -> None:
    """The ``--scheduler`` (and, if ``workers`` is given, ``--workers``) options of a tool."""
    parser.add_argument(
        "--scheduler",
        metavar="ADDRESS",
        default=None,
        help="run the per-trial work on this Dask scheduler (e.g. tcp://10.0.0.5:8786); "
        "default: this machine",
    )
    if workers is not None:
        parser.add_argument(
            "--workers",
            type=int,
            default=workers,
            help=f"local processes when no --scheduler is given (default {workers})",
        )
