"""Argument types of the ``resonance`` sub-commands for counts, seeds, durations and rates: a value
that is not a number in range is refused by the parser (exit code 2, one line), before any
work, instead of a session that never ends (``--duration nan``: ``t >= nan`` is never true) or
a publisher that divides by zero (``--rate 0``). :func:`check_gui` does the same for
``--gui`` on a machine with no display, first thing in the command's run."""

from __future__ import annotations

import argparse
import math
import os
import socket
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


def stream_name(text: str) -> str:
    """An LSL stream's name: not empty (liblsl cannot describe a stream without one)."""
    if not text.strip():
        raise argparse.ArgumentTypeError(f"a stream needs a name, got {text!r}")
    return text


#: Where an X server on this machine listens, one socket per display (``X0`` for ``:0``).
X11_SOCKET_DIR = "/tmp/.X11-unix"
#: How long (s) to wait for an X server to accept a connection.
X11_CONNECT_TIMEOUT_S = 1.0


def _x_server_answers(display: str) -> bool:
    """Whether an X server accepts a connection at ``display`` (``[host]:N[.screen]``): the
    local socket ``X11_SOCKET_DIR/XN`` (or Linux's abstract one) for no host or ``unix``,
    else TCP port 6000 + N on the host (an SSH-forwarded ``localhost:10``). A display this
    does not parse is given the benefit of the doubt."""
    host, _, rest = display.rpartition(":")
    number = rest.split(".", 1)[0]
    if not number.isdigit():
        return True
    if host in ("", "unix"):
        path = f"{X11_SOCKET_DIR}/X{number}"
        return any(_connects(socket.AF_UNIX, address) for address in (path, "\0" + path))
    return _connects(socket.AF_INET if ":" not in host else socket.AF_INET6,
                     (host.strip("[]"), 6000 + int(number)))


def _connects(family: int, address) -> bool:
    try:
        with socket.socket(family, socket.SOCK_STREAM) as probe:
            probe.settimeout(X11_CONNECT_TIMEOUT_S)
            probe.connect(address)
    except OSError:
        return False
    return True


def check_gui(gui: bool) -> None:
    """Refuse ``--gui`` before any work when PyBullet's GUI cannot open: on Linux it needs an
    X display (``DISPLAY``; XWayland's under Wayland) with a server behind it, else it prints
    X11 errors and exits 1.

    Raises
    ------
    DataError
        ``gui`` on Linux with ``DISPLAY`` unset or empty, or naming a display where no X
        server accepts a connection.
    """
    if not gui or not sys.platform.startswith("linux"):
        return
    display = os.environ.get("DISPLAY")
    if not display:
        raise DataError("--gui needs a display: DISPLAY is not set")
    if not _x_server_answers(display):
        raise DataError(f"--gui needs a display: no X server answers on DISPLAY={display}")
