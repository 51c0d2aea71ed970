"""Synthetic vehicle logs (seeded) for the reader and fit-in-operation tests.

A vehicle tumbles through every attitude at a site (IGRF-14 at ``SITE`` on ``DATE``) while
its battery current varies; its magnetometer reads ``raw = A B_body + b + c I(t) + noise``
in the sensor frame (an FRD-like frame: ``A`` includes ``diag(1, -1, -1)`` from the FLU
body). The same flight is written as a PX4 ULog (through pyulog, on the template of
``bags/px4_ulog``), as an ArduPilot DataFlash log (its binary format written here: FMT, FMTU,
PARM, MAG with ArduPilot's corrections applied as AP_Compass applies them, ATT, BAT, GPS)
and as a rosbag2 bag (:func:`magcal_node.ingest.vehicle_bag.write_vehicle_bag`).
Units: T, s, A, deg, m.
"""

from __future__ import annotations

import dataclasses
import datetime
import os
import pathlib
import struct

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from magcal_node.field.geomagnetic import igrf_enu
from magcal_node.ingest.vehicle_log import T_ENU_NED, T_FRD_FLU

SITE = (47.3977, 8.5456, 488.0)
DATE = datetime.date(2024, 3, 18)
REPO = pathlib.Path(__file__).resolve().parents[3]
ULOG_TEMPLATE = REPO / 'bags' / 'px4_ulog' / 'sample_px4_events_cut.ulg'
ARDUPILOT_BIN = REPO / 'bags' / 'ardupilot_bin' / 'pymavlink_test.bin'


@dataclasses.dataclass
class Flight:
    """A simulated flight and its truth (see the module docstring)."""

    t_mag: np.ndarray
    raw: np.ndarray            # (N, 3) [T] sensor frame
    t_att: np.ndarray
    q_enu: np.ndarray          # (M, 4) xyzw ENU/FLU
    t_bat: np.ndarray
    current: np.ndarray        # (K,) [A]
    t_gps: np.ndarray
    matrix_a: np.ndarray       # A, body FLU -> sensor
    offset: np.ndarray         # b [T]
    coupling: np.ndarray       # c [T/A]
    t0: float


def flight(duration_s: float = 120.0, mag_hz: float = 10.0, att_hz: float = 25.0,
           bat_hz: float = 10.0, gps_hz: float = 5.0, noise_T: float = 30e-9,
           rng_seed: int = 7, t0: float = 1000.0) -> Flight:
    """Return a tumbling flight with a varying current (seeded)."""
    rng = np.random.default_rng(rng_seed)
    knots_t = np.arange(0.0, duration_s + 2.0, 2.0)
    knots = Rotation.random(len(knots_t), random_state=rng_seed)
    slerp = Slerp(knots_t, knots)
    t_att = np.arange(0.0, duration_s, 1.0 / att_hz)
    t_mag = np.arange(0.0, duration_s, 1.0 / mag_hz) + 0.013
    t_bat = np.arange(0.0, duration_s, 1.0 / bat_hz) + 0.005
    t_gps = np.arange(0.0, duration_s, 1.0 / gps_hz)
    current = 12.0 + 9.0 * np.sin(2 * np.pi * t_bat / 9.0) + 4.0 * (np.floor(t_bat / 15) % 2)
    field_world = igrf_enu(*SITE, DATE)[0]
    body = slerp(t_mag).inv().apply(field_world)
    soft = np.array([[1.03, 0.02, -0.01], [0.01, 0.97, 0.015], [-0.02, 0.01, 1.01]])
    matrix_a = soft @ T_FRD_FLU
    offset = np.array([4.0e-6, -2.5e-6, 6.0e-6])
    coupling = np.array([1.5e-7, -0.8e-7, 2.0e-7])
    at_mag = np.interp(t_mag, t_bat, current)
    raw = body @ matrix_a.T + offset + at_mag[:, None] * coupling
    raw += rng.normal(scale=noise_T, size=raw.shape)
    return Flight(t_mag + t0, raw, t_att + t0, slerp(t_att).as_quat(), t_bat + t0, current,
                  t_gps + t0, matrix_a, offset, coupling, t0)


def ned_frd(q_enu_xyzw: np.ndarray) -> Rotation:
    """Return the NED/FRD rotation of ENU/FLU quaternions (the inverse of the readers')."""
    enu = Rotation.from_quat(q_enu_xyzw)
    return Rotation.from_matrix(T_ENU_NED) * enu * Rotation.from_matrix(T_FRD_FLU)


# -- PX4 ULog --------------------------------------------------------------------------------


def _fill(dataset, n: int, values: dict) -> None:
    """Give every field of a pyulog data set ``n`` samples (the first value, or ``values``)."""
    for name, column in list(dataset.data.items()):
        dataset.data[name] = np.full(n, column[0], dtype=column.dtype)
    for name, column in values.items():
        dataset.data[name] = np.asarray(column).astype(dataset.data[name].dtype)


def write_ulog(path: str | os.PathLike, sim: Flight) -> pathlib.Path:
    """Write ``sim`` as a ULog on the template's formats (sensor_mag in gauss, q FRD->NED)."""
    from pyulog import ULog

    ulog = ULog(str(ULOG_TEMPLATE))
    us = (lambda t: np.round(t * 1e6).astype(np.uint64))
    wxyz = ned_frd(sim.q_enu).as_quat()[:, [3, 0, 1, 2]]
    for data in ulog.data_list:
        if data.name == 'sensor_mag':
            _fill(data, len(sim.t_mag), {'timestamp': us(sim.t_mag),
                                         'timestamp_sample': us(sim.t_mag),
                                         'x': sim.raw[:, 0] * 1e4, 'y': sim.raw[:, 1] * 1e4,
                                         'z': sim.raw[:, 2] * 1e4})
        elif data.name == 'vehicle_attitude':
            _fill(data, len(sim.t_att), {'timestamp': us(sim.t_att),
                                         'timestamp_sample': us(sim.t_att),
                                         **{f'q[{i}]': wxyz[:, i] for i in range(4)}})
        elif data.name == 'battery_status':
            _fill(data, len(sim.t_bat), {'timestamp': us(sim.t_bat), 'current_a': sim.current})
        elif data.name in ('vehicle_gps_position', 'sensor_gps'):
            n = len(sim.t_gps)
            _fill(data, n, {'timestamp': us(sim.t_gps), 'timestamp_sample': us(sim.t_gps),
                            'latitude_deg': np.full(n, SITE[0]),
                            'longitude_deg': np.full(n, SITE[1]),
                            'altitude_msl_m': np.full(n, SITE[2])})
    ulog.write_ulog(str(path))
    return pathlib.Path(path)


# -- ArduPilot DataFlash ---------------------------------------------------------------------

#: name -> (type id, DataFlash format, columns, unit ids ('#' marks the instance column)).
_FORMATS = {
    'PARM': (64, 'QNff', 'TimeUS,Name,Value,Default', '--------'),
    'MAG': (65, 'QBhhhhhhhhhBI', 'TimeUS,I,MagX,MagY,MagZ,OfsX,OfsY,OfsZ,MOX,MOY,MOZ,Health,S',
            's#-------------'),
    'ATT': (66, 'QffffffB', 'TimeUS,DesRoll,Roll,DesPitch,Pitch,DesYaw,Yaw,AEKF', 's-------'),
    'BAT': (67, 'QBff', 'TimeUS,Inst,Volt,Curr', 's#--'),
    'GPS': (68, 'QBBIHLLe', 'TimeUS,I,Status,GMS,GWk,Lat,Lng,Alt', 's#------'),
    'ESC': (70, 'QBf', 'TimeUS,Instance,Curr', 's#-'),
}
_STRUCT = {'Q': 'Q', 'B': 'B', 'h': 'h', 'I': 'I', 'f': 'f', 'H': 'H', 'L': 'i', 'e': 'i',
           'N': '16s', 'n': '4s', 'Z': '64s'}
_HEAD = b'\xa3\x95'
#: The type of the MSG records (written only when a log is given texts).
_MSG_TYPE = 71

#: The calibration the synthetic autopilot applies (milligauss, mG/A), its COMPASS_* values.
AP_PARAMS = {'COMPASS_OFS_X': -120.4, 'COMPASS_OFS_Y': 80.7, 'COMPASS_OFS_Z': -40.2,
             'COMPASS_DIA_X': 1.02, 'COMPASS_DIA_Y': 0.98, 'COMPASS_DIA_Z': 1.01,
             'COMPASS_ODI_X': 0.01, 'COMPASS_ODI_Y': -0.005, 'COMPASS_ODI_Z': 0.002,
             'COMPASS_SCALE': 1.05, 'COMPASS_MOTCT': 2.0, 'COMPASS_MOT_X': 3.0,
             'COMPASS_MOT_Y': -2.0, 'COMPASS_MOT_Z': 5.0, 'COMPASS_PRIO1_ID': 97539.0,
             'COMPASS_DEV_ID': 97539.0}


def _record(name: str, *values) -> bytes:
    type_id, fmt, _, _ = _FORMATS[name]
    return _HEAD + bytes([type_id]) + struct.pack('<' + ''.join(_STRUCT[c] for c in fmt),
                                                  *values)


def _fmt_record(type_id: int, name: str, fmt: str, columns: str) -> bytes:
    length = 3 + struct.calcsize('<' + ''.join(_STRUCT[c] for c in fmt))
    return _HEAD + b'\x80' + struct.pack('<BB4s16s64s', type_id, length, name.encode(),
                                         fmt.encode(), columns.encode())


def applied_field_mg(sim: Flight, params: dict = AP_PARAMS) -> tuple[np.ndarray, np.ndarray]:
    """Return (logged MagX..Z, logged motor offsets) [mG] as AP_Compass computes them.

    The current of the motor term is the BAT current last logged before the reading (the
    battery monitor's latest value): the flight's t_bat must start before t_mag.
    """
    raw_mg = sim.raw * 1e7
    ofs = np.array([params[f'COMPASS_OFS_{a}'] for a in 'XYZ'])
    dia = [params[f'COMPASS_DIA_{a}'] for a in 'XYZ']
    odi = [params[f'COMPASS_ODI_{a}'] for a in 'XYZ']
    matrix = np.array([[dia[0], odi[0], odi[1]], [odi[0], dia[1], odi[2]],
                       [odi[1], odi[2], dia[2]]]) * params['COMPASS_SCALE']
    mot = np.array([params[f'COMPASS_MOT_{a}'] for a in 'XYZ'])
    held = sim.current[np.searchsorted(sim.t_bat, sim.t_mag, side='right') - 1]
    motor = held[:, None] * mot  # the battery monitor's latest current, as AP_Compass
    logged = (raw_mg + ofs) @ matrix.T + motor
    return np.trunc(logged), np.trunc(motor)


def write_dataflash(path: str | os.PathLike, sim: Flight, params: dict = AP_PARAMS,
                    applied: dict | None = None,
                    messages: tuple[str, ...] = ('MAG', 'ATT', 'BAT', 'GPS'),
                    nan_attitude: tuple[int, ...] = (),
                    texts: tuple[tuple[float, str], ...] = ()) -> pathlib.Path:
    """Write ``sim`` as a DataFlash log (format of ArduPilot 4.x: MAG with an instance).

    ``params`` are logged as PARM; ``applied`` (default ``params``, with the names of the
    first compass) is the calibration the autopilot applied to the logged MAG; only the
    ``messages`` named are written (``ESC``, two instances, on request); ATT ``Roll`` is NaN
    at the indices ``nan_attitude``; ``texts`` are (time [s], text) MSG records (their
    format is written only when there are some, so the default log's bytes stay the same).
    """
    applied = params if applied is None else applied
    out = bytearray(_fmt_record(128, 'FMT', 'BBnNZ', 'Type,Length,Name,Format,Columns'))
    out += _fmt_record(69, 'FMTU', 'QBNN', 'TimeUS,FmtType,UnitIds,MultIds')
    for name, (type_id, fmt, columns, _) in _FORMATS.items():
        out += _fmt_record(type_id, name, fmt, columns)
    for name, (type_id, fmt, _, units) in _FORMATS.items():
        out += _HEAD + bytes([69]) + struct.pack('<QB16s16s', 0, type_id, units.encode(),
                                                 b'-' * len(fmt))
    if texts:
        out += _fmt_record(_MSG_TYPE, 'MSG', 'QZ', 'TimeUS,Message')
    start_us = int(sim.t0 * 1e6) - 500_000
    for key, value in params.items():
        out += _record('PARM', start_us, key.encode(), float(value), 0.0)
    logged, motor = applied_field_mg(sim, applied)
    ofs = np.trunc([applied[f'COMPASS_OFS_{a}'] for a in 'XYZ'])
    items = []
    for t, field, mot in zip(sim.t_mag, logged.astype(int), motor.astype(int)):
        record = _record('MAG', int(t * 1e6), 0, *field.tolist(), *ofs.astype(int).tolist(),
                         *mot.tolist(), 1, int(t * 1e6))
        items.append((t, 'MAG', record))
    yaw, pitch, roll = ned_frd(sim.q_enu).as_euler('ZYX', degrees=True).T
    roll[list(nan_attitude)] = np.nan
    for t, r, p, y in zip(sim.t_att, roll, pitch, yaw % 360.0):
        items.append((t, 'ATT', _record('ATT', int(t * 1e6), 0.0, r, 0.0, p, 0.0, y, 1)))
    for t, amps in zip(sim.t_bat, sim.current):
        items.append((t, 'BAT', _record('BAT', int(t * 1e6), 0, 15.8, amps)))
    for t in sim.t_gps:
        record = _record('GPS', int(t * 1e6), 0, 3, 400_000, 2306, int(round(SITE[0] * 1e7)),
                         int(round(SITE[1] * 1e7)), int(round(SITE[2] * 100)))
        items.append((t, 'GPS', record))
    for t, amps in zip(sim.t_bat, sim.current):  # two ESCs, a quarter of the current each
        for instance in (0, 1):
            items.append((t, 'ESC', _record('ESC', int(t * 1e6), instance,
                                            amps / 4 + instance)))
    for t, text in texts:
        record = _HEAD + bytes([_MSG_TYPE]) + struct.pack('<Q64s', int(t * 1e6), text.encode())
        items.append((t, 'MSG', record))
    messages = (*messages, 'MSG')
    items.sort(key=lambda item: item[0])
    for _, name, data in items:
        if name in messages:
            out += data
    pathlib.Path(path).write_bytes(bytes(out))
    return pathlib.Path(path)
