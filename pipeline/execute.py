"""Executors: where a stage's independent units of work run — here, on every core, or on a cluster.

An executor runs ``task(shared, item)`` for every item and returns the results in the items'
order, whatever order they finished in, so the outputs never depend on the executor or on the
number of workers. ``shared`` (the study) is sent to each worker once: inherited by the forked
workers of :class:`PoolExecutor`, scattered to every worker by :class:`DaskExecutor`.

A worker that dies (killed, out of memory) fails only its own items: each is retried once, alone,
and an item that kills its worker again comes back as a :class:`Crashed` result for the stage to
report as a failed unit. An exception raised by ``task`` is a bug and is raised here.
docs/performance.md describes ``--jobs`` and ``--executor dask`` for users.
"""

from __future__ import annotations

import multiprocessing
import os
import resource
import sys
import time
from collections.abc import Callable, Sequence
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass

from threadpoolctl import threadpool_limits

from .tables import UserError

__all__ = ["Crashed", "DaskExecutor", "Executor", "PoolExecutor", "Progress", "SerialExecutor",
           "available_cores", "cpu_seconds", "make_executor", "one_blas_thread"]


@dataclass(frozen=True)
class Crashed:
    """An item whose worker died twice (the message says how)."""

    message: str


def one_blas_thread() -> None:
    """Limit BLAS to one thread in this process (and the workers it forks).

    A multi-threaded BLAS splits a dot product's sum by its thread count, so its last digits
    would depend on the machine's cores and on the executor (Dask workers run with one thread);
    the parallelism is the executor's, one unit per process."""
    threadpool_limits(limits=1, user_api="blas")


def cpu_seconds() -> float:
    """CPU seconds of this process and of its finished workers (a pool's, once joined)."""
    own = resource.getrusage(resource.RUSAGE_SELF)
    children = resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + children.ru_utime + children.ru_stime


def available_cores() -> int:
    """The cores this process may use (its CPU affinity, where the system says)."""
    if hasattr(os, "sched_getaffinity"):
        return len(os.sched_getaffinity(0))
    return os.cpu_count() or 1


class Progress:
    """``label: done/total trials, rate, ETA`` on one line of a terminal's stderr; silent when
    stderr is not a terminal, under ``--quiet`` and in CI (``CI`` set)."""

    def __init__(self, label: str, total: int, enabled: bool = True):
        self.label, self.total, self.done = label, int(total), 0
        self.enabled = (enabled and total > 0 and sys.stderr.isatty()
                        and not os.environ.get("CI"))
        self.started = time.perf_counter()
        self._shown = 0.0

    def advance(self, n: int) -> None:
        self.done += n
        if not self.enabled:
            return
        now = time.perf_counter()
        if now - self._shown < 0.2 and self.done < self.total:
            return
        self._shown = now
        elapsed = max(now - self.started, 1e-9)
        rate = self.done / elapsed
        eta = (self.total - self.done) / rate if rate > 0 else float("nan")
        sys.stderr.write(f"\r{self.label}: {self.done}/{self.total} trials, {rate:.1f}/s, "
                         f"ETA {eta:.0f} s   ")
        sys.stderr.flush()

    def close(self) -> None:
        if self.enabled and self._shown:
            sys.stderr.write("\n")
            sys.stderr.flush()


class Executor:
    """Runs ``task(shared, item)`` for each item; see the module docstring."""

    name = "serial"
    workers = 1

    def map(self, task: Callable, shared, items: Sequence, weights: Sequence[int] | None = None,
            progress: Progress | None = None) -> list:
        raise NotImplementedError

    def close(self) -> None:
        """Release the workers (the pool, the cluster connection)."""

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def _advance(progress: Progress | None, weights, i: int) -> None:
    if progress is not None:
        progress.advance(weights[i] if weights is not None else 1)


class SerialExecutor(Executor):
    """Every item in this process, in order (``--jobs 1``)."""

    def map(self, task, shared, items, weights=None, progress=None):
        out = []
        for i, item in enumerate(items):
            out.append(task(shared, item))
            _advance(progress, weights, i)
        return out


_SHARED: dict = {}     # what forked workers inherit: {"value": shared}


def _pool_call(task, item):
    return task(_SHARED["value"], item)


class PoolExecutor(Executor):
    """A pool of ``jobs`` forked processes on this machine (``--jobs N``).

    Forked, so workers start with nmes and its libraries imported and the study in memory;
    a new pool per :meth:`map` call, since the shared object is inherited at the fork.
    """

    name = "pool"

    def __init__(self, jobs: int):
        self.workers = max(1, int(jobs))

    def _pool(self, shared, workers: int) -> ProcessPoolExecutor:
        _SHARED["value"] = shared
        return ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("fork"))

    def map(self, task, shared, items, weights=None, progress=None):
        if len(items) <= 1 or self.workers <= 1:
            return SerialExecutor().map(task, shared, items, weights, progress)
        results: dict[int, object] = {}
        lost: list[int] = []
        with self._pool(shared, min(self.workers, len(items))) as pool:
            futures = {pool.submit(_pool_call, task, item): i for i, item in enumerate(items)}
            pending = set(futures)
            while pending:
                done, pending = wait(pending, return_when=FIRST_COMPLETED)
                for future in sorted(done, key=futures.get):
                    i = futures[future]
                    try:
                        results[i] = future.result()
                    except BrokenProcessPool:
                        lost.append(i)
                        continue
                    _advance(progress, weights, i)
        for i in sorted(lost):              # each alone in a fresh worker: only the culprit fails
            results[i] = self._retry(task, shared, items[i])
            _advance(progress, weights, i)
        _SHARED.clear()
        return [results[i] for i in range(len(items))]

    def _retry(self, task, shared, item):
        with self._pool(shared, 1) as pool:
            try:
                return pool.submit(_pool_call, task, item).result()
            except BrokenProcessPool as exc:
                return Crashed(f"its worker process died twice (killed, or out of memory: {exc})")


def _dask_call(task, shared, item):
    one_blas_thread()
    return task(shared, item)


class DaskExecutor(Executor):
    """Tasks on a Dask distributed cluster (``--executor dask --scheduler ADDRESS``).

    ``address`` is a scheduler's address (``tcp://host:8786``) or a
    :class:`distributed.Client`/``LocalCluster`` given directly (tests). Each task is retried
    once after an error; a task whose workers keep dying comes back :class:`Crashed`.
    """

    name = "dask"

    def __init__(self, address):
        try:
            from distributed import Client
        except ImportError as exc:
            raise UserError("--executor dask needs the 'distributed' package: "
                            "pip install 'nmes[dask]'") from exc
        if isinstance(address, Client):
            self.client, self._own = address, False
        else:
            try:
                self.client, self._own = Client(address, timeout="20s"), True
            except (OSError, TimeoutError, ValueError) as exc:
                    raise UserError(f"cannot reach the Dask scheduler at {address}: {exc}") from exc
        self.workers = max(1, len(self.client.scheduler_info().get("workers", {})))

    def map(self, task, shared, items, weights=None, progress=None):
        from distributed import as_completed
        from distributed.scheduler import KilledWorker
        if not items:
            return []
        shared_future = self.client.scatter(shared, broadcast=True, hash=False)
        futures = [self.client.submit(_dask_call, task, shared_future, item, pure=False,
                                      retries=1) for item in items]
        index = {f.key: i for i, f in enumerate(futures)}
        results: dict[int, object] = {}
        for future in as_completed(futures):
            i = index[future.key]
            try:
                results[i] = future.result()
            except KilledWorker as exc:
                results[i] = Crashed(f"its Dask worker died repeatedly ({exc})")
            _advance(progress, weights, i)
        self.client.cancel([shared_future])
        return [results[i] for i in range(len(items))]

    def close(self) -> None:
        if self._own:
            self.client.close()


def make_executor(jobs: int | None = None, executor: str = "pool",
                  scheduler=None) -> Executor:
    """The executor of ``--jobs``/``--executor``/``--scheduler``: serial for one job, a
    process pool of ``jobs`` (default: every core) otherwise, or a Dask cluster."""
    if executor == "dask":
        if scheduler is None:
            raise UserError("--executor dask needs --scheduler ADDRESS (tcp://host:8786)")
        return DaskExecutor(scheduler)
    jobs = available_cores() if jobs is None else int(jobs)
    return SerialExecutor() if jobs <= 1 else PoolExecutor(jobs)
