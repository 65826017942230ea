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

__all__ = ["available_cores", "worker_pool"]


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
def worker_pool(workers: int):
    """A pool of ``workers`` processes, started at once, or None (train in this process) for
    ``workers <= 1``."""
    if workers <= 1:
        yield None
        return
    with ProcessPoolExecutor(max_workers=workers, mp_context=multiprocessing.get_context("spawn"),
                             initializer=_start_worker) as pool:
        for _ in range(workers):
            pool.submit(_ready)
        yield pool
