"""The one seam through which scanbot's parallel steps run: ``Executor.map(fn, jobs)``.

Per-scan rendering, per-scan cloud preparation, pairwise registration and visual checks, fusion
tiles and the sites of a batch all go through it; the stages do not know which backend runs them. Backends:

- ``local`` (the default): in this process for one worker, else a spawned process pool of N workers
  (spawned, because numba's OpenMP threads and Open3D make ``fork`` unsafe);
- ``dask``: a ``dask.distributed`` cluster, at ``tcp://HOST:PORT`` or a ``LocalCluster`` started on this
  machine (``local``). Tasks whose worker dies are rescheduled on another (the scheduler's
  ``allowed-failures``, 3 by default); a task that raises is not retried, its error reaches the caller.

Jobs are small tuples (paths, configs, 4x4 matrices): the data they work on moves as files in the run
folder, which on a cluster must be a path every worker sees (docs/cluster.md). ``fn`` must be a
module-level function, and it must write its files atomically (``formats.atomic_path``) so that a
retried task never leaves half a file.
"""

from __future__ import annotations

import logging
import multiprocessing as mp
import os
from contextlib import contextmanager
from concurrent.futures import ProcessPoolExecutor
from typing import Any, Callable, Iterable, Iterator, Protocol

from scanbot.errors import ConfigError, ScanbotError

log = logging.getLogger(__name__)

CONNECT_TIMEOUT_S = 10


class Executor(Protocol):
    name: str
    workers: int

    def map(self, fn: Callable, jobs: Iterable) -> Iterator[Any]:
        """Results of ``fn(job)`` in the order of ``jobs``, yielded as they become available in that order."""

    def map_isolated(self, fn: Callable, jobs: Iterable) -> Iterator[tuple[int, Any]]:
        """``(index, result)`` of each job as it finishes, where a job that failed has its exception as
        its result: one job's failure, of any kind, worker death included (WorkerDied), is that job's
        alone. Every job runs in a worker process, so that a job that kills its process (out of
        memory) cannot end the caller."""

    def close(self) -> None: ...


class WorkerDied(ScanbotError):
    """The worker process of a job died (killed, out of memory) before the job finished."""


@contextmanager
def _worker_threads(workers: int):
    """Worker processes started inside this block get ``cores // workers`` OpenMP threads each (Open3D
    and numba use OpenMP): otherwise every process starts a thread per core and they fight for the
    cores (recon of 30 panoramas, 2 workers on 2 cores: 81 s as it was, 74-76 s with one thread per
    process, on a VM whose speed drifts by 10-30 %). A value the user set is kept."""
    if "OMP_NUM_THREADS" in os.environ:
        yield
        return
    os.environ["OMP_NUM_THREADS"] = str(max(1, (os.cpu_count() or 1) // workers))
    try:
        yield
    finally:
        del os.environ["OMP_NUM_THREADS"]


class LocalExecutor:
    """In this process (``workers == 1``) or a spawned process pool."""

    name = "local"

    def __init__(self, workers: int = 1):
        if not (isinstance(workers, int) and workers >= 1):
            raise ConfigError(f"workers must be a whole number >= 1, got {workers!r}")
        self.workers = workers
        self._pool = None

    def map(self, fn, jobs):
        jobs = list(jobs)
        if self.workers == 1 or len(jobs) <= 1:
            yield from map(fn, jobs)
            return
        if self._pool is None:
            self._pool = ProcessPoolExecutor(self.workers, mp_context=mp.get_context("spawn"))
        with _worker_threads(self.workers):  # the pool starts its processes on the first submissions
            futures = [self._pool.submit(fn, job) for job in jobs]
        for fut in futures:
            yield fut.result()

    def map_isolated(self, fn, jobs):
        """Each job in a process of its own (a one-process pool per job, at most ``workers`` at once),
        so that no job inherits another's memory and a worker that dies fails its own job only. A job
        whose worker died is tried once more alone, and fails as WorkerDied only if it dies again.
        (Not one pool with ``max_tasks_per_child=1``: on Python 3.11-3.12 such a pool can stop
        replacing its workers and hang, cpython gh-115634.)"""
        from concurrent.futures import FIRST_COMPLETED, wait
        from concurrent.futures.process import BrokenProcessPool

        jobs = list(jobs)

        def run(indices: list[int], workers: int, broken: list[int]):
            waiting, running = list(indices), {}
            try:
                while waiting or running:
                    while waiting and len(running) < workers:
                        i = waiting.pop(0)
                        with _worker_threads(workers):  # the pool starts its process on submission
                            pool = ProcessPoolExecutor(1, mp_context=mp.get_context("spawn"))
                            running[pool.submit(fn, jobs[i])] = (i, pool)
                    done, _ = wait(running, return_when=FIRST_COMPLETED)
                    for fut in done:
                        i, pool = running.pop(fut)
                        pool.shutdown(wait=True)
                        try:
                            yield i, fut.result()
                        except BrokenProcessPool:
                            broken.append(i)
                        except Exception as exc:  # the job's own error, passed on as its result
                            yield i, exc
            finally:
                for fut, (_, pool) in running.items():
                    pool.shutdown(wait=True, cancel_futures=True)

        broken: list[int] = []
        yield from run(list(range(len(jobs))), min(self.workers, max(len(jobs), 1)), broken)
        for i in sorted(broken):
            log.warning("a worker died while job %d ran: trying it again alone", i)
            again: list[int] = []
            yield from run([i], 1, again)
            if again:
                yield i, WorkerDied("its worker process died twice (killed, or out of memory)")

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown()
            self._pool = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


class DaskExecutor:
    """A dask.distributed client; ``scheduler`` is ``tcp://HOST:PORT`` or ``local`` (a LocalCluster of
    ``workers`` single-threaded worker processes on this machine)."""

    name = "dask"

    def __init__(self, scheduler: str, workers: int | None = None):
        try:
            from distributed import Client, LocalCluster
        except ImportError as exc:  # pragma: no cover - distributed is a dependency
            raise ScanbotError(f"the dask backend needs dask.distributed: {exc}") from None
        self.cluster = None
        if scheduler == "local":
            n = workers or os.cpu_count() or 2
            with _worker_threads(n):
                self.cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True,
                                            dashboard_address=None, silence_logs=logging.ERROR)
            address = self.cluster.scheduler_address
        else:
            if "://" not in scheduler:
                raise ScanbotError(f"--scheduler {scheduler!r}: give tcp://HOST:PORT or 'local'")
            from distributed.comm import parse_address, registry
            try:  # before a Client exists: a half-made one hangs for 20 s when it is collected
                registry.get_backend(parse_address(scheduler)[0])
            except ValueError as exc:
                raise ScanbotError(f"--scheduler {scheduler!r}: {exc}") from None
            address = scheduler
        try:
            self.client = Client(address, timeout=CONNECT_TIMEOUT_S, set_as_default=False)
        except (OSError, TimeoutError) as exc:
            if self.cluster is not None:
                self.cluster.close()
            raise ScanbotError(f"cannot reach the Dask scheduler at {address} within {CONNECT_TIMEOUT_S} s "
                               f"({type(exc).__name__}); is it running, and is the address right?") from None
        self.address = address
        info = self.client.scheduler_info()
        self.workers = max(1, len(info.get("workers", {})))
        if self.cluster is None and not info.get("workers"):
            log.warning("the Dask scheduler at %s has no workers yet; tasks wait until one joins", address)

    def map(self, fn, jobs):
        jobs = list(jobs)
        if not jobs:
            return
        futures = self.client.map(fn, jobs, pure=False)
        try:
            for fut in futures:
                yield fut.result()
        finally:
            for fut in futures:
                fut.release()

    def map_isolated(self, fn, jobs):
        """Each job on the cluster; a job whose worker dies is rescheduled by the scheduler (its
        ``allowed-failures``) and reported as WorkerDied when it has killed too many workers."""
        from distributed import as_completed

        jobs = list(jobs)
        if not jobs:
            return
        futures = self.client.map(fn, jobs, pure=False)
        index = {f.key: i for i, f in enumerate(futures)}
        try:
            for fut in as_completed(futures, loop=self.client.loop):  # this client, not a default one
                i = index[fut.key]
                try:
                    yield i, fut.result()
                except Exception as exc:
                    if type(exc).__name__ == "KilledWorker":
                        exc = WorkerDied("its worker process died every time it ran (killed, or out of memory); "
                                         "the scheduler gave up on it")
                    yield i, exc
        finally:
            for fut in futures:
                fut.release()

    def close(self) -> None:
        self.client.close()
        if self.cluster is not None:
            self.cluster.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def make_executor(scheduler: str | None = None, workers: int | None = None) -> LocalExecutor | DaskExecutor:
    """``scheduler`` None: the local backend with ``workers`` processes (1: this process). Otherwise dask."""
    if workers is not None and not (isinstance(workers, int) and workers >= 1):
        raise ConfigError(f"workers must be a whole number >= 1, got {workers!r}")
    if scheduler:
        return DaskExecutor(scheduler, workers)
    return LocalExecutor(workers or 1)
