"""Where trials run: in this process, in local worker processes, or on a Dask cluster.

Every executor has one method, :meth:`Executor.map_unordered`: it applies a
pure, picklable module-level function to ``(task_id, payload)`` pairs and
yields ``(task_id, result)`` as results arrive, in any order. Tasks are
pulled from the iterable lazily and at most ``max_in_flight`` are pending at
a time, so a sweep of thousands of trials never holds them all.  Results do
not depend on the executor: each task carries everything it needs (the
resolved scenario text and its trial seed), so a Dask worker on another
machine computes the same numbers as a local process.

A task that raises stops the iteration with :class:`TaskError` (the
results already yielded stay valid); pending work is cancelled.

``dask.distributed`` is imported only inside :class:`DaskExecutor`.
"""

from __future__ import annotations

import multiprocessing
import os
import sys
from collections.abc import Callable, Hashable, Iterable, Iterator
from typing import Any, Protocol

Task = tuple[Hashable, Any]


class ExecutorError(ValueError):
    """The executor cannot be created or reached (message is one line)."""


class TaskError(RuntimeError):
    """A task raised; ``task_id`` names it and ``__cause__`` (if local) is the original error."""

    def __init__(self, task_id: Hashable, message: str) -> None:
        super().__init__(f"task {task_id}: {message}")
        self.task_id = task_id


class Executor(Protocol):
    """Runs ``fn(payload)`` for every ``(task_id, payload)``; yields ``(task_id, result)``."""

    workers: int
    description: str

    def map_unordered(
        self, fn: Callable[[Any], Any], tasks: Iterable[Task]
    ) -> Iterator[tuple[Hashable, Any]]:
        """Yield ``(task_id, fn(payload))`` in completion order."""
        ...

    def close(self) -> None:
        """Release processes and connections."""
        ...


def available_cpus() -> int:
    """CPUs this process may use (affinity-aware)."""
    if hasattr(os, "sched_getaffinity"):
        return len(os.sched_getaffinity(0))
    return os.cpu_count() or 1


def _ready() -> None:
    """The task :meth:`ProcessExecutor.start` gives spawned workers: import the trial code."""
    import dpafsa.experiments.runner  # noqa: F401 - the scenario, simulation and metrics


def _one_line(exc: BaseException) -> str:
    text = " ".join(str(exc).split())
    return f"{type(exc).__name__}: {text}" if text else type(exc).__name__


class SerialExecutor:
    """Runs the tasks one after another in this process (``--workers 1``)."""

    workers = 1
    description = "1 worker (this process)"

    def map_unordered(self, fn, tasks):
        for task_id, payload in tasks:
            try:
                result = fn(payload)
            except Exception as exc:
                raise TaskError(task_id, _one_line(exc)) from exc
            yield task_id, result

    def close(self) -> None:
        pass

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()


#: Modules the forkserver of the local worker processes imports before it forks a worker.
FORKSERVER_PRELOAD = ["dpafsa.experiments.worker_preload"]


def default_start_method() -> str:
    """``"forkserver"`` where the platform has it (Linux, macOS), else ``"spawn"``."""
    return "forkserver" if "forkserver" in multiprocessing.get_all_start_methods() else "spawn"


def _worker_init(environ: dict[str, str]) -> None:
    """First thing in every local worker: the creating process's environment, fresh RNG state.

    A worker forked by the forkserver inherits the forkserver's environment
    and the global random state its warm-up left; a spawned one starts from
    the creating process's environment and fresh state.  This makes both
    alike: the environment the :class:`ProcessExecutor` was created in, and
    NumPy's legacy global generator reseeded from the OS (trials never use it:
    each builds its own generators from its seed; Python's ``random`` is
    reseeded after a fork by Python itself).
    """
    if os.environ != environ:
        os.environ.clear()
        os.environ.update(environ)
    np = sys.modules.get("numpy")
    if np is not None:
        np.random.seed()


class ProcessExecutor:
    """Local worker processes (:class:`concurrent.futures.ProcessPoolExecutor`).

    Parameters
    ----------
    workers : number of processes, >= 1.
    start_method : ``"forkserver"`` (default where the platform has it) or
        ``"spawn"``; never ``"fork"``, which is unsafe with numba's and BLAS's
        threads.  The forkserver is started once per process and imports
        :data:`FORKSERVER_PRELOAD` before it forks a worker: the modules and
        the numba kernels of a trial are loaded once, and every worker
        (forked from it, single-threaded) starts with them.  Spawned workers
        each import and load them on their first task.
    max_in_flight : pending tasks at a time (default ``2 * workers``).

    Every worker starts in the environment this process had when the pool
    was created (:func:`_worker_init`), whichever the start method.  Call
    :meth:`start` as early as possible: the forkserver (or the spawned
    workers) then load dpafsa while this process does its own setup.
    """

    def __init__(
        self,
        workers: int,
        *,
        start_method: str | None = None,
        max_in_flight: int | None = None,
    ) -> None:
        if not isinstance(workers, int) or isinstance(workers, bool) or workers < 1:
            raise ExecutorError(f"--workers must be an integer >= 1, got {workers!r}")
        if start_method is None:
            start_method = default_start_method()
        if start_method not in ("spawn", "forkserver"):
            raise ExecutorError(
                f"start_method must be 'spawn' or 'forkserver', got {start_method!r}"
            )
        self.workers = workers
        self.start_method = start_method
        self.max_in_flight = max_in_flight or 2 * workers
        self.description = f"{workers} local worker process{'es' if workers > 1 else ''}"
        self._ctx = multiprocessing.get_context(start_method)
        self._pool = None
        self._started = False

    def start(self) -> None:
        """Start loading the workers now, without waiting for them.

        With ``forkserver`` this starts the forkserver (if this process has
        none yet), which imports dpafsa and loads the kernels in the
        background; the workers are forked from it when the first tasks are
        submitted.  With ``spawn`` it starts the worker processes, which import
        dpafsa as they come up.  Calling it is optional (the first task starts
        whatever is not started) and repeated calls do nothing.
        """
        if self._started:
            return
        self._started = True
        if self.start_method == "forkserver":
            from multiprocessing import forkserver

            # read when the server starts; a server already running keeps its own list
            self._ctx.set_forkserver_preload(FORKSERVER_PRELOAD)
            forkserver.ensure_running()
            return
        pool = self._get_pool()
        for _ in range(self.workers):  # spawns the processes now (they come up in parallel)
            pool.submit(_ready)

    def _get_pool(self):
        if self._pool is None:
            from concurrent.futures import ProcessPoolExecutor

            if self.start_method == "forkserver":
                self.start()  # the server (with its preload) must run before the first fork
            self._pool = ProcessPoolExecutor(
                max_workers=self.workers,
                mp_context=self._ctx,
                initializer=_worker_init,
                initargs=(dict(os.environ),),
            )
        return self._pool

    def map_unordered(self, fn, tasks):
        from concurrent.futures import FIRST_COMPLETED, wait
        from concurrent.futures.process import BrokenProcessPool

        pool = self._get_pool()
        it = iter(tasks)
        pending: dict = {}
        try:
            exhausted = False
            while True:
                while not exhausted and len(pending) < self.max_in_flight:
                    try:
                        task_id, payload = next(it)
                    except StopIteration:
                        exhausted = True
                        break
                    pending[pool.submit(fn, payload)] = task_id
                if not pending:
                    return
                done, _ = wait(pending, return_when=FIRST_COMPLETED)
                for fut in done:
                    task_id = pending.pop(fut)
                    try:
                        result = fut.result()
                    except BrokenProcessPool as exc:
                        raise TaskError(task_id, "a worker process died unexpectedly") from exc
                    except Exception as exc:
                        raise TaskError(task_id, _one_line(exc)) from exc
                    yield task_id, result
        finally:
            for fut in pending:
                fut.cancel()

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
            self._pool = None
        self._started = False

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class DaskExecutor:
    """Tasks on a Dask distributed cluster (``dask scheduler`` + ``dask worker``).

    Parameters
    ----------
    address : scheduler address, e.g. ``"tcp://10.0.0.5:8786"``.
    connect_timeout_s : give up connecting after this long (one-line
        :class:`ExecutorError`).
    max_in_flight : pending tasks at a time (default: 2 x the cluster's
        worker threads, at least 4).

    Tasks are submitted with ``pure=False`` (every trial is computed, never
    deduplicated by Dask) and collected with ``as_completed``. The workers
    must have the same dpafsa version installed; they need no files.
    """

    def __init__(
        self, address: str, *, connect_timeout_s: float = 10.0, max_in_flight: int | None = None
    ) -> None:
        if not isinstance(address, str) or "://" not in address:
            raise ExecutorError(
                f"--scheduler must be an address like tcp://HOST:PORT, got {address!r}"
            )
        try:
            from distributed import Client
        except ImportError as exc:  # pragma: no cover - distributed is a dependency
            raise ExecutorError(f"--scheduler needs the 'distributed' package ({exc})") from None
        try:
            self._client = Client(address, timeout=f"{connect_timeout_s}s", set_as_default=False)
        except (OSError, TimeoutError) as exc:
            raise ExecutorError(
                f"--scheduler: cannot reach the Dask scheduler at {address} within "
                f"{connect_timeout_s:g} s ({_one_line(exc)})"
            ) from None
        self.address = address
        self._max_in_flight = max_in_flight

    @property
    def workers(self) -> int:
        """Worker threads connected now (at least 1)."""
        return max(1, sum(self._client.nthreads().values()))

    @property
    def description(self) -> str:
        nthreads = self._client.nthreads()
        return (
            f"Dask cluster at {self.address} ({len(nthreads)} workers, "
            f"{sum(nthreads.values())} threads)"
        )

    def wait_for_workers(self, n: int, timeout_s: float = 30.0) -> None:
        """Block until ``n`` workers are connected."""
        self._client.wait_for_workers(n, timeout=timeout_s)

    def map_unordered(self, fn, tasks):
        from distributed import as_completed

        client = self._client
        max_in_flight = self._max_in_flight or max(4, 2 * self.workers)
        it = iter(tasks)
        ids: dict = {}
        pool = as_completed(loop=client.loop)
        try:
            exhausted = False

            def refill() -> None:
                nonlocal exhausted
                while not exhausted and len(ids) < max_in_flight:
                    try:
                        task_id, payload = next(it)
                    except StopIteration:
                        exhausted = True
                        return
                    fut = client.submit(fn, payload, pure=False)
                    ids[fut.key] = (task_id, fut)
                    pool.add(fut)

            refill()
            while ids:
                fut = next(pool)
                task_id, _ = ids.pop(fut.key)
                if fut.status != "finished":
                    exc = fut.exception()
                    fut.release()
                    raise TaskError(
                        task_id, _one_line(exc) if exc is not None else f"status {fut.status}"
                    )
                result = fut.result()
                fut.release()
                yield task_id, result
                refill()
        finally:
            for _, fut in ids.values():
                fut.cancel()
            pool.clear()

    def close(self) -> None:
        if self._client is not None:
            self._client.close()
            self._client = None

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def make_executor(
    workers: int | None = None, scheduler: str | None = None, *, start: bool = False
) -> Executor:
    """The executor for the CLI options ``--workers`` / ``--scheduler``.

    ``workers=None`` means all available CPUs; ``workers=1`` runs in this
    process; ``scheduler`` connects to a Dask cluster. Giving both is an error.
    ``start``: start local worker processes loading now
    (:meth:`ProcessExecutor.start`), for a caller with setup of its own to do
    before the first task.
    """
    if workers is not None and scheduler is not None:
        raise ExecutorError("--workers and --scheduler exclude each other; give one of them")
    if scheduler is not None:
        return DaskExecutor(scheduler)
    if workers is None:
        workers = available_cpus()
    if not isinstance(workers, int) or isinstance(workers, bool) or workers < 1:
        raise ExecutorError(f"--workers must be an integer >= 1, got {workers!r}")
    if workers == 1:
        return SerialExecutor()
    executor = ProcessExecutor(workers)
    if start:
        executor.start()
    return executor
