"""Executors: where independent pieces of work run.

Two executors share one small contract, ``map(fn, items) -> list`` in input
order (plus ``map_outcomes`` that returns an exception object in place of a
result instead of raising, for failure isolation):

* :class:`SerialExecutor` runs every call in this process, in order (the
  default of :func:`colmap_linf.pipeline.clean.clean`);
* :class:`DaskExecutor` submits every call as a Dask task, to a
  ``distributed.LocalCluster`` it starts (``workers`` processes, default one
  per core) or to an existing scheduler (``scheduler="tcp://host:8786"``), or
  to a ``distributed.Client`` it is given.

The functions and items must be picklable (plain numpy data and dataclasses);
the results come back by value. Dask is imported only when a
:class:`DaskExecutor` is made, so the serial path does not need it.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterable
from dataclasses import dataclass

from .errors import InputError
from .log import logger


class SerialExecutor:
    """Every call in this process, in order."""

    name = "serial"

    def map(self, fn: Callable, items: Iterable, **kwargs) -> list:
        return [fn(item, **kwargs) for item in items]

    def map_outcomes(self, fn: Callable, items: Iterable, **kwargs) -> list:
        out = []
        for item in items:
            try:
                out.append(fn(item, **kwargs))
            except Exception as exc:  # isolated: reported by the caller
                out.append(exc)
        return out

    def close(self) -> None:
        pass

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


@dataclass
class DaskOptions:
    """How to reach (or start) a Dask cluster."""

    scheduler: str | None = None  # address of a running scheduler ("tcp://host:8786"); None = start a local one
    workers: int | None = None  # local cluster: number of worker processes; None = one per core
    threads_per_worker: int = 1  # local cluster: threads per worker (the LP solvers are single-threaded)
    processes: bool = True  # local cluster: worker processes (True) or threads of this process (False)


class DaskExecutor:
    """Every call as a Dask task on a local or remote cluster.

    ``client``: an existing ``distributed.Client`` (not closed here); otherwise
    one is made from ``options`` and closed by :meth:`close` (use as a context
    manager).
    """

    name = "dask"

    def __init__(self, options: DaskOptions | None = None, client=None):
        self.options = options or DaskOptions()
        self._own = client is None
        self._cluster = None
        if client is not None:
            self.client = client
            return
        try:
            from distributed import Client, LocalCluster
        except ImportError:
            raise InputError("Dask is not installed: pip install 'colmap-linf[dask]'") from None
        o = self.options
        if o.scheduler:
            try:
                self.client = Client(o.scheduler, timeout="20s")
            except (OSError, TimeoutError) as exc:
                raise InputError(f"cannot reach the Dask scheduler at {o.scheduler}: {exc}") from None
        else:
            n = int(o.workers) if o.workers else (os.cpu_count() or 1)
            if n < 1:
                raise InputError("workers must be at least 1")
            self._cluster = LocalCluster(n_workers=n, threads_per_worker=o.threads_per_worker,
                                         processes=o.processes, dashboard_address=":0")
            self.client = Client(self._cluster)
        logger.debug("dask: %s", self.describe())

    def describe(self) -> str:
        info = self.client.scheduler_info()
        workers = info.get("workers", {})
        threads = sum(int(w.get("nthreads", 1)) for w in workers.values())
        return f"{info.get('address', '?')}, {len(workers)} workers, {threads} threads"

    def _submit(self, fn: Callable, items: list, kwargs: dict) -> list:
        import functools

        call = functools.partial(fn, **kwargs) if kwargs else fn
        # big numpy inputs go to the workers once, as data, not inside the task graph
        data = self.client.scatter(items) if items else []
        return self.client.map(call, data, pure=False)

    def map(self, fn: Callable, items: Iterable, **kwargs) -> list:
        items = list(items)
        futures = self._submit(fn, items, kwargs)
        return self.client.gather(futures)

    def map_outcomes(self, fn: Callable, items: Iterable, **kwargs) -> list:
        items = list(items)
        futures = self._submit(fn, items, kwargs)
        out = []
        for fut in futures:
            try:
                out.append(fut.result())
            except Exception as exc:  # a task that raised, or a worker that died (KilledWorker)
                out.append(exc)
        return out

    def close(self) -> None:
        if self._own:
            self.client.close()
            if self._cluster is not None:
                self._cluster.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def make_executor(workers: int | None = None, scheduler: str | None = None, serial_if_unset: bool = True):
    """An executor from the CLI's ``--workers`` / ``--scheduler``.

    Neither given: serial when ``serial_if_unset``, else a local cluster with
    one worker per core. ``workers=0`` means one worker per core.
    """
    if scheduler:
        return DaskExecutor(DaskOptions(scheduler=scheduler))
    if workers is None and serial_if_unset:
        return SerialExecutor()
    return DaskExecutor(DaskOptions(workers=workers or None))
