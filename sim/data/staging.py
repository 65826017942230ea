"""Files that replace their namesakes together: each written beside its name first
(``NAME.partial``) and all moved there once every one is written, so that a write that fails
(a full disk, an interrupt, a bad value) leaves what was there as it was, not a mix of old
and new files. A move replaces a link at the name, never the file it points to."""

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
        path = Path(path)
        partial = path.with_name(path.name + ".partial")
        self._staged.append((partial, path))
        partial.write_text(text, encoding="utf-8")

    def __enter__(self) -> StagedWrites:
        return self

    def __exit__(self, kind, error, traceback) -> bool:
        if kind is not None:
            for partial, _ in self._staged:
                partial.unlink(missing_ok=True)
            return False
        for partial, path in self._staged:
            os.replace(partial, path)
        return False
