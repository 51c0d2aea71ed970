"""The message types of a calibration bag: names, the typestores that decode them, fast CDR.

:func:`magcal_typestore` registers ``magcal_msgs`` from its ``.msg`` text (for writing);
:func:`typestore_from_connections` builds a reader's typestore from the definitions a bag
embeds. ``sensor_msgs/MagneticField`` and ``sensor_msgs/Temperature`` are decoded with a
vectorized numpy view of their CDR bytes (:func:`decode_stamped`), checked against the
rosbags deserializer, which stays the reference and the fallback for any message the fast
path does not recognise. Stamps in integer nanoseconds or (sec, nanosec), fields in tesla,
temperatures in degrees Celsius.
"""

from __future__ import annotations

import pathlib
from types import SimpleNamespace
from typing import Callable, Optional, Sequence

import numpy as np
from numpy.typing import NDArray

from .errors import BagError, CorruptBagError, MissingDefinitionError

MAGNETIC_FIELD = 'sensor_msgs/msg/MagneticField'
FIELD_COMMAND = 'magcal_msgs/msg/FieldCommand'
TEMPERATURE = 'sensor_msgs/msg/Temperature'
SCALAR_FIELD = 'magcal_msgs/msg/ScalarField'
CALIBRATION = 'magcal_msgs/msg/Calibration'
CALIBRATION_STATUS = 'magcal_msgs/msg/CalibrationStatus'

#: The interface package whose definitions are registered from its ``.msg`` text.
MSG_PACKAGE = 'magcal_msgs'

#: CDR encapsulation header of little-endian plain CDR (what rmw_fastrtps writes).
_CDR_LE = (0, 1)

# -- type store ------------------------------------------------------------------------------


def msg_dir() -> pathlib.Path:
    """Return the directory of the ``magcal_msgs`` ``.msg`` files (installed, else source)."""
    try:
        from ament_index_python.packages import PackageNotFoundError, get_package_share_directory
    except ImportError:  # pragma: no cover - ament_index is part of every ROS environment
        pass
    else:
        try:
            installed = pathlib.Path(get_package_share_directory(MSG_PACKAGE)) / 'msg'
        except (PackageNotFoundError, ValueError, KeyError):
            installed = None
        if installed is not None and installed.is_dir():
            return installed
    source = pathlib.Path(__file__).resolve().parents[2] / MSG_PACKAGE / 'msg'
    if source.is_dir():
        return source
    raise BagError(f'cannot find the {MSG_PACKAGE} message definitions (run make build)')


def magcal_typestore():
    """Return a Jazzy typestore with ``magcal_msgs`` registered from its ``.msg`` text."""
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    typestore = get_typestore(Stores.ROS2_JAZZY)
    types: dict = {}
    for path in sorted(msg_dir().glob('*.msg')):
        types.update(get_types_from_msg(path.read_text(encoding='utf-8'),
                                        f'{MSG_PACKAGE}/msg/{path.stem}'))
    typestore.register(types)
    return typestore


def type_definition(typestore, msgtype: str) -> tuple[str, str]:
    """Return (ros2msg definition with its dependencies, RIHS01 type hash) of ``msgtype``."""
    msgdef, _ = typestore.generate_msgdef(msgtype, ros_version=2)
    return msgdef, typestore.hash_rihs01(msgtype)


def typestore_from_connections(connections, where: str):
    """Return a typestore of the definitions the bag embeds (standard types as fallback).

    A type of a non-standard package without an embedded definition raises
    MissingDefinitionError: the bag cannot be decoded without it.
    """
    from rosbags.interfaces import MessageDefinitionFormat
    from rosbags.typesys import Stores, get_types_from_idl, get_types_from_msg, get_typestore

    standard = get_typestore(Stores.ROS2_JAZZY)
    types: dict = {}
    missing = []
    for conn in connections:
        fmt = conn.msgdef.format
        try:
            if fmt == MessageDefinitionFormat.MSG and conn.msgdef.data.strip():
                types.update(get_types_from_msg(conn.msgdef.data, conn.msgtype))
            elif fmt == MessageDefinitionFormat.IDL and conn.msgdef.data.strip():
                sep = '=' * 80 + '\n'
                for part in conn.msgdef.data.split(sep):
                    if part.startswith('IDL: '):
                        part = part.split('\n', 1)[1]
                    if part.strip():
                        types.update(get_types_from_idl(part))
            elif conn.msgtype in standard.fielddefs:
                # A standard type without its definition: take Jazzy's.
                msgdef, _ = standard.generate_msgdef(conn.msgtype, ros_version=2)
                types.update(get_types_from_msg(msgdef, conn.msgtype))
            else:
                missing.append(f'{conn.msgtype} on {conn.topic}')
        except Exception as err:  # noqa: BLE001 - the parser raises several kinds
            raise CorruptBagError(f'{where}: the definition of {conn.msgtype} on {conn.topic} '
                                  f'does not parse: {err}') from err
    if missing:
        raise MissingDefinitionError(
            f'{where}: custom message types without embedded definitions: '
            f'{", ".join(sorted(set(missing)))} (the bag cannot be decoded without them)')
    # Only the types the bag uses: registering all of Jazzy's costs 0.1 s per bag.
    typestore = get_typestore(Stores.EMPTY)
    typestore.register(types)
    return typestore


# -- decoding --------------------------------------------------------------------------------


def stamp_ns(msg) -> int:
    """Return a stamped message's header stamp [ns]."""
    stamp = msg.header.stamp
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def decode_stamped(raws: Sequence[bytes], n_float64: int, msgtype: str,
                   reference: Callable[[object], Sequence[float]], typestore=None,
                   take: Optional[int] = None) -> tuple[NDArray, NDArray, NDArray, NDArray]:
    """Decode messages laid out as a std_msgs/Header then ``n_float64`` float64 values.

    Returns (sec, nanosec, values (n, take or n_float64), frame_ids): ``take`` keeps the
    first values only (an Imu's orientation of its 37). Little-endian CDR messages are
    read through a numpy view of their bytes, grouped by size (the layout depends on the
    length of ``frame_id`` only); any other message (big-endian, inconsistent lengths) goes
    through ``typestore.deserialize_cdr`` and ``reference(msg)``, the reference path.
    """
    n = len(raws)
    tail = 8 * n_float64
    kept = n_float64 if take is None else int(take)
    sec = np.zeros(n, dtype=np.int64)
    nanosec = np.zeros(n, dtype=np.int64)
    values = np.zeros((n, kept), dtype=np.float64)
    frame_ids = np.empty(n, dtype=object)
    sizes = np.fromiter(map(len, raws), dtype=np.int64, count=n)
    slow: list[int] = []
    for size in np.unique(sizes).tolist():
        index = np.flatnonzero(sizes == size)
        if size < 16 + 1 + tail:
            slow.extend(index.tolist())
            continue
        block = np.frombuffer(b''.join([raws[i] for i in index.tolist()]),
                              dtype=np.uint8).reshape(len(index), size)
        length = np.ascontiguousarray(block[:, 12:16]).view('<u4')[:, 0].astype(np.int64)
        offset = 4 + ((12 + length + 7) // 8) * 8
        good = ((block[:, 0] == _CDR_LE[0]) & (block[:, 1] == _CDR_LE[1]) & (length >= 1)
                & (offset == size - tail))
        if not np.all(good):
            slow.extend(index[~good].tolist())
            index, block, length = index[good], block[good], length[good]
            if not len(index):
                continue
        off = size - tail
        sec[index] = np.ascontiguousarray(block[:, 4:8]).view('<i4')[:, 0]
        nanosec[index] = np.ascontiguousarray(block[:, 8:12]).view('<u4')[:, 0]
        values[index] = np.ascontiguousarray(block[:, off:off + 8 * kept]).view('<f8')
        for length_value in np.unique(length).tolist():
            rows = np.flatnonzero(length == length_value)
            if length_value == 1:
                frame_ids[index[rows]] = ''
                continue
            text = np.ascontiguousarray(block[rows, 16:16 + length_value - 1])
            keys = text.view(np.dtype((np.void, length_value - 1))).ravel()
            unique, inverse = np.unique(keys, return_inverse=True)
            names = [bytes(u).decode('utf-8', errors='replace') for u in unique]
            frame_ids[index[rows]] = np.array(names, dtype=object)[inverse.ravel()]
    if slow:
        if typestore is None:
            from rosbags.typesys import Stores, get_typestore
            typestore = get_typestore(Stores.ROS2_JAZZY)
        for i in slow:
            msg = typestore.deserialize_cdr(raws[i], msgtype)
            sec[i] = msg.header.stamp.sec
            nanosec[i] = msg.header.stamp.nanosec
            values[i] = tuple(reference(msg))[:kept]
            frame_ids[i] = msg.header.frame_id
    return sec, nanosec, values, frame_ids


def decode_magnetic_field(raws: Sequence[bytes], typestore=None
                          ) -> tuple[NDArray, NDArray, NDArray, NDArray]:
    """Decode serialized sensor_msgs/MagneticField: (sec, nanosec, field (n, 3), frame_ids)."""
    sec, nanosec, values, frame_ids = decode_stamped(
        raws, 12, MAGNETIC_FIELD, lambda m: (m.magnetic_field.x, m.magnetic_field.y,
                                             m.magnetic_field.z,
                                             *m.magnetic_field_covariance), typestore)
    return sec, nanosec, np.ascontiguousarray(values[:, :3]), frame_ids


def decode_temperatures(raws: Sequence[bytes], typestore=None) -> list:
    """Decode serialized sensor_msgs/Temperature into light objects with the message's fields.

    Each has ``header.stamp.sec``, ``header.stamp.nanosec``, ``header.frame_id``,
    ``temperature`` [degC] and ``variance``, as the deserialized message has.
    """
    sec, nanosec, values, frame_ids = decode_stamped(
        raws, 2, TEMPERATURE, lambda m: (m.temperature, m.variance), typestore)
    out = []
    for s, ns, (celsius, variance), frame in zip(sec.tolist(), nanosec.tolist(),
                                                 values.tolist(), frame_ids.tolist()):
        header = SimpleNamespace(stamp=SimpleNamespace(sec=s, nanosec=ns), frame_id=frame)
        out.append(SimpleNamespace(header=header, temperature=celsius, variance=variance))
    return out
