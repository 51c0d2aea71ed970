"""Atomic file writes: a crash mid-write leaves the old file (or none) under the final name.

Every file magcal writes for a user (calibration YAML, calibrated CSV, report figures and page)
goes through :func:`write_atomic`: the content is written to a temporary file in the same
directory, flushed and fsynced, renamed over the target (``os.replace`` is atomic on POSIX),
and the directory is fsynced so the rename itself survives a power cut.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path
from typing import IO, Callable, Type

from ..errors import MagcalError


def write_atomic(path: str | os.PathLike, write: Callable[[IO], None], *, binary: bool = False,
                 error: Type[MagcalError] = MagcalError, mode: int = 0o644) -> Path:
    """Write ``path`` through ``write(handle)`` atomically; return the path.

    ``binary`` opens the handle in bytes mode (text mode is UTF-8 with no newline
    translation). An OS error becomes ``error`` with a one-line message naming the path; any
    other exception from ``write`` propagates after the temporary file is removed.
    """
    path = Path(path)
    directory = path.parent if str(path.parent) else Path('.')
    try:
        fd, tmp = tempfile.mkstemp(prefix=f'.{path.name}.', suffix='.tmp', dir=directory)
    except OSError as err:
        raise error(f'{path}: cannot write: {err.strerror or err}') from None
    try:
        options = {} if binary else {'encoding': 'utf-8', 'newline': ''}
        with os.fdopen(fd, 'wb' if binary else 'w', **options) as handle:
            write(handle)
            handle.flush()
            os.fsync(handle.fileno())
        os.chmod(tmp, mode)
        os.replace(tmp, path)
    except BaseException as err:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        if isinstance(err, OSError):
            raise error(f'{path}: cannot write: {err.strerror or err}') from None
        raise
    _fsync_directory(directory)
    return path


def write_text_atomic(path: str | os.PathLike, text: str, *,
                      error: Type[MagcalError] = MagcalError) -> Path:
    """Write the string ``text`` to ``path`` atomically (see :func:`write_atomic`)."""
    return write_atomic(path, lambda handle: handle.write(text), error=error)


def _fsync_directory(directory: Path) -> None:
    try:
        fd = os.open(directory, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)
