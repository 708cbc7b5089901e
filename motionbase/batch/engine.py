"""Where the groups of a batch run: a local process pool, or the workers of a Dask or Ray cluster.

Every engine takes a function and its arguments and hands back results as they complete; the
driver (:func:`motionbase.batch.run_batch`) does not know which engine it drives. Dask and Ray are
optional (``pip install -e ".[cluster]"``); the workers of a cluster need motionbase installed.
"""
from __future__ import annotations

import os
import threading
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from typing import Any, Callable, Iterator

from motionbase.errors import ConfigError

__all__ = ["available_cores", "check_engine", "ENGINES", "Engine", "LocalEngine", "DaskEngine", "RayEngine", "make_engine"]

#: The engines ``--engine`` names.
ENGINES = ("local", "dask", "ray")
#: Times a group is sent again after its worker process died (the pool broke).
POOL_RETRIES = 2
#: Seconds to wait for a Dask scheduler given by address.
DASK_CONNECT_TIMEOUT_S = 20
#: Seconds between two looks of a pool worker at whether the process that started it is still there.
PARENT_POLL_S = 1.0


def available_cores() -> int:
    """Cores this process may run on (its CPU affinity, which containers and ``taskset`` narrow)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):  # pragma: no cover - not Linux
        return max(1, os.cpu_count() or 1)


class Engine:
    """Run ``fn(*args)`` somewhere; :meth:`results` yields ``(key, result or exception)`` as each ends."""

    #: parallel workers (groups in flight at once)
    workers: int = 1

    def submit(self, key: Any, fn: Callable, *args) -> None:
        raise NotImplementedError

    def results(self) -> Iterator[tuple[Any, Any]]:
        raise NotImplementedError

    def close(self) -> None:
        pass

    def __enter__(self) -> "Engine":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _watch_parent(parent: int) -> None:
    """End this pool worker when the process that started it is gone (killed, not shut down)."""

    def watch() -> None:
        import time

        while os.getppid() == parent:
            time.sleep(PARENT_POLL_S)
        from motionbase.batch.worker import remove_work_folders

        remove_work_folders(os.getpid())  # os._exit runs no finally
        os._exit(1)

    threading.Thread(target=watch, daemon=True, name="motionbase-parent-watch").start()


class LocalEngine(Engine):
    """A pool of ``workers`` processes on this machine (started afresh, not forked).

    A worker that dies (killed for memory, a crash in compiled code) breaks a process pool for
    every task in it: the pool is started again and the unfinished groups are sent again, each at
    most :data:`POOL_RETRIES` times, so one group that kills its worker fails alone.
    """

    def __init__(self, workers: int | None = None):
        self.workers = int(workers or available_cores())
        if self.workers < 1:
            raise ConfigError(f"--workers must be at least 1, got {workers}")
        self._pool = self._new_pool()
        self._futures: dict = {}
        self._work: dict = {}
        self._tries: dict = {}

    def _new_pool(self) -> ProcessPoolExecutor:
        import multiprocessing as mp

        return ProcessPoolExecutor(self.workers, mp_context=mp.get_context("spawn"), initializer=_watch_parent,
                                   initargs=(os.getpid(),))

    def submit(self, key, fn, *args) -> None:
        self._work[key] = (fn, args)
        self._tries[key] = self._tries.get(key, 0) + 1
        self._futures[self._pool.submit(fn, *args)] = key

    def results(self):
        from concurrent.futures.process import BrokenProcessPool

        while self._futures:
            done, _ = wait(list(self._futures), return_when=FIRST_COMPLETED)
            broken = []
            for f in done:
                key = self._futures.pop(f)
                e = f.exception()
                if isinstance(e, BrokenProcessPool) and self._tries[key] <= POOL_RETRIES:
                    broken.append(key)
                else:
                    yield key, (e if e is not None else f.result())
            if broken:
                # every unfinished future of the broken pool fails; send them all again on a new one
                broken += [self._futures.pop(f) for f in list(self._futures)]
                self._pool.shutdown(wait=False, cancel_futures=True)
                self._pool = self._new_pool()
                for key in broken:
                    fn, args = self._work[key]
                    self.submit(key, fn, *args)

    def close(self) -> None:
        self._pool.shutdown(wait=True, cancel_futures=True)


class DaskEngine(Engine):
    """The workers of a Dask cluster at ``address`` (``tcp://host:port``), or, without one, a local
    cluster of ``workers`` single-threaded processes started for this batch."""

    def __init__(self, address: str | None = None, workers: int | None = None):
        try:
            from distributed import Client, LocalCluster
        except ImportError:
            raise ConfigError('--engine dask needs Dask: pip install -e ".[cluster]"') from None
        self._cluster = None
        if address:
            try:
                self._client = Client(address, timeout=f"{DASK_CONNECT_TIMEOUT_S}s")
            except (OSError, TimeoutError, ValueError) as e:
                raise ConfigError(f"no Dask scheduler answers at {address} ({e})") from None
        else:
            import dask.config

            # Dask's workers start with MALLOC_TRIM_THRESHOLD_=65536, which slows tracking down (glibc
            # hands every large temporary back to the kernel; docs/benchmarks/speed.md, "motionbase.batch over 40
            # Weizmann sequences"): not here
            environ = {k: v for k, v in dask.config.get("distributed.nanny.pre-spawn-environ", {}).items()
                       if k != "MALLOC_TRIM_THRESHOLD_"}
            with dask.config.set({"distributed.nanny.pre-spawn-environ": environ}):
                self._cluster = LocalCluster(n_workers=int(workers or available_cores()), threads_per_worker=1,
                                             processes=True, dashboard_address=None, host="127.0.0.1")
            try:
                self._client = Client(self._cluster)
            except BaseException:
                self._cluster.close()
                raise
        info = self._client.scheduler_info().get("workers", {})
        if not info:
            self.close()
            raise ConfigError(f"the Dask scheduler at {address} has no workers")
        self.workers = max(1, sum(w.get("nthreads", 1) for w in info.values()))
        self._futures: dict = {}

    def submit(self, key, fn, *args) -> None:
        self._futures[self._client.submit(fn, *args, pure=False)] = key  # pure=False: a key of its own

    def results(self):
        from distributed import as_completed

        for f in as_completed(list(self._futures)):
            key = self._futures.pop(f)
            try:
                yield key, f.result()
            except BaseException as e:  # noqa: BLE001 - failed, cancelled or lost: that group's inputs fail
                if isinstance(e, (KeyboardInterrupt, SystemExit)):
                    raise
                yield key, e

    def close(self) -> None:
        self._client.close()
        if self._cluster is not None:
            self._cluster.close()


class RayEngine(Engine):
    """The workers of a Ray cluster at ``address`` (``host:port``), or, without one, a local Ray
    started for this batch with ``workers`` CPUs."""

    def __init__(self, address: str | None = None, workers: int | None = None):
        try:
            import ray
        except ImportError:
            raise ConfigError('--engine ray needs Ray: pip install -e ".[cluster]"') from None
        self._ray = ray
        try:
            if address:
                ray.init(address=address, log_to_driver=False, include_dashboard=False)
            else:
                # "local": a Ray of its own, not one already running here nor RAY_ADDRESS's
                ray.init(address="local", num_cpus=int(workers or available_cores()), log_to_driver=False,
                         include_dashboard=False)
        except (ConnectionError, ValueError) as e:
            raise ConfigError(f"no Ray cluster answers at {address} ({e})") from None
        self.workers = max(1, int(ray.cluster_resources().get("CPU", 1)))
        self._remote: dict = {}
        self._refs: dict = {}

    def submit(self, key, fn, *args) -> None:
        if fn not in self._remote:
            self._remote[fn] = self._ray.remote(num_cpus=1)(fn)
        self._refs[self._remote[fn].remote(*args)] = key

    def results(self):
        ray = self._ray
        while self._refs:
            done, _ = ray.wait(list(self._refs), num_returns=1)
            for ref in done:
                key = self._refs.pop(ref)
                try:
                    yield key, ray.get(ref)
                except ray.exceptions.RayError as e:
                    yield key, e

    def close(self) -> None:
        self._ray.shutdown()


def check_engine(name: str, address: str | None = None) -> None:
    """Refuse an engine that cannot run before anything is started or written.

    Raises:
        ConfigError: an unknown engine, an address for the local one, or a missing optional extra.
    """
    if name not in ENGINES:
        raise ConfigError(f"--engine must be one of {', '.join(ENGINES)}, got {name!r}")
    if name == "local" and address:
        raise ConfigError("--address names a cluster: use it with --engine dask or ray")
    module = {"dask": "distributed", "ray": "ray"}.get(name)
    if module is not None:
        import importlib.util

        if importlib.util.find_spec(module) is None:
            raise ConfigError(f'--engine {name} needs {name.capitalize()}: pip install -e ".[cluster]"')


def make_engine(name: str, address: str | None = None, workers: int | None = None) -> Engine:
    """The engine ``name`` (one of :data:`ENGINES`).

    Raises:
        ConfigError: see :func:`check_engine`; a cluster that does not answer or has no workers.
    """
    check_engine(name, address)
    if name == "local":
        return LocalEngine(workers)
    if name == "dask":
        return DaskEngine(address, workers)
    return RayEngine(address, workers)
