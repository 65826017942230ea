"""The ``resonance`` command: one entry point, one sub-command per job.

Each sub-command lives in its own module under ``sim/commands/`` exposing
``register(subparsers)``; heavy imports happen inside the command's run function so that
``resonance --help`` stays instant. Any :class:`dynamics.errors.MotorResonanceError` (bad input,
bad model file, ...) and any ``OSError`` is reported as one line on stderr with exit code 2,
never a traceback. Output paths a command declares (:mod:`sim.commands.outputs`) are checked
before it starts.

Every command runs in :func:`sim.runtime.numeric_runtime`: BLAS on one thread, freed memory
kept in the process (each several times faster on the small arrays here; see there).
"""

from __future__ import annotations

import argparse
import importlib
import signal
import sys
import threading
from contextlib import contextmanager

from dynamics.errors import MotorResonanceError
from sim.commands.outputs import prepare_outputs
from sim.runtime import numeric_runtime

__all__ = ["main", "build_parser"]

#: Modules under ``sim.commands`` that each register one sub-command, in ``--help`` order.
COMMAND_MODULES = (
    "demo",
    "train",
    "evaluate",
    "cv",
    "replay",
    "human",
    "live",
    "bench",
    "dataset",
    "plot",
)

EXIT_USAGE = 2


class _OneLineParser(argparse.ArgumentParser):
    """An argument parser whose error is one line, exit code 2: the message and where the
    usage is (not argparse's usage block before it, 5-7 lines for the larger commands), with
    control characters in the arguments it quotes (a carriage return, a newline) written
    escaped (``\\r``). Its subcommands' parsers are of this class too."""

    def error(self, message):
        message = "".join(c if c.isprintable() else repr(c)[1:-1] for c in message)
        self.exit(EXIT_USAGE, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of ``resonance`` with every registered sub-command."""
    parser = _OneLineParser(
        prog="resonance",
        description="Handover intent recognition and coupled reaching with dynamical systems.",
    )
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name in COMMAND_MODULES:
        importlib.import_module(f"sim.commands.{name}").register(subparsers)
    return parser


@contextmanager
def terminate_as_interrupt():
    """SIGTERM (a supervisor's stop, ``timeout``, ``kill``) ends the block as Ctrl-C does: a
    live session stops, parks the arm, reports and stops its publisher child; a replay closes
    its trace; every command's ``finally`` runs, instead of the process dying mid-write."""

    def interrupt(*_):
        raise KeyboardInterrupt

    if threading.current_thread() is not threading.main_thread():
        yield  # signals reach the main thread only
        return
    previous = signal.signal(signal.SIGTERM, interrupt)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


#: The nested subcommands' destinations (``dataset import kth``, ``bench gmr``), in order.
SUBCOMMAND_DESTS = ("command", "job", "format", "target")


def command_path(args) -> str:
    """The subcommand as typed, ``bench gmr`` or ``dataset import kth``: an error's prefix, as
    argparse's own errors name it."""
    return " ".join(getattr(args, dest) for dest in SUBCOMMAND_DESTS
                    if isinstance(getattr(args, dest, None), str))


def main(argv: list[str] | None = None) -> int:
    """Run ``resonance`` with ``argv`` (default: ``sys.argv[1:]``); returns the exit code."""
    prefix = "resonance"  # and the subcommand, once parsed: each error line's start
    try:
        with terminate_as_interrupt():
            # Building the parser imports every command's module (a second or two): a Ctrl-C
            # or SIGTERM then is an interrupt too, not a traceback or a silent death.
            args = build_parser().parse_args(argv)
            prefix = f"resonance {command_path(args)}"
            prepare_outputs(args)
            with numeric_runtime():
                return int(args.run(args) or 0)
    except MotorResonanceError as error:
        print(f"{prefix}: error: {error}", file=sys.stderr)
        return EXIT_USAGE
    except OSError as error:
        # A file that vanished, a full disk, a permission: one line naming the file.
        where = f"{error.filename}: " if error.filename is not None else ""
        print(f"{prefix}: error: {where}{error.strerror or error}",
              file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print(f"{prefix}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
