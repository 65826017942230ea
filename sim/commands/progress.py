"""Progress lines for long jobs, written to stderr so that stdout stays machine-readable."""

from __future__ import annotations

import sys
import time

__all__ = ["Progress"]


class Progress:
    """Report ``[i/n] label (elapsed s)`` lines on stderr for a loop of known length.

    Parameters
    ----------
    total : int
        Number of items.
    what : str
        What is being processed, e.g. ``"shape"``.
    stream : file-like, optional
        Where to write (default ``sys.stderr``).
    """

    def __init__(self, total: int, what: str, stream=None):
        self.total, self.what = int(total), what
        self.stream = sys.stderr if stream is None else stream
        self.count = 0
        self.start = time.perf_counter()

    def step(self, label: str) -> None:
        """Announce that item ``label`` is done."""
        self.count += 1
        elapsed = time.perf_counter() - self.start
        print(f"[{self.count}/{self.total}] {self.what} {label} ({elapsed:.1f} s)",
              file=self.stream, flush=True)
