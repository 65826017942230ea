"""PyBullet, imported with its build banner kept off the terminal (the C extension prints it
on standard error at import, where it would interleave with a command's progress lines)."""

import contextlib
import os
import sys

__all__ = ["pybullet", "quiet_stdout"]


@contextlib.contextmanager
def _quiet(fd: int, stream):
    stream.flush()
    saved = os.dup(fd)
    null = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(null, fd)
        yield
    finally:
        stream.flush()
        os.dup2(saved, fd)
        os.close(null)
        os.close(saved)


def quiet_stdout():
    """Silence the C-level standard output (Bullet prints URDF warnings there, not through
    Python) for the ``with`` block."""
    return _quiet(1, sys.stdout)


with _quiet(2, sys.stderr):
    import pybullet
