"""The orbit scenario's streams: serialized messages (live or from a bag) to one data set.

The same function (:func:`orbit_data`) turns what a session's collector took off the wire
and what a bag of that session holds into :class:`~magcal_node.calibration.operation.orbit.
OrbitData`, so an offline fit of the bag is the live fit (same bytes, same arrays). At
the fluxgate's stamps:

- the Overhauser and the star camera: the message of the same stamp (they are sampled with
  the fluxgate; a reading without both is left out and counted);
- the field model (every 10 readings): a cubic spline through its samples, per component;
- the magnetorquer currents (sent on change): the latest message at or before the stamp;
- the temperatures (every 10 readings): linear interpolation.
"""

from __future__ import annotations

import dataclasses
import os
import pathlib
from typing import Mapping, Sequence

import numpy as np
from numpy.typing import NDArray

from ..calibration.operation.orbit import OrbitData
from .bag_types import decode_magnetic_field, decode_stamped, magcal_typestore
from .errors import BagError

MAG, SCALAR, CAMERA, MODEL, CURRENT = ('/magnetic_field', '/scalar_field',
                                       '/star_camera/attitude', '/orbit/field_model',
                                       '/magnetorquer/current')
TEMP_SENSOR, TEMP_ELECTRONICS = '/temperature/sensor', '/temperature/electronics'
#: Topic -> message type of an orbit session.
ORBIT_TOPICS = {
    MAG: 'sensor_msgs/msg/MagneticField',
    SCALAR: 'magcal_msgs/msg/ScalarField',
    CAMERA: 'geometry_msgs/msg/QuaternionStamped',
    MODEL: 'geometry_msgs/msg/Vector3Stamped',
    CURRENT: 'geometry_msgs/msg/Vector3Stamped',
    TEMP_SENSOR: 'sensor_msgs/msg/Temperature',
    TEMP_ELECTRONICS: 'sensor_msgs/msg/Temperature',
}
#: The channel names of the magnetorquer currents (the couplings' names use them).
CHANNELS = ('mtq_x', 'mtq_y', 'mtq_z')


class OrbitStreamError(BagError):
    """Orbit streams that do not make a data set (a topic missing, readings not covered)."""


@dataclasses.dataclass
class Stream:
    """A decoded stamped stream: stamps [ns] (sorted) and values (n, k)."""

    stamp_ns: NDArray[np.int64]
    values: NDArray[np.float64]


def decode(topic: str, raws: Sequence[bytes], typestore=None) -> Stream:
    """Decode the serialized messages of an orbit topic, sorted by stamp."""
    if topic == MAG:
        sec, nsec, values, _ = decode_magnetic_field(raws, typestore)
    else:
        width, ref = {
            SCALAR: (2, lambda m: (m.field, m.variance)),
            CAMERA: (4, lambda m: (m.quaternion.x, m.quaternion.y, m.quaternion.z,
                                   m.quaternion.w)),
            MODEL: (3, lambda m: (m.vector.x, m.vector.y, m.vector.z)),
            CURRENT: (3, lambda m: (m.vector.x, m.vector.y, m.vector.z)),
            TEMP_SENSOR: (2, lambda m: (m.temperature, m.variance)),
            TEMP_ELECTRONICS: (2, lambda m: (m.temperature, m.variance)),
        }[topic]
        sec, nsec, values, _ = decode_stamped(raws, width, ORBIT_TOPICS[topic], ref,
                                              typestore)
    stamp = sec * 1_000_000_000 + nsec
    order = np.argsort(stamp, kind='stable')
    return Stream(stamp[order], np.asarray(values)[order])


def _same_stamps(name: str, stream: Stream, stamps: NDArray[np.int64]):
    """Return the index into ``stream`` of each stamp, -1 where it has none."""
    pos = np.clip(np.searchsorted(stream.stamp_ns, stamps), 0, max(len(stream.stamp_ns) - 1, 0))
    found = stream.stamp_ns[pos] == stamps if len(stream.stamp_ns) else np.zeros(len(stamps),
                                                                                 bool)
    return np.where(found, pos, -1)


def orbit_data(raws: Mapping[str, Sequence[bytes]], typestore=None
               ) -> tuple[OrbitData, dict[str, int]]:
    """Return the data set of an orbit session's serialized streams, and the counts.

    ``raws`` maps each topic of :data:`ORBIT_TOPICS` to its messages' CDR bytes. The counts
    say how many messages each topic had and how many readings were left out (no Overhauser
    or camera message of their stamp). OrbitStreamError for a missing topic or readings the
    slow streams do not cover.
    """
    from scipy.interpolate import CubicSpline

    typestore = typestore if typestore is not None else magcal_typestore()
    missing = [t for t in ORBIT_TOPICS if not raws.get(t)]
    if missing:
        raise OrbitStreamError(f'no messages on {", ".join(missing)}: not an orbit session')
    streams = {t: decode(t, raws[t], typestore) for t in ORBIT_TOPICS}
    mag = streams[MAG]
    stamps = mag.stamp_ns
    i_scalar = _same_stamps('scalar', streams[SCALAR], stamps)
    i_camera = _same_stamps('camera', streams[CAMERA], stamps)
    keep = (i_scalar >= 0) & (i_camera >= 0)
    for topic in (MODEL, TEMP_SENSOR, TEMP_ELECTRONICS, CURRENT):
        s = streams[topic].stamp_ns
        keep &= stamps >= s[0]
        if topic != CURRENT:
            keep &= stamps <= s[-1]
    counts = {t: len(raws[t]) for t in ORBIT_TOPICS}
    counts['readings_left_out'] = int(np.count_nonzero(~keep))
    if np.count_nonzero(keep) < 100:
        raise OrbitStreamError(f'only {int(np.count_nonzero(keep))} readings have every stream '
                               'around them (Overhauser and camera of the same stamp, field '
                               'model, temperatures and currents before and after)')
    stamps = stamps[keep]
    base = int(stamps[0])

    def seconds(ns):
        return (np.asarray(ns, dtype=np.int64) - base) * 1e-9 + base * 1e-9

    t = seconds(stamps)
    model = streams[MODEL]
    spline = CubicSpline(seconds(model.stamp_ns), model.values, axis=0)
    current = streams[CURRENT]
    i_current = np.searchsorted(current.stamp_ns, stamps, side='right') - 1
    temps = [np.interp(t, seconds(streams[topic].stamp_ns), streams[topic].values[:, 0])
             for topic in (TEMP_SENSOR, TEMP_ELECTRONICS)]
    data = OrbitData(t, mag.values[keep], streams[SCALAR].values[i_scalar[keep], 0],
                     streams[CAMERA].values[i_camera[keep]], spline(t), temps[0], temps[1],
                     current.values[i_current], CHANNELS)
    return data, counts


def read_orbit_messages(path: str | os.PathLike) -> tuple[list[tuple[str, bytes]], object]:
    """Return an orbit bag's messages ``(topic, CDR bytes)`` in recorded order, and its types."""
    from .bags import _open_reader, check_bag_path
    from .bag_types import typestore_from_connections

    bag = check_bag_path(pathlib.Path(path))
    reader = _open_reader(bag)
    try:
        connections = [c for c in reader.connections if c.topic in ORBIT_TOPICS]
        typestore = typestore_from_connections(reader.connections, str(bag)) \
            if connections else magcal_typestore()
        messages = [(conn.topic, bytes(data))
                    for conn, _, data in reader.messages(connections=connections)]
    finally:
        reader.close()
    return messages, typestore


def read_orbit_bag(path: str | os.PathLike) -> tuple[OrbitData, dict[str, int]]:
    """Return the data set (and counts) of an orbit session's bag (BagError, one line)."""
    messages, typestore = read_orbit_messages(path)
    raws: dict[str, list[bytes]] = {t: [] for t in ORBIT_TOPICS}
    for topic, data in messages:
        raws[topic].append(data)
    return orbit_data(raws, typestore)


def is_orbit_bag(path: str | os.PathLike) -> bool:
    """Return True for a bag of an orbit session (its star camera, field model and scalar).

    Only a directory or a regular file is opened (a FIFO would block); a path that is no
    readable bag is not one (its reader says why).
    """
    from .bags import bag_topics, looks_like_bag
    from .errors import SourceError

    if not looks_like_bag(path) or not (os.path.isdir(path) or os.path.isfile(path)):
        return False
    try:
        topics = bag_topics(path)
    except SourceError:
        return False
    return all(topics.get(t) == ORBIT_TOPICS[t] for t in (MAG, SCALAR, CAMERA, MODEL))
