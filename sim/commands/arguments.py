"""Argument types of the ``resonance`` sub-commands for counts, seeds, durations and rates: a value
that is not a number in range is refused by the parser (exit code 2, one line), before any
work, instead of a session that never ends (``--duration nan``: ``t >= nan`` is never true) or
a publisher that divides by zero (``--rate 0``). :func:`check_gui` does the same for
``--gui`` on a machine with no display, first thing in the command's run."""

from __future__ import annotations

import argparse
import math
import os
import sys

from dynamics.errors import DataError

__all__ = ["count", "seed", "seconds", "seconds_or_zero", "minutes", "rate_hz", "check_gui"]

#: Longest duration (s) any option takes: a day.
MAX_SECONDS = 86_400.0
#: Stream rates (Hz) a publisher or a benchmark takes.
MIN_RATE_HZ, MAX_RATE_HZ = 1.0, 2000.0


def _whole_number(text: str, least: int, too_small: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
    if value < least:
        raise argparse.ArgumentTypeError(f"{too_small}, got {value}")
    return value


def count(text: str) -> int:
    """A whole number, at least 1 (queries, workers)."""
    return _whole_number(text, 1, "need at least 1")


def seed(text: str) -> int:
    """A seed of numpy's random generators: a whole number, at least 0."""
    return _whole_number(text, 0, "a seed is at least 0")


def _number(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"must be a finite number, got {text}")
    return value


def seconds(text: str) -> float:
    """A duration (s) in ``(0, MAX_SECONDS]``."""
    value = _number(text)
    if not 0.0 < value <= MAX_SECONDS:
        raise argparse.ArgumentTypeError(f"must be in (0, {MAX_SECONDS:g}] s, got {text}")
    return value


def seconds_or_zero(text: str) -> float:
    """A duration (s) in ``[0, MAX_SECONDS]``."""
    value = _number(text)
    if not 0.0 <= value <= MAX_SECONDS:
        raise argparse.ArgumentTypeError(f"must be in [0, {MAX_SECONDS:g}] s, got {text}")
    return value


def minutes(text: str) -> float:
    """A duration (min) in ``(0, MAX_SECONDS / 60]``."""
    value = _number(text)
    if not 0.0 < value <= MAX_SECONDS / 60.0:
        raise argparse.ArgumentTypeError(f"must be in (0, {MAX_SECONDS / 60.0:g}] min, got "
                                         f"{text}")
    return value


def rate_hz(text: str) -> float:
    """A stream rate (Hz) in ``[MIN_RATE_HZ, MAX_RATE_HZ]``."""
    value = _number(text)
    if not MIN_RATE_HZ <= value <= MAX_RATE_HZ:
        raise argparse.ArgumentTypeError(f"must be in [{MIN_RATE_HZ:g}, {MAX_RATE_HZ:g}] Hz, "
                                         f"got {text}")
    return value


def check_gui(gui: bool) -> None:
    """Refuse ``--gui`` before any work when PyBullet's GUI cannot open: on Linux it needs an
    X display (``DISPLAY``; XWayland's under Wayland), else it prints X11 errors and exits 1.

    Raises
    ------
    DataError
        ``gui`` on Linux with ``DISPLAY`` unset or empty.
    """
    if gui and sys.platform.startswith("linux") and not os.environ.get("DISPLAY"):
        raise DataError("--gui needs a display: DISPLAY is not set")
