"""The logs of a fleet: sources expanded to logs, each log's vehicle and its content hash.

A source is a log (a rosbag2 bag directory, an ``.mcap`` or ``.db3`` file, a CSV, a ULog
``.ulg`` or DataFlash ``.bin`` log, a sample journal), a directory searched recursively for
logs, or a glob pattern (``**`` spans directories). A log's vehicle comes from ``--vehicle``:
a path pattern such as ``{vehicle}/*.mcap`` (``*`` and ``?`` within one path component,
``**`` across them) matched against the end of the log's path, ``field:NAME``, a key of
the log's ``magcal fit --json`` object (e.g. ``field:frame_id``), or ``meta:NAME``, a field
of the log's metadata (a bag's ``custom_data``, a PX4 ULog's ``sys_uuid``, ``ver_hw``...);
by default it is the name of the directory that holds the log. The content hash (SHA-256
of the file, or of a bag directory's files with their names) keys the log's result, so a
renamed log is not fitted again and an edited one is.
"""

from __future__ import annotations

import dataclasses
import glob
import hashlib
import os
import re
from pathlib import Path
from typing import Iterator, Optional, Sequence

from ..calibration.errors import MagcalError

#: Suffixes of the files a directory search takes as logs (a file named as a source is taken
#: whatever its suffix).
LOG_SUFFIXES = ('.mcap', '.db3', '.csv', '.ulg', '.bin', '.journal')
#: The bytes read at a time while hashing.
HASH_CHUNK = 1 << 20
#: The ``--vehicle`` prefixes that name a key of the fit's JSON object, or of the log's
#: metadata (a bag's ``custom_data``, a ULog's information messages such as ``sys_uuid``).
FIELD_PREFIX = 'field:'
META_PREFIX = 'meta:'


class FleetError(MagcalError):
    """A fleet run that cannot start: no logs, a bad --vehicle, an unreachable scheduler."""


@dataclasses.dataclass(frozen=True)
class Log:
    """One log of the fleet: its path, its vehicle ('' until known) and its content hash."""

    path: str
    vehicle: str
    hash: str


def is_bag_dir(path: Path) -> bool:
    """Return True for a rosbag2 bag directory (one holding ``metadata.yaml``)."""
    return path.is_dir() and (path / 'metadata.yaml').is_file()


def _walk(directory: Path) -> Iterator[Path]:
    """Yield the logs under ``directory`` in sorted order, a bag as one log."""
    for root, dirs, files in os.walk(directory):
        dirs.sort()
        base = Path(root)
        for name in list(dirs):
            if is_bag_dir(base / name):
                dirs.remove(name)
                yield base / name
        for name in sorted(files):
            if Path(name).suffix.lower() in LOG_SUFFIXES and not name.startswith('.'):
                yield base / name
        dirs[:] = [d for d in dirs if not d.startswith('.')]


def expand_sources(sources: Sequence[str]) -> list[Path]:
    """Return the logs of ``sources`` (paths, directories, glob patterns), each once, in order.

    Raises :class:`FleetError` for a path that does not exist or a pattern that matches
    nothing, and when no source holds a log.
    """
    found: dict[str, Path] = {}
    for source in sources:
        if glob.has_magic(source):
            matches = [Path(p) for p in sorted(glob.glob(source, recursive=True))]
            if not matches:
                raise FleetError(f'{source}: the pattern matches no file')
        else:
            matches = [Path(source)]
            if not matches[0].exists():
                raise FleetError(f'{source}: no such file or directory')
        for path in matches:
            if path.is_dir() and not is_bag_dir(path):
                logs = list(_walk(path))
            else:
                logs = [path]
            for log in logs:
                found.setdefault(os.path.abspath(log), log)
    if not found:
        raise FleetError(f'no logs in {" ".join(sources)} (logs are bags, '
                         + ', '.join(LOG_SUFFIXES) + ' files)')
    return list(found.values())


def content_hash(path: str | os.PathLike) -> str:
    """Return the SHA-256 (hex) of a file, or of a directory's files with their names.

    An unreadable log hashes its error text, so it still becomes a row (with the reader's
    error) rather than stopping the run.
    """
    path = Path(path)
    digest = hashlib.sha256()
    try:
        if path.is_dir():
            for file in sorted(p for p in path.rglob('*') if p.is_file()):
                digest.update(file.relative_to(path).as_posix().encode() + b'\0')
                _hash_file(file, digest)
        else:
            _hash_file(path, digest)
    except OSError as err:
        digest.update(f'unreadable {os.path.abspath(path)}: {err}'.encode())
    return digest.hexdigest()


def _hash_file(path: Path, digest) -> None:
    if not path.is_file():
        raise OSError(f'not a regular file: {path}')
    with open(path, 'rb') as handle:
        for chunk in iter(lambda: handle.read(HASH_CHUNK), b''):
            digest.update(chunk)
    digest.update(b'\0')


class VehicleRule:
    """How a log's vehicle is known (``--vehicle``): a path pattern, a fit field, or the folder.

    ``{vehicle}`` in a path pattern captures one path component; the pattern must match the
    end of the log's path (the shortest end that matches). ``field:NAME`` takes the vehicle
    from the log's fit object after the fit (:meth:`from_fit`), ``meta:NAME`` from its
    metadata ('' for a log without that field).
    """

    def __init__(self, pattern: Optional[str] = None) -> None:
        """Parse ``pattern`` (None: the name of the log's directory)."""
        self.pattern = pattern
        self.field: Optional[str] = None
        self.meta: Optional[str] = None
        self._regex: Optional[re.Pattern[str]] = None
        if pattern is None:
            return
        if pattern.startswith(FIELD_PREFIX):
            self.field = pattern[len(FIELD_PREFIX):]
            if not self.field:
                raise FleetError('--vehicle field: needs a key of the fit object, e.g. '
                                 'field:frame_id')
            return
        if pattern.startswith(META_PREFIX):
            self.meta = pattern[len(META_PREFIX):]
            if not self.meta:
                raise FleetError('--vehicle meta: needs a key of the metadata of the logs, '
                                 'e.g. meta:sys_uuid')
            return
        if pattern.count('{vehicle}') != 1:
            raise FleetError(f'--vehicle {pattern}: a path pattern holds {{vehicle}} once '
                             '(e.g. {vehicle}/*.mcap), or use field:NAME or meta:NAME')
        self._regex = re.compile(_pattern_regex(pattern.strip('/')))

    def from_path(self, path: str | os.PathLike) -> str:
        """Return the vehicle of the log at ``path`` ('' when it comes from the fit).

        Raises :class:`FleetError` when a path pattern does not match the log.
        """
        if self.field is not None:
            return ''
        if self.meta is not None:
            return log_metadata(Path(path)).get(self.meta, '')
        absolute = Path(os.path.abspath(path))
        if self._regex is None:
            return absolute.parent.name
        parts = absolute.parts[1:]
        for k in range(1, len(parts) + 1):  # the shortest tail of the path that matches
            match = self._regex.fullmatch('/'.join(parts[-k:]))
            if match is not None:
                return match.group('vehicle')
        raise FleetError(f'--vehicle {self.pattern}: does not match the log {path}')

    def from_fit(self, vehicle: str, fit: Optional[dict]) -> str:
        """Return the vehicle of a log given its fit object (for ``field:NAME``)."""
        if self.field is None:
            return vehicle
        value = None if fit is None else fit.get(self.field)
        return '' if value is None else str(value)


def log_metadata(path: Path) -> dict[str, str]:
    """Return a log's metadata: a bag's ``custom_data``, a ULog's information messages.

    Other logs, and logs whose metadata cannot be read (their task says why), have none.
    """
    try:
        if is_bag_dir(path):
            import yaml

            with open(path / 'metadata.yaml', encoding='utf-8') as handle:
                doc = yaml.safe_load(handle)
            info = doc.get('rosbag2_bagfile_information', {}) if isinstance(doc, dict) else {}
            custom = info.get('custom_data') if isinstance(info, dict) else None
            return {str(k): str(v) for k, v in (custom or {}).items()}
        if path.suffix.lower() == '.ulg':
            from pyulog import ULog

            return {str(k): str(v) for k, v in ULog(
                str(path), message_name_filter_list=[]).msg_info_dict.items()}
    except Exception:  # noqa: BLE001 - an unreadable log: its own task reports the error
        return {}
    return {}


def _pattern_regex(pattern: str) -> str:
    """Translate a path pattern (``{vehicle}``, ``**``, ``*``, ``?``) into a regex."""
    out = []
    i = 0
    while i < len(pattern):
        if pattern.startswith('{vehicle}', i):
            out.append(r'(?P<vehicle>[^/]+)')
            i += len('{vehicle}')
        elif pattern.startswith('**/', i):
            out.append(r'(?:[^/]+/)*')
            i += 3
        elif pattern.startswith('**', i):
            out.append(r'.*')
            i += 2
        elif pattern[i] == '*':
            out.append(r'[^/]*')
            i += 1
        elif pattern[i] == '?':
            out.append(r'[^/]')
            i += 1
        else:
            out.append(re.escape(pattern[i]))
            i += 1
    return ''.join(out)


def discover_logs(sources: Sequence[str], rule: Optional[VehicleRule] = None) -> list[Log]:
    """Return the logs of ``sources`` with their vehicles (``rule``) and content hashes."""
    rule = rule if rule is not None else VehicleRule()
    return [Log(str(path), rule.from_path(path), content_hash(path))
            for path in expand_sources(sources)]
