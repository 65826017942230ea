"""Worker processes for the commands that use every core (training).

Training hands its independent fits to an executor (:func:`intent.training.
train_handover_model`); here that executor is a pool of spawned processes, each set up as the
command itself (:func:`sim.runtime.configure_worker`). Spawned rather than forked: a fork copies
whatever the parent's libraries hold (BLAS thread pools, open plots), a spawned worker starts
clean, at the cost of about a second of imports, which :func:`worker_pool` starts at once so
that it overlaps whatever the command does before the first fit (reading the dataset).
"""

from __future__ import annotations

import importlib
import multiprocessing
import os
from concurrent.futures import ProcessPoolExecutor
from contextlib import contextmanager

from sim.runtime import configure_worker

#: The module whose functions the workers run: imported when a worker starts.
TASKS_MODULE = "intent.training"

__all__ = ["available_cores", "process_pool", "worker_pool"]


def available_cores() -> int:
    """The cores this process may run on."""
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (
        os.cpu_count() or 1)


def _start_worker() -> None:
    configure_worker()
    importlib.import_module(TASKS_MODULE)


def _ready() -> None:
    """A task that does nothing: submitting one per worker starts them all."""


@contextmanager
def process_pool(workers: int, **options):
    """A :class:`~concurrent.futures.ProcessPoolExecutor` of ``workers`` spawned processes
    (``options``: its ``initializer``, ``initargs``) that an interrupt or an error stops at
    once: its queued tasks cancelled and its workers terminated, where the executor's own exit
    would wait for every task (minutes of folds after a SIGTERM, which reaches this process
    alone, unlike a terminal's Ctrl-C)."""
    before = set(multiprocessing.active_children())
    pool = ProcessPoolExecutor(max_workers=workers, mp_context=multiprocessing.get_context("spawn"),
                               **options)
    try:
        yield pool
    except BaseException:
        pool.shutdown(wait=False, cancel_futures=True)
        for worker in set(multiprocessing.active_children()) - before:
            worker.terminate()
        raise
    pool.shutdown(wait=True)


@contextmanager
def worker_pool(workers: int):
    """A pool of ``workers`` processes (:func:`process_pool`), started at once, or None (train
    in this process) for ``workers <= 1``."""
    if workers <= 1:
        yield None
        return
    with process_pool(workers, initializer=_start_worker) as pool:
        for _ in range(workers):
            pool.submit(_ready)
        yield pool
