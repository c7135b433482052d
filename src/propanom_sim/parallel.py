"""Where per-trial work runs: this process, a local process pool, or a Dask cluster.

The batch tools (``propanom-generate``, ``propanom-fit-detector``, ``propanom-relabel``,
``propanom-experiment``) split their work into tasks that are pure functions of their
arguments, and combine the results on the caller in a fixed order. That makes the output the
same bytes whoever ran the tasks: one process, ``workers`` local processes, or the workers of
a Dask distributed cluster given by ``scheduler`` (``tcp://host:8786``). Workers need only the
installed package: tasks carry their data and return their results, nothing is shared
through a filesystem.

On a cluster a worker can die mid-task. Dask then runs the task again on another worker (up
to ``distributed.scheduler.allowed-failures`` times); the caller receives each result once
and :attr:`TaskPool.retried` names the tasks that were re-run, and on which lost worker.
"""

from __future__ import annotations

import uuid
from collections.abc import Callable, Hashable, Iterable, Iterator, Mapping
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from dataclasses import dataclass, field
from typing import Any


class SchedulerError(RuntimeError):
    """The Dask scheduler could not be reached, or a task kept killing its workers."""


@dataclass(frozen=True)
class Retry:
    """A task that ran again because the worker running it (or holding its result) was lost."""

    task: Hashable
    worker: str


@dataclass
class TaskPool:
    """Runs tasks in-process (``workers <= 1``), on local processes, or on a Dask cluster.

    Use as a context manager; nested ``with`` blocks share one connection (or process
    pool), released when the outermost ends. ``client`` lets a caller pass a connected
    ``distributed.Client`` instead of an address (tests, notebooks); it is not closed.
    """

    workers: int = 1
    scheduler: str | None = None
    client: Any = None
    retried: list[Retry] = field(default_factory=list)

    def __post_init__(self) -> None:
        self._pool: ProcessPoolExecutor | None = None
        self._own_client = False
        self._run = uuid.uuid4().hex[:8]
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
        if self.client is None and self.scheduler is not None:
            from distributed import Client

            try:
                # Waits distributed.comm.timeouts.connect (30 s; environment variable
                # DASK_DISTRIBUTED__COMM__TIMEOUTS__CONNECT) for the scheduler.
                self.client = Client(self.scheduler)
            except (OSError, TimeoutError) as exc:
                self._depth -= 1
                raise SchedulerError(
                    f"cannot reach the Dask scheduler at {self.scheduler}: {exc}"
                ) from None
            self._own_client = True
        elif self.client is None and self.workers > 1:
            self._pool = ProcessPoolExecutor(max_workers=self.workers)
        return self

    def __exit__(self, *exc_info) -> None:
        self._depth -= 1
        if self._depth > 0:
            return
        if self._pool is not None:
            self._pool.shutdown(cancel_futures=True)
            self._pool = None
        self._shared.clear()
        if self._own_client:
            self.client.close()
            self.client = None
            self._own_client = False

    def share(self, value: Any) -> Any:
        """A handle to pass ``value`` (a detector) to many tasks.

        On a cluster it is sent to every worker (so a lost worker loses no copy), once per
        value and pool; elsewhere it is the value itself.
        """
        if self.client is None:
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
        travel with it: keep each to tens of MB and let the number of tasks carry the volume.
        ``progress(key, result)`` is called before each yield.
        """
        items = iter(tasks.items() if isinstance(tasks, Mapping) else tasks)
        if self.client is None and self._pool is None:
            for key, args in items:
                result = fn(*args)
                if progress is not None:
                    progress(key, result)
                yield key, result
            return
        if self.client is not None:
            submit, wait_any, limit = self._dask_backend(fn)
        else:
            pool = self._pool

            def submit(key, fn, *args):
                return pool.submit(fn, *args)

            wait_any, limit = _wait_any, 2 * self.workers
        started = self._now() if self.client is not None else 0.0
        pending: dict[Any, Hashable] = {}
        dask_keys: dict[str, Hashable] = {}  # to name the tasks a lost worker held

        def submit_next() -> None:
            item = next(items, None)
            if item is not None:
                key, args = item
                future = submit(key, fn, *args)
                pending[future] = key
                if self.client is not None:
                    dask_keys[future.key] = key

        for _ in range(limit):
            submit_next()
        try:
            while pending:
                for future in wait_any(pending):
                    key = pending.pop(future)
                    result = self._result(key, future)
                    submit_next()
                    if progress is not None:
                        progress(key, result)
                    yield key, result
        finally:
            for future in pending:
                future.cancel()
        if self.client is not None:
            self.retried.extend(self._retries(dask_keys, started))

    def _dask_backend(self, fn):
        import dask
        from distributed import wait as dask_wait

        name = getattr(fn, "__name__", "task")
        counter = iter(range(1 << 62))

        def submit(key, fn, *args):
            # Task data travels with the task (no shared filesystem, and a retry re-runs from
            # it), so a task may be larger than Dask's 10 MB "large graph" warning.
            with dask.config.set({"distributed.admin.large-graph-warning-threshold": "1GB"}):
                return self.client.submit(
                    fn, *args, key=f"propanom-{name}-{self._run}-{next(counter)}", pure=False
                )

        def wait_any(pending):
            done = dask_wait(list(pending), return_when="FIRST_COMPLETED").done
            return [f for f in pending if f in done]

        threads = sum(self.client.nthreads().values()) or 1
        return submit, wait_any, max(4, 2 * threads)

    def _result(self, key: Hashable, future: Any) -> Any:
        if self.client is None:
            return future.result()
        from distributed.client import FutureCancelledError
        from distributed.scheduler import KilledWorker

        try:
            result = future.result()
        except KilledWorker as exc:
            raise SchedulerError(
                f"task {key!r} killed every worker it ran on ({exc}); giving up"
            ) from None
        except FutureCancelledError:
            raise SchedulerError(f"task {key!r} was cancelled on the cluster") from None
        future.release()
        return result

    def _now(self) -> float:
        return self.client.run_on_scheduler(_scheduler_time)

    def _retries(self, ours: Mapping[str, Hashable], since: float) -> list[Retry]:
        """Tasks that were running on (or whose result was held by) a worker that left."""
        lost = self.client.run_on_scheduler(_lost_tasks, since=since, keys=list(ours))
        return [Retry(ours[key], worker) for key, worker in lost]

    def retry_summary(self, name: Callable[[Hashable], str] = str) -> str | None:
        """One line naming the lost workers and the re-run tasks (``name(key)``), or None."""
        if not self.retried:
            return None
        workers = sorted({r.worker for r in self.retried})
        tasks = ", ".join(name(r.task) for r in self.retried)
        return (
            f"{len(workers)} worker(s) lost ({', '.join(workers)}); rescheduled "
            f"{len(self.retried)} task(s) on the others: {tasks}; every result was kept once"
        )


def _wait_any(pending: Iterable[Future]) -> set[Future]:
    return wait(pending, return_when=FIRST_COMPLETED).done


def _scheduler_time(dask_scheduler=None) -> float:
    from time import time

    return time()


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
