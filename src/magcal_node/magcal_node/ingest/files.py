"""Checks on a file path before anything opens it (shared by every sample source)."""

from __future__ import annotations

import os
import stat
from pathlib import Path

from .errors import SourceError


def check_readable_file(path: str | os.PathLike, what: str = 'file',
                        error: type[SourceError] = SourceError) -> Path:
    """Return ``path`` as a Path if it is a readable regular file, else raise ``error``.

    Checked before anything opens it: a FIFO with no writer would block ``open``.
    """
    path = Path(path)
    try:
        info = path.stat()
    except FileNotFoundError:
        raise error(f'{path}: no such {what}') from None
    except OSError as err:
        raise error(f'{path}: cannot read: {err.strerror}') from None
    if stat.S_ISDIR(info.st_mode):
        raise error(f'{path}: is a directory, not a {what}')
    if not stat.S_ISREG(info.st_mode):
        raise error(f'{path}: is not a regular file (a device or a pipe?)')
    if not os.access(path, os.R_OK):
        raise error(f'{path}: permission denied')
    return path
