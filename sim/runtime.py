"""How a ``resonance`` process runs its numerics: BLAS on one thread, freed memory kept.

The arrays here are small (a few thousand samples of 3-D wrists, 9 x 9 filter covariances,
L-BFGS over ~150 SEDS parameters), and two library defaults made training several times slower
on the project's shared 2-core machine:

- OpenBLAS threads cost far more than they give on such sizes: 500 L-BFGS-B iterations on a
  150-parameter quadratic take 4.0 s with two OpenBLAS threads and 0.022 s with one, and
  ``resonance train datasets/hhi`` took 217 s against 115 s (the same model bit for bit).
- glibc hands freed memory back to the operating system eagerly, so numpy's temporaries of a
  few hundred kB, allocated and freed thousands of times in a fit, cost a page fault per 4 kB
  page every time: one SEDS fit of the shipped dataset made 876 000 page faults and spent 1.2
  of its 2.7 s in the kernel; keeping freed memory in the process takes it to 1.3 s.

:func:`numeric_runtime` sets both for the whole command (and for every worker process);
neither changes a single number computed.
"""

from __future__ import annotations

import ctypes
import ctypes.util
from contextlib import contextmanager

# threadpoolctl limits the BLAS libraries loaded when it is called: numpy's and scipy's (each
# ships its own OpenBLAS) are loaded here first, so that a fresh worker process is covered too.
import numpy  # noqa: F401
import scipy.linalg  # noqa: F401
from threadpoolctl import threadpool_limits

__all__ = ["numeric_runtime", "configure_worker", "keep_freed_memory"]

#: glibc ``mallopt`` parameters (malloc.h) and the values set: allocations up to 64 MiB come
#: from the heap, and up to 256 MiB of free heap top is kept rather than trimmed.
_M_TRIM_THRESHOLD, _M_MMAP_THRESHOLD = -1, -3
_MMAP_THRESHOLD_BYTES = 64 * 2**20
_TRIM_THRESHOLD_BYTES = 256 * 2**20


def keep_freed_memory() -> bool:
    """Ask glibc to keep freed memory in the process (see the module docstring); returns
    whether it could (False with another C library, e.g. on macOS)."""
    name = ctypes.util.find_library("c")
    try:
        mallopt = ctypes.CDLL(name).mallopt if name else None
    except (OSError, AttributeError):
        return False
    if mallopt is None:
        return False
    return bool(mallopt(_M_MMAP_THRESHOLD, _MMAP_THRESHOLD_BYTES)
                and mallopt(_M_TRIM_THRESHOLD, _TRIM_THRESHOLD_BYTES))


def configure_worker() -> None:
    """Set up a worker process as :func:`numeric_runtime` sets up the command's process."""
    keep_freed_memory()
    threadpool_limits(limits=1, user_api="blas")


@contextmanager
def numeric_runtime():
    """BLAS on one thread and freed memory kept, for the duration of the block."""
    keep_freed_memory()
    with threadpool_limits(limits=1, user_api="blas"):
        yield
