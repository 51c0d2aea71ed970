"""Read and write rosbag2 bags of calibration sessions with the pure-Python ``rosbags`` library.

No rclpy here: the offline fit of a bag (``magcal fit BAG``) runs without a ROS installation,
and a bag written by :class:`BagWriter` can be decoded by a reader that has no ``magcal_msgs``
installed, because the message definitions of every recorded type travel in the bag (MCAP
schemas, or the ``message_definition`` column of sqlite3 bags).

Bags are what Jazzy's rosbag2 writes: a directory with ``metadata.yaml`` (version 9) and one
storage file, MCAP (default) or sqlite3. A single ``.mcap`` or ``.db3`` file is read too.

Reading a recording (:func:`read_recording`) discovers the topics by type: one
``sensor_msgs/MagneticField`` input (topics ending in ``/calibrated`` are the node's corrected
output and are ignored), the ``magcal_msgs/FieldCommand`` coil steps, the
``sensor_msgs/Temperature`` topics ending in ``sensor`` / ``electronics``, and any
``magcal_msgs/Calibration`` results. MagneticField messages are decoded with a vectorized
numpy view of their CDR bytes (:func:`~.bag_types.decode_magnetic_field`, with the types and
typestores in :mod:`.bag_types`), checked against the rosbags
deserializer, which stays the reference and the fallback for any message the fast path does
not recognise. :func:`feed_accumulator` then gives the messages to a
:class:`~magcal_node.ingest.accumulator.StepAccumulator` in header-stamp order exactly as the
calibration node's callbacks do, so the offline fit and the node share one code path.

Units: stamps in integer nanoseconds (``*_ns``) or seconds, fields in tesla, temperatures in
degrees Celsius.
"""

from __future__ import annotations

import dataclasses
import os
import pathlib
import shutil
import tempfile
from typing import Iterable, Iterator, Optional

import numpy as np
from numpy.typing import NDArray

from .accumulator import StepAccumulator
from .bag_types import (
    CALIBRATION, decode_magnetic_field, decode_temperatures, FIELD_COMMAND, MAGNETIC_FIELD,
    magcal_typestore, SCALAR_FIELD, stamp_ns, TEMPERATURE, type_definition,
    typestore_from_connections)
from .bag_types import CALIBRATION_STATUS  # noqa: F401 - named with the other bag types
from .errors import BagError, CorruptBagError, NotABagError, TopicError
from .messages import field_command_event, stamp_to_seconds

#: Types ``magcal record`` records by default (discovered on the graph by type).
RECORDED_TYPES = (MAGNETIC_FIELD, FIELD_COMMAND, TEMPERATURE, SCALAR_FIELD, CALIBRATION)

#: Suffix of the calibration node's corrected output (a MagneticField topic that is no input).
CALIBRATED_SUFFIX = '/calibrated'

STORAGES = ('mcap', 'sqlite3')
STORAGE_SUFFIX = {'mcap': '.mcap', 'sqlite3': '.db3'}
_MAGIC = {'.mcap': b'\x89MCAP0\r\n', '.db3': b'SQLite format 3\x00'}


# -- paths -----------------------------------------------------------------------------------


def looks_like_bag(path: str | os.PathLike) -> bool:
    """Whether ``path`` names a bag by its form: a directory with metadata.yaml, .mcap, .db3."""
    path = pathlib.Path(path)
    if path.suffix.lower() in STORAGE_SUFFIX.values():
        return True
    return path.is_dir() and (path / 'metadata.yaml').is_file()


def check_bag_path(path: str | os.PathLike) -> pathlib.Path:
    """Return ``path`` if it has the form of a readable bag, else raise NotABagError."""
    path = pathlib.Path(path)
    if not path.exists():
        raise NotABagError(f'{path}: no such bag (expected a bag directory, .mcap or .db3)')
    if path.is_dir():
        if not (path / 'metadata.yaml').is_file():
            raise NotABagError(f'{path}: not a rosbag2 bag (a directory without metadata.yaml)')
        return path
    suffix = path.suffix.lower()
    if suffix not in _MAGIC:
        raise NotABagError(f'{path}: not a rosbag2 bag (expected a bag directory, .mcap or '
                           '.db3)')
    try:
        with open(path, 'rb') as handle:
            head = handle.read(len(_MAGIC[suffix]))
    except OSError as err:
        raise NotABagError(f'{path}: cannot read: {err.strerror}') from err
    if not head:
        raise CorruptBagError(f'{path}: is empty (0 bytes)')
    if head != _MAGIC[suffix]:
        kind = 'MCAP' if suffix == '.mcap' else 'sqlite3'
        raise CorruptBagError(f'{path}: not an {kind} file (wrong magic bytes)')
    return path


# -- reading ---------------------------------------------------------------------------------


@dataclasses.dataclass
class Readings:
    """Decoded sensor_msgs/MagneticField messages of one topic, in bag order.

    ``sec``/``nanosec`` are the header stamps, ``field`` the (n, 3) raw field [T],
    ``frame_ids`` one string per message (an object array), ``log_ns`` the bag's receive
    timestamps [ns] and ``raw`` the serialized messages (for replay).
    """

    sec: NDArray[np.int64]
    nanosec: NDArray[np.int64]
    field: NDArray[np.float64]
    frame_ids: NDArray[np.object_]
    log_ns: NDArray[np.int64]
    raw: list[bytes] = dataclasses.field(default_factory=list, repr=False)

    def __len__(self) -> int:
        """Return the number of readings."""
        return len(self.sec)

    @property
    def stamp_ns(self) -> NDArray[np.int64]:
        """Return the header stamps [ns]."""
        return self.sec * 1_000_000_000 + self.nanosec

    @property
    def stamp_s(self) -> NDArray[np.float64]:
        """Return the header stamps [s], computed as the node does (sec + nanosec * 1e-9)."""
        return self.sec.astype(np.float64) + self.nanosec.astype(np.float64) * 1e-9


@dataclasses.dataclass
class Message:
    """One deserialized message of a low-rate topic, with its header stamp and log time [ns]."""

    topic: str
    msgtype: str
    stamp_ns: int
    log_ns: int
    msg: object
    data: bytes = dataclasses.field(default=b'', repr=False)


@dataclasses.dataclass
class Recording:
    """A recording: what a bag holds of a calibration session (see :func:`read_recording`)."""

    path: pathlib.Path
    magnetic_topic: str
    readings: Readings
    commands: list[Message]
    temperatures: dict[str, list[Message]]
    calibrations: list[Message]
    topics: dict[str, str]
    message_count: int
    #: ScalarField messages of the absolute scalar reference (an Ørsted session), if any.
    scalars: list[Message] = dataclasses.field(default_factory=list)

    @property
    def reference(self) -> str:
        """``'scalar'`` when the bag holds a scalar reference, else ``'vector'`` (the coil)."""
        return 'scalar' if self.scalars else 'vector'

    def ordered(self) -> Iterator[tuple[str, object]]:
        """Yield ('reading', index), or ('command'|'scalar'|'sensor'|'electronics', Message).

        In header-stamp order; ties keep bag (receive) order.
        """
        kinds: list[tuple[str, object]] = []
        stamps: list[int] = []
        logs: list[int] = []
        for which, messages in (('command', self.commands), ('scalar', self.scalars),
                                *((k, v) for k, v in self.temperatures.items())):
            for message in messages:
                kinds.append((which, message))
                stamps.append(message.stamp_ns)
                logs.append(message.log_ns)
        n_read = len(self.readings)
        all_stamps = np.concatenate([self.readings.stamp_ns,
                                     np.array(stamps, dtype=np.int64)])
        all_logs = np.concatenate([self.readings.log_ns, np.array(logs, dtype=np.int64)])
        order = np.lexsort((np.arange(len(all_stamps)), all_logs, all_stamps))
        for index in order.tolist():
            if index < n_read:
                yield 'reading', index
            else:
                yield kinds[index - n_read]


def _select_magnetic_topic(topics: dict[str, str], topic: Optional[str], where: str) -> str:
    candidates = sorted(name for name, msgtype in topics.items()
                        if msgtype == MAGNETIC_FIELD and not name.endswith(CALIBRATED_SUFFIX))
    if topic is not None:
        if topics.get(topic) == MAGNETIC_FIELD:
            return topic
        listed = ', '.join(candidates) or 'none'
        if topic in topics:
            raise TopicError(f'{where}: topic {topic} is {topics[topic]}, not '
                             f'{MAGNETIC_FIELD} (MagneticField topics: {listed})')
        raise TopicError(f'{where}: no topic {topic} in the bag (MagneticField topics: '
                         f'{listed})')
    if not candidates:
        found = ', '.join(f'{n} ({t})' for n, t in sorted(topics.items())) or 'no topics'
        raise TopicError(f'{where}: no {MAGNETIC_FIELD} topic in the bag (it has {found})')
    if len(candidates) > 1:
        raise TopicError(f'{where}: several magnetometers in the bag: {", ".join(candidates)}; '
                         'pick one with --topic')
    return candidates[0]


def _temperature_role(topic: str) -> Optional[str]:
    last = topic.rstrip('/').rsplit('/', 1)[-1]
    return last if last in ('sensor', 'electronics') else None


def _storage_file(path: pathlib.Path) -> Optional[pathlib.Path]:
    """Return the single uncompressed MCAP file of bag directory ``path``, if it has one.

    Reading it directly skips rosbags' YAML parser (a tenth of a second per bag); anything
    else (sqlite3, several files, compression, an unreadable metadata.yaml) returns None and
    goes through rosbags' directory reader, which reports the problem.
    """
    import yaml

    try:
        text = (path / 'metadata.yaml').read_text(encoding='utf-8')
        info = yaml.load(text, Loader=getattr(yaml, 'CSafeLoader', yaml.SafeLoader))
        info = info['rosbag2_bagfile_information']
        files = info['relative_file_paths']
        if (info['storage_identifier'] != 'mcap' or len(files) != 1 or info['version'] > 9
                or info.get('compression_mode') or info.get('compression_format')):
            return None
        storage = path / files[0]
    except (OSError, UnicodeDecodeError, yaml.YAMLError, KeyError, TypeError):
        return None
    return storage if storage.suffix == '.mcap' and storage.is_file() else None


def open_magnetic(path: str | os.PathLike, topic: Optional[str]):
    """Open a bag and choose its MagneticField topic (``topic``, or its only one).

    Returns ``(where, reader, connections, topics, magnetic)``: the caller closes the reader.
    Raises NotABagError, CorruptBagError or TopicError (an empty bag, a topic not there or
    not MagneticField, several candidates) with a one-line message, the reader closed.
    """
    path = check_bag_path(path)
    where = str(path)
    reader = _open_reader(path)
    try:
        connections = list(reader.connections)
        topics = {conn.topic: conn.msgtype for conn in connections}
        if not connections or reader.message_count == 0:
            raise TopicError(f'{where}: the bag is empty (no messages)')
        magnetic = _select_magnetic_topic(topics, topic, where)
    except BaseException:
        reader.close()
        raise
    return where, reader, connections, topics, magnetic


def _open_reader(path: pathlib.Path):
    """Return an open rosbags Reader of ``path`` (errors as CorruptBagError)."""
    from rosbags.rosbag2 import Reader

    target = (_storage_file(path) if path.is_dir() else None) or path
    try:
        reader = Reader(target)
        reader.open()
    except Exception as err:  # noqa: BLE001 - rosbags, yaml, sqlite and struct all raise
        raise CorruptBagError(f'{path}: cannot open the bag, it is truncated or corrupted '
                              f'({_reason(err)})') from err
    return reader


def _reason(err: BaseException) -> str:
    text = str(err).strip().splitlines()
    return f'{type(err).__name__}: {text[0]}' if text else type(err).__name__


def bag_topics(path: str | os.PathLike) -> dict[str, str]:
    """Return {topic: message type} of the bag at ``path``."""
    path = check_bag_path(path)
    reader = _open_reader(path)
    try:
        return {conn.topic: conn.msgtype for conn in reader.connections}
    finally:
        reader.close()


def read_recording(path: str | os.PathLike, topic: Optional[str] = None) -> Recording:
    """Read the recording a bag holds (``topic``: its MagneticField input).

    Raises NotABagError, CorruptBagError, MissingDefinitionError or TopicError with a
    one-line message; never modifies the bag.
    """
    where, reader, connections, topics, magnetic = open_magnetic(path, topic)
    try:
        if FIELD_COMMAND not in topics.values():
            raise TopicError(f'{where}: no {FIELD_COMMAND} topic in the bag: the coil steps '
                             'are needed to pair readings with reference fields')
        wanted = [c for c in connections
                  if c.topic == magnetic or c.msgtype in (FIELD_COMMAND, CALIBRATION, SCALAR_FIELD)
                  or (c.msgtype == TEMPERATURE and _temperature_role(c.topic))]
        typestore = typestore_from_connections(wanted, where)
        raws: list[bytes] = []
        logs: list[int] = []
        others: list[tuple[object, int, bytes]] = []
        count = 0
        per_connection: dict[int, int] = {}
        try:
            for conn, log_ns, data in reader.messages(connections=wanted):
                count += 1
                per_connection[conn.id] = per_connection.get(conn.id, 0) + 1
                if conn.topic == magnetic:
                    raws.append(data)
                    logs.append(log_ns)
                else:
                    others.append((conn, log_ns, data))
        except Exception as err:  # noqa: BLE001 - truncated chunks raise several kinds
            raise CorruptBagError(f'{where}: the storage is truncated or corrupted: message '
                                  f'{count + 1} does not read ({_reason(err)})') from err
        # rosbags' MCAP writer stores no chunk checksums: a damaged chunk shows as messages
        # that the bag's index (metadata.yaml or the MCAP summary) counts but that do not read.
        for conn in wanted:
            got = per_connection.get(conn.id, 0)
            if conn.msgcount and got != conn.msgcount:
                raise CorruptBagError(f'{where}: {conn.topic} has {conn.msgcount} messages by '
                                      f'its index but {got} could be read: the storage '
                                      'is truncated or corrupted')
        try:
            sec, nanosec, field, frame_ids = decode_magnetic_field(raws, typestore)
            commands: list[Message] = []
            temperatures: dict[str, list[Message]] = {'sensor': [], 'electronics': []}
            calibrations: list[Message] = []
            scalars: list[Message] = []
            for which in temperatures:
                temps = [o for o in others
                         if o[0].msgtype == TEMPERATURE and _temperature_role(o[0].topic) == which]
                decoded = decode_temperatures([o[2] for o in temps], typestore)
                temperatures[which] = [
                    Message(conn.topic, conn.msgtype, stamp_ns(msg), log_ns, msg, data)
                    for (conn, log_ns, data), msg in zip(temps, decoded)]
            for conn, log_ns, data in others:
                if conn.msgtype == TEMPERATURE:
                    continue
                msg = typestore.deserialize_cdr(data, conn.msgtype)
                message = Message(conn.topic, conn.msgtype, stamp_ns(msg), log_ns, msg, data)
                if conn.msgtype == FIELD_COMMAND:
                    commands.append(message)
                elif conn.msgtype == SCALAR_FIELD:
                    scalars.append(message)
                else:
                    calibrations.append(message)
        except BagError:
            raise
        except Exception as err:  # noqa: BLE001 - a corrupted payload raises several kinds
            raise CorruptBagError(f'{where}: a message does not decode: {_reason(err)}'
                                  ) from err
        if not raws:
            raise TopicError(f'{where}: topic {magnetic} has no messages')
        if not commands:
            raise TopicError(f'{where}: the {FIELD_COMMAND} topic has no messages')
        return Recording(path=path, magnetic_topic=magnetic,
                         readings=Readings(sec, nanosec, field, frame_ids,
                                           np.array(logs, dtype=np.int64), raws),
                         commands=commands, temperatures=temperatures,
                         calibrations=calibrations, topics=topics,
                         message_count=int(reader.message_count), scalars=scalars)
    finally:
        reader.close()


class RecordingFeeder:
    """Give a recording's messages to a StepAccumulator one at a time, as the node's callbacks do.

    For a FieldCommand ``add_command(field_command_event(msg))``; for a MagneticField
    ``add_reading(stamp, raw, frame_id)``; for a temperature
    ``add_temperature(which, stamp, celsius)``; for a ScalarField
    ``add_scalar(stamp, T, variance)``. The replay feeds its shadow accumulator through this
    too, so offline fit, replay and node share one path.
    """

    def __init__(self, recording: Recording, accumulator: StepAccumulator) -> None:
        """Feed ``accumulator`` from ``recording``."""
        self._command_event = field_command_event
        self._seconds = stamp_to_seconds
        self.accumulator = accumulator
        self._stamps = recording.readings.stamp_s.tolist()
        self._field = recording.readings.field
        self._frame_ids = recording.readings.frame_ids

    def __call__(self, kind: str, item) -> None:
        """Take one item of :meth:`Recording.ordered`."""
        accumulator = self.accumulator
        if kind == 'reading':
            accumulator.add_reading(self._stamps[item], self._field[item],
                                    self._frame_ids[item])
        elif kind == 'command':
            accumulator.add_command(self._command_event(item.msg))
        elif kind == 'scalar':
            accumulator.add_scalar(self._seconds(item.msg.header.stamp), item.msg.field,
                                   item.msg.variance)
        else:
            accumulator.add_temperature(kind, self._seconds(item.msg.header.stamp),
                                        item.msg.temperature)


def feed_accumulator(recording: Recording, accumulator: StepAccumulator) -> StepAccumulator:
    """Give every message of the recording to ``accumulator`` in header-stamp order."""
    feed = RecordingFeeder(recording, accumulator)
    for kind, item in recording.ordered():
        feed(kind, item)
    return accumulator


def recording_accumulator(recording: Recording, **options) -> StepAccumulator:
    """Return a StepAccumulator (node defaults, or ``options``) fed with the recording."""
    return feed_accumulator(recording, StepAccumulator(**options))


# -- writing ---------------------------------------------------------------------------------


class BagWriter:
    """Write a rosbag2 bag (metadata version 9) under a temporary name; rename when closed.

    The bag is written to ``.<name>.partial-XXXX/<name>`` next to ``path`` and moved to
    ``path`` by :meth:`close`, so the final name never holds a half-written bag: a recording
    that crashes leaves only the hidden partial directory. (Jazzy's rosbag2 writes in place and
    leaves a bag that ``ros2 bag reindex`` must repair.) Message definitions of every type are
    embedded from ``typestore`` (default: Jazzy plus ``magcal_msgs``).
    """

    def __init__(self, path: str | os.PathLike, storage: str = 'mcap', typestore=None) -> None:
        """Open a new bag at ``path`` ('mcap' or 'sqlite3'); refuse an existing path."""
        from rosbags.rosbag2 import StoragePlugin, Writer

        if storage not in STORAGES:
            raise BagError(f'unknown storage {storage!r}: use one of {", ".join(STORAGES)}')
        self.path = pathlib.Path(path)
        if self.path.exists() or self.path.is_symlink():
            raise BagError(f'{self.path}: exists already (a bag is never overwritten)')
        parent = self.path.resolve().parent
        if not parent.is_dir():
            raise BagError(f'{self.path}: directory {parent} does not exist')
        self.typestore = typestore if typestore is not None else magcal_typestore()
        self._tmpdir = pathlib.Path(tempfile.mkdtemp(prefix=f'.{self.path.name}.partial-',
                                                     dir=parent))
        plugin = StoragePlugin.MCAP if storage == 'mcap' else StoragePlugin.SQLITE3
        self._writer = Writer(self._tmpdir / self.path.name, version=9, storage_plugin=plugin)
        self._connections: dict[str, object] = {}
        self.counts: dict[str, int] = {}
        try:
            self._writer.open()
        except Exception as err:
            shutil.rmtree(self._tmpdir, ignore_errors=True)
            raise BagError(f'{self.path}: cannot create the bag: {_reason(err)}') from err

    def add_topic(self, topic: str, msgtype: str, qos: Iterable = ()) -> None:
        """Declare ``topic`` of ``msgtype`` with the publishers' offered QoS (rosbags Qos)."""
        if topic in self._connections:
            return
        try:
            msgdef, digest = type_definition(self.typestore, msgtype)
        except Exception as err:  # noqa: BLE001 - unknown type
            raise BagError(f'{self.path}: no definition of {msgtype} for {topic}: '
                           f'{_reason(err)}') from err
        self._connections[topic] = self._writer.add_connection(
            topic, msgtype, msgdef=msgdef, rihs01=digest, offered_qos_profiles=list(qos))
        self.counts[topic] = 0

    def write(self, topic: str, log_ns: int, data: bytes) -> None:
        """Write one serialized (CDR) message of ``topic`` received at ``log_ns`` [ns]."""
        self._writer.write(self._connections[topic], int(log_ns), data)
        self.counts[topic] += 1

    @property
    def topics(self) -> list[str]:
        """Return the topics declared so far."""
        return list(self._connections)

    def close(self) -> pathlib.Path:
        """Finish the bag (index, metadata.yaml) and move it to its final name."""
        try:
            self._writer.close()
            os.replace(self._tmpdir / self.path.name, self.path)
        except Exception as err:
            raise BagError(f'{self.path}: cannot finish the bag: {_reason(err)}') from err
        finally:
            shutil.rmtree(self._tmpdir, ignore_errors=True)
        return self.path

    def abort(self) -> None:
        """Drop the partial bag."""
        try:
            self._writer.abort()
        finally:
            shutil.rmtree(self._tmpdir, ignore_errors=True)

    def __enter__(self) -> 'BagWriter':
        """Return the writer."""
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        """Close on success, abort on an exception."""
        if exc_type is None:
            self.close()
        else:
            self.abort()
