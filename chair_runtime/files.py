"""Writing files so that a crash never leaves half of one: models, study records, reports."""

from __future__ import annotations

import os
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import IO


def atomic_write(path: str | os.PathLike[str], write: Callable[[IO[bytes]], None], *, replace: bool = True) -> None:
    """Call ``write`` on a temporary file beside ``path``, fsync it, then move it to ``path``.

    A reader (or a resumed run) sees the old file or the whole new one, never a torn one; on any
    failure the temporary file is removed and an existing ``path`` is left untouched. With
    ``replace=False`` the file is published by a hard link, which raises FileExistsError if
    ``path`` appeared meanwhile: two writers cannot overwrite each other.
    """
    path = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as stream:
            write(stream)
            stream.flush()
            os.fsync(stream.fileno())
        if replace:
            os.replace(tmp, path)
        else:
            os.link(tmp, path)
    finally:
        Path(tmp).unlink(missing_ok=True)
