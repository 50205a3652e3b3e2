"""Where runs execute: a process pool on this machine, or a Dask distributed cluster.

An executor is a context manager with ``map(fn, items, patience)``, which yields ``fn(item)`` in
the order the items finish, and gives up (CampaignError) as soon as a worker process is lost, or
when ``patience`` seconds pass without any run finishing (a run hangs). Leaving the ``with`` block
on an exception (Ctrl-C, SIGTERM) stops the runs in flight; each run stops its vehicle and
controller processes (a cold run's own, or its worker's warm pair) in ``finally`` blocks
(quadftc.campaign.runner.fly_run). Both executors fly the same lockstep processes, so they give
the same results for the same runs.
"""

from __future__ import annotations

import concurrent.futures
import importlib.util
import logging
import multiprocessing
import os
import signal

from quadftc.campaign.cli import MAX_WORKERS
from quadftc.campaign.model import CampaignError
from quadftc.common.processes import die_with_parent


def default_workers(workers: int | None) -> int:
    """``workers``, or one per core, at most MAX_WORKERS (the bound of --workers)."""
    return workers or min(os.cpu_count() or 1, MAX_WORKERS)


class LocalExecutor:
    """A pool of ``workers`` processes on this machine (default: one per core).

    A concurrent.futures process pool, not multiprocessing.Pool: a worker that dies (killed, out of
    memory) breaks the pool at once (BrokenProcessPool), where multiprocessing.Pool forgets its task
    and, replacing the worker while being terminated, can leave ``terminate()`` waiting for ever.
    """

    def __init__(self, workers: int | None = None):
        self.workers = default_workers(workers)
        self.pool = None

    def map(self, fn, items, patience: float):
        items = list(items)
        if not items:
            return
        self.pool = concurrent.futures.ProcessPoolExecutor(
            min(self.workers, len(items)), mp_context=multiprocessing.get_context("spawn"),  # no fork of threads
            initializer=_worker_init, initargs=(os.getpid(),))
        pending = {self.pool.submit(_call, fn, item) for item in items}
        while pending:
            done, pending = concurrent.futures.wait(pending, timeout=patience,
                                                    return_when=concurrent.futures.FIRST_COMPLETED)
            if not done:
                raise CampaignError(f"no run finished in {patience:g} s: a run hangs; the finished runs are kept, "
                                    "run the campaign again to fly the rest")
            for future in done:
                try:
                    yield future.result()
                except concurrent.futures.process.BrokenProcessPool:
                    raise CampaignError("a worker process was lost; the finished runs are kept, run the campaign "
                                        "again to fly the rest") from None

    def __enter__(self):
        return self

    def __exit__(self, kind, value, traceback):
        if self.pool is None:
            return
        if kind is not None:  # SIGTERM to the workers: each stops its run's processes (_worker_init)
            for worker in multiprocessing.active_children():
                worker.terminate()
        self.pool.shutdown(wait=True, cancel_futures=kind is not None)


def _worker_init(parent: int) -> None:
    """In each pool process: leave the terminal's process group (Ctrl-C is for the campaign process
    to handle), make SIGTERM raise SystemExit so that a run's ``finally`` stops its processes, and
    get that SIGTERM when the campaign process dies (killed with no chance to terminate the pool).
    The run's processes in turn die with the worker (quadftc.common.processes), even if it is killed."""
    os.setpgrp()
    signal.signal(signal.SIGTERM, _exit_on_signal)
    die_with_parent(parent)


def _exit_on_signal(signum, frame):
    raise SystemExit(128 + signum)


def _call(fn, item):
    """``fn(item)`` in a pool process. The pool would return a SystemExit raised by a signal as the
    task's result and keep the worker alive (waiting for a parent that may be dead): once the run's
    ``finally`` blocks have stopped its processes, the worker exits instead."""
    try:
        return fn(item)
    except SystemExit as exc:
        os._exit(exc.code if isinstance(exc.code, int) else 1)


class DaskExecutor:
    """Tasks on a Dask distributed cluster: the one at ``scheduler`` (``tcp://HOST:PORT``), or a
    LocalCluster of ``workers`` processes bound to 127.0.0.1. Every worker needs quadftc
    installed, and the files a campaign names by path at the same path."""

    def __init__(self, workers: int | None = None, scheduler: str | None = None):
        if importlib.util.find_spec("distributed") is None:
            raise CampaignError("the dask executor needs the optional extra: pip install 'quadftc[dask]'")
        self.workers = default_workers(workers)
        self.scheduler = scheduler
        self.cluster = self.client = None
        self.futures = []

    def map(self, fn, items, patience: float):
        """``patience`` is not needed here: Dask runs the tasks of a lost worker again elsewhere."""
        from distributed import Client, LocalCluster, as_completed

        items = list(items)
        if not items:
            return
        if self.scheduler:
            self.client = Client(self.scheduler, timeout="10s")
        else:
            self.cluster = LocalCluster(n_workers=min(self.workers, len(items)), threads_per_worker=1, processes=True,
                                        host="127.0.0.1", dashboard_address=None, silence_logs=logging.ERROR,
                                        preload=[__name__])  # dask_setup, in each worker process
            self.client = Client(self.cluster)
        self.futures = self.client.map(fn, items, pure=False)
        for future in as_completed(self.futures):
            yield future.result()

    def __enter__(self):
        return self

    def __exit__(self, kind, value, traceback):
        if self.client is not None:
            if kind is not None:
                self.client.cancel(self.futures)
            self.client.close()
        if self.cluster is not None:
            self.cluster.close()


def dask_setup(worker) -> None:
    """Run by each worker process of the DaskExecutor's LocalCluster as it starts (a Dask preload):
    leave the terminal's process group, as the local pool's workers do (_worker_init), so that
    Ctrl-C reaches the campaign process alone, which stops the runs; the worker and its runs'
    processes (which would die of it on their own, and the run be stored as failed) never see it."""
    os.setpgrp()


def make_executor(name: str, workers: int | None = None, scheduler: str | None = None):
    """An executor by name (local, dask); ``scheduler`` only for dask."""
    if scheduler and name != "dask":
        raise CampaignError("--scheduler needs --executor dask")
    return DaskExecutor(workers, scheduler) if name == "dask" else LocalExecutor(workers)
