"""Output paths checked before any work: a command that will write a file or a folder says so,
and :func:`prepare_outputs` makes sure it can before the minutes of training or evaluation
start, so that a typo in ``-o`` costs nothing.

A command declares its outputs with ``parser.set_defaults(outputs={"json": FILE, "out": DIR})``
(argument name -> kind); ``resonance`` calls :func:`prepare_outputs` on the parsed arguments.
"""

from __future__ import annotations

import os
from pathlib import Path

from dynamics.errors import OutputError

__all__ = ["FILE", "DIR", "prepare_outputs", "output_file", "output_dir"]

#: A file to write (an existing one is replaced).
FILE = "file"
#: A folder to write into (created by the command; files of the same names are replaced).
DIR = "dir"


def _check_folder(folder: Path) -> None:
    """``folder`` is, or can be created as, a writable folder; nothing is created (a command
    that fails later leaves no empty folders behind)."""
    existing = folder
    while not existing.exists():
        if existing.parent == existing:
            break
        existing = existing.parent
    if not existing.is_dir():
        raise OutputError(existing, "exists and is not a folder")
    if not os.access(existing, os.W_OK | os.X_OK):
        raise OutputError(existing, "the folder is not writable")


def output_file(path: Path) -> Path:
    """Check that ``path`` can be written as a file; returns it."""
    path = Path(path)
    if path.is_dir():
        raise OutputError(path, "is a folder; expected a file name")
    if path.exists() and not os.access(path, os.W_OK):
        raise OutputError(path, "exists and is not writable")
    _check_folder(path.parent)
    return path


def output_dir(path: Path) -> Path:
    """Check that ``path`` is, or can be created as, a writable folder; returns it."""
    path = Path(path)
    _check_folder(path)
    return path


def prepare_outputs(args) -> None:
    """Check every output a command declared in ``args.outputs`` (None values are skipped)."""
    for name, kind in getattr(args, "outputs", {}).items():
        value = getattr(args, name, None)
        if value is not None:
            (output_file if kind == FILE else output_dir)(value)
