"""Files that replace their namesakes together: each written beside its name first (a new
file of its own, ``.NAME.PID.N.partial``, opened exclusively: never through a link or over
another writer's) and all moved there once every one is written, so that a write that fails
(a full disk, an interrupt, a bad value, a folder at a name) leaves what was there as it was,
not a mix of old and new files. A move replaces a link at the name, never the file it points
to."""

from __future__ import annotations

import os
from pathlib import Path

__all__ = ["StagedWrites"]


class StagedWrites:
    """``with StagedWrites() as files: files.write(path, text)`` ...: the files are moved to
    their names when the block ends without an error, and removed when it raises."""

    def __init__(self):
        self._staged: list[tuple[Path, Path]] = []

    def write(self, path: Path | str, text: str) -> None:
        """Stage ``text`` for ``path``.

        Raises
        ------
        IsADirectoryError
            A folder (or a link to one) at ``path``: refused before anything is moved.
        """
        path = Path(path)
        if path.is_dir():
            raise IsADirectoryError(f"{path}: is a folder, a file is to be written there")
        partial = path.with_name(f".{path.name}.{os.getpid()}.{len(self._staged)}.partial")
        descriptor = os.open(partial, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
        self._staged.append((partial, path))
        with os.fdopen(descriptor, "w", encoding="utf-8") as file:
            file.write(text)

    def __enter__(self) -> StagedWrites:
        return self

    def __exit__(self, kind, error, traceback) -> bool:
        if kind is None:
            moved = 0
            try:
                for partial, path in self._staged:
                    os.replace(partial, path)
                    moved += 1
            except BaseException:
                # A move that failed (the folder changed meanwhile): no partial is left.
                for partial, _ in self._staged[moved:]:
                    partial.unlink(missing_ok=True)
                raise
            return False
        for partial, _ in self._staged:
            partial.unlink(missing_ok=True)
        return False
