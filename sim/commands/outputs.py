"""Output paths checked before any work: a command that will write a file or a folder says so,
and :func:`prepare_outputs` makes sure it can before the minutes of training or evaluation
start, so that a typo in ``-o`` costs nothing; nor may an output file be one the command reads
(the recording, the model, a dataset's manifest or trial files), which it would replace.

A command declares its outputs with ``parser.set_defaults(outputs={"json": FILE, "out": DIR})``
(argument name -> kind); ``resonance`` calls :func:`prepare_outputs` on the parsed arguments.
Once written, :func:`write_json_report` and :func:`report_trace` say so on stderr.
"""

from __future__ import annotations

import json
import os
import shlex
import sys
import tempfile
from pathlib import Path

from dynamics.errors import OutputError

__all__ = ["FILE", "DIR", "prepare_outputs", "output_file", "output_dir", "write_json_report",
           "report_trace"]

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
    # os.access passes everything for root (the machines here run as root) and knows nothing
    # of a file system that takes no new files (/proc, one mounted read-only): a file is made
    # and removed, as the command will make its own.
    try:
        handle, name = tempfile.mkstemp(dir=existing, prefix=".resonance-check-")
    except OSError as error:
        raise OutputError(existing, f"no file can be made in the folder "
                                    f"({error.strerror})") from None
    os.close(handle)
    os.unlink(name)


def output_file(path: Path) -> Path:
    """Check that ``path`` can be written as a file; returns it."""
    path = Path(path)
    if path.is_dir():
        raise OutputError(path, "is a folder; expected a file name")
    if path.exists() and not os.access(path, os.W_OK):
        raise OutputError(path, "exists and is not writable")
    if path.is_file():
        # Opened for writing, not truncated (nothing of it changes): os.access passes for root.
        # (Not a FIFO, which would wait for a reader, nor a device.)
        try:
            os.close(os.open(path, os.O_WRONLY | os.O_NONBLOCK))
        except OSError as error:
            raise OutputError(path, f"exists and is not writable ({error.strerror})") from None
    _check_folder(path.parent)
    return path


def output_dir(path: Path) -> Path:
    """Check that ``path`` is, or can be created as, a writable folder; returns it."""
    path = Path(path)
    _check_folder(path)
    return path


def _read_paths(args) -> list[Path]:
    """Every path the command was given that is not one of its outputs: what it reads."""
    outputs = getattr(args, "outputs", {})
    paths = []
    for name, value in vars(args).items():
        if name not in outputs:
            paths += [item for item in (value if isinstance(value, list) else [value])
                      if isinstance(item, Path)]
    return paths


def _protected_files(inputs: list[Path]) -> dict[Path, Path]:
    """The files no output may replace, resolved, each with the input it belongs to: every
    input file, and the own files (``manifest.csv``, ``dataset.json``, ``folds.csv`` and those
    under ``trials/``) of a dataset folder given, or of the one a trial file given sits in
    (whose manifest ``replay`` reads)."""
    protected = {}
    for path in inputs:
        root = path.parent.parent if path.is_file() else path
        if path.is_file():
            protected[path.resolve()] = path
        if (root / "manifest.csv").is_file():
            files = [root / name for name in ("manifest.csv", "dataset.json", "folds.csv")]
            files += (root / "trials").rglob("*") if (root / "trials").is_dir() else []
            protected.update((file.resolve(), root) for file in files
                             if file.is_file() and file.resolve() not in protected)
    return protected


def prepare_outputs(args) -> None:
    """Check every output a command declared in ``args.outputs`` (None values are skipped),
    and that no output file would replace what the command reads (a typo that wrote the
    results over the recording, the model or a dataset's manifest).

    Raises
    ------
    OutputError
        An output that cannot be written, one given twice, or one that is an input file or a
        file of an input dataset.
    """
    protected, written = None, {}
    for name, kind in getattr(args, "outputs", {}).items():
        value = getattr(args, name, None)
        if value is None:
            continue
        (output_file if kind == FILE else output_dir)(value)
        if kind == FILE:
            target = Path(value).resolve()
            if target in written:
                raise OutputError(value, f"is given twice, as --{written[target]} and as "
                                         f"--{name}: one would replace the other")
            written[target] = name
            protected = _protected_files(_read_paths(args)) if protected is None else protected
            source = protected.get(target)
            if source is not None:
                what = "" if source.resolve() == target else (
                    f"a file of the dataset {source}, ")
                raise OutputError(value, f"is {what}an input of this command: the output "
                                         "would replace it")


def write_json_report(path: Path, payload) -> None:
    """Write ``payload`` as indented JSON at ``path`` (its folder made if new: checked, not
    made, before the work) and say so on stderr."""
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(payload, indent=2) + "\n")
    print(f"wrote {path}", file=sys.stderr)


def report_trace(path: Path) -> None:
    """Say on stderr that the Rerun trace ``path`` was written, with the command that opens it
    (quoted for the shell: the line is there to be pasted)."""
    print(f"wrote {path} (open it with: rerun {shlex.quote(str(path))})", file=sys.stderr)
