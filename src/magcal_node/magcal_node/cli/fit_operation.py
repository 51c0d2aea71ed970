"""``magcal fit SOURCE --attitude TOPIC``: calibrate from what a vehicle recorded in operation.

``SOURCE`` is a rosbag2 bag, a PX4 ULog (``.ulg``) or an ArduPilot DataFlash log (``.bin``),
opened as a :class:`~magcal_node.ingest.vehicle_log.VehicleLog` whose topics have names
(``/imu/mag``, ``sensor_mag/0``, ``MAG/0``). The readings of ``--topic`` are paired with
the attitude of ``--attitude`` slerped at each reading's stamp (ENU/FLU, whatever the log's
convention) and with the IGRF-14 field at the vehicle's position (``--position TOPIC``, the
log's only GPS, or ``--site LAT,LON[,ALT]``) on ``--date`` (default: the log's GPS date, the
stamps' date if they are wall-clock time, else today), in the world ENU frame; each
``--current TOPIC[:FIELD]`` is a regressor channel of the interference model. The fit is
:func:`magcal_node.calibration.operation.fit.fit_operation`; the summary and JSON are the
result's own (``format_summary``, ``to_json_dict``).

Readings before the first or after the last attitude are left out, and so are readings
inside a gap of the attitude longer than ``--max-attitude-gap`` (default :data:`MAX_GAP_S`,
or 10 of its median intervals, if longer), as the calibration node's attitude mode does
(``max_attitude_gap_s``): a logger's dropout is common in real flight logs, and an attitude
slerped across it is a guess. stderr says how many were left out and names the longest gap;
when more than :data:`MAX_TRIMMED_SHARE` of the readings would be left out, the fit is refused
naming the gap.
"""

from __future__ import annotations

import argparse
import datetime
import json
import math
import sys
from typing import Optional

import numpy as np

from ..calibration import CalibrationData, format_summary, save_calibration
from ..calibration.errors import InputDataError, MagcalError
from ..calibration.operation.nuisance import (DEFAULT_ATTITUDE_STD_DEG, DEFAULT_BIAS_STD_DEG,
                                              DEFAULT_BIAS_TIME_S, DEFAULT_FIELD_MODEL_STD_T)

#: 1-sigma error per component of IGRF at a site [nT] (the library's default, in nT).
DEFAULT_FIELD_MODEL_STD_NT = DEFAULT_FIELD_MODEL_STD_T * 1e9
#: Default longest attitude gap [s] a reading is slerped across (the node's default too).
MAX_GAP_S = 0.5
#: Most readings outside the attitude (before, after or in its gaps) that may be left out
#: with a note (a share of the readings); more is an error.
MAX_TRIMMED_SHARE = 0.2


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the in-operation arguments of ``magcal fit`` (``--attitude`` selects the path)."""
    group = parser.add_argument_group(
        'in operation (--attitude): a bag, a PX4 .ulg or an ArduPilot .bin')
    group.add_argument('--attitude', metavar='TOPIC',
                       help='attitude topic: sensor_msgs/Imu, QuaternionStamped, PoseStamped, '
                       'Odometry, px4_msgs/VehicleAttitude; vehicle_attitude (ULog), ATT '
                       '(DataFlash); fits against the IGRF field vector rotated into the body')
    group.add_argument('--position', metavar='TOPIC',
                       help='position topic (sensor_msgs/NavSatFix, vehicle_gps_position, GPS); '
                       "default: the log's only one, or --site")
    group.add_argument('--current', metavar='TOPIC[:FIELD]', action='append', default=[],
                       help='a regressor of the interference model: sensor_msgs/BatteryState '
                       '(current), battery_status, BAT, or any numeric field; repeatable')
    group.add_argument('--attitude-std', metavar='DEG', type=float,
                       default=DEFAULT_ATTITUDE_STD_DEG,
                       help='1-sigma white attitude error per axis, degrees (default '
                       f'{DEFAULT_ATTITUDE_STD_DEG:g})')
    group.add_argument('--field-model-std', metavar='NT', type=float,
                       default=DEFAULT_FIELD_MODEL_STD_NT,
                       help='1-sigma field-model error per component, nT (default '
                       f'{DEFAULT_FIELD_MODEL_STD_NT:g}: IGRF plus a typical crustal field), '
                       'the prior of its constant world-frame error, estimated with the rest')
    group.add_argument('--max-attitude-gap', metavar='S', type=float, default=MAX_GAP_S,
                       help='readings in a gap of the attitude longer than this (or 10 of its '
                       f'median intervals) are left out [s] (default {MAX_GAP_S:g})')
    add_bias_arguments(group)


def add_bias_arguments(group) -> None:
    """Add ``--attitude-bias-std`` and ``--attitude-bias-time`` (fit and calibrate)."""
    group.add_argument('--attitude-bias-std', metavar='DEG[,DEG,DEG]', default=None,
                       help="the attitude's slow bias, 1-sigma per world axis (east, north: "
                       'tilt; up: heading) [deg], one value or three (default '
                       f'{DEFAULT_BIAS_STD_DEG:g}; 0: none); --attitude-std is then its '
                       'white part alone')
    group.add_argument('--attitude-bias-time', metavar='S', type=float, default=None,
                       help='time constant of the attitude bias (a Gauss-Markov process) [s] '
                       f'(default {DEFAULT_BIAS_TIME_S:g}; inf: constant)')


def bias_options(args: argparse.Namespace) -> tuple[list[float], float]:
    """Return (the bias's 1-sigma per world axis [deg], its time constant [s]) of the options.

    Their defaults when not given; MagcalError naming the option when bad.
    """
    text = getattr(args, 'attitude_bias_std', None)
    time_s = getattr(args, 'attitude_bias_time', None)
    try:
        values = ([DEFAULT_BIAS_STD_DEG] if text is None
                  else [float(v) for v in str(text).split(',')])
    except ValueError:
        values = []
    if len(values) not in (1, 3) or not all(math.isfinite(v) and 0.0 <= v <= 90.0
                                            for v in values):
        raise MagcalError('--attitude-bias-std is one or three values 0..90 deg (comma '
                          f'separated), not {text}')
    time_s = DEFAULT_BIAS_TIME_S if time_s is None else float(time_s)
    if not time_s > 0.0:
        raise MagcalError(f'--attitude-bias-time must be positive [s] (inf: constant), not '
                          f'{time_s:g}')
    return (values * 3)[:3] if len(values) == 1 else values, time_s


def _note(text: str) -> None:
    print(text, file=sys.stderr)


def _check_options(args: argparse.Namespace) -> None:
    field = getattr(args, 'field', None)
    if field is not None and field.strip().lower() != 'igrf':
        raise MagcalError('--attitude fits against a field vector: --field igrf (the default), '
                          f'not --field {field}')
    if args.site is not None and args.position is not None:
        raise MagcalError('give --position TOPIC or --site LAT,LON[,ALT], not both')
    if getattr(args, 'method', 'auto') != 'auto':
        raise MagcalError('--method applies without --attitude (the fit in operation is '
                          'method attitude)')
    if getattr(args, 'reference_certificate', None):
        raise MagcalError('--reference-certificate applies to a coil or scalar reference, not '
                          'to --attitude')
    if getattr(args, 'units', 'T') != 'T':
        raise MagcalError('--units: vehicle logs carry tesla (or gauss, milligauss, converted '
                          'by the readers): leave --units at T')
    for name, value in (('--attitude-std', args.attitude_std),
                        ('--field-model-std', args.field_model_std)):
        if not (math.isfinite(value) and value >= 0.0):
            raise MagcalError(f'{name} must be a finite number >= 0, not {value:g}')
    gap = getattr(args, 'max_attitude_gap', MAX_GAP_S)
    if not gap > 0.0:
        raise MagcalError(f'--max-attitude-gap must be positive [s] (inf: slerp across any '
                          f'gap), not {gap:g}')
    bias_options(args)


def cover_readings(reading_time: np.ndarray, attitude_time: np.ndarray, where: str,
                   max_gap_s: float = MAX_GAP_S) -> tuple[np.ndarray, str]:
    """Return (mask of the readings the attitude covers, a note or '').

    A reading is covered when it lies inside the attitude's span and not inside a gap of the
    attitude longer than ``max_gap_s`` [s] (or 10 of its median intervals, if longer).
    Raises InputDataError when no reading is covered, or when more than
    :data:`MAX_TRIMMED_SHARE` of them are not (the span, or the longest gap, is named).
    """
    first, last = float(attitude_time[0]), float(attitude_time[-1])
    inside = (reading_time >= first) & (reading_time <= last)
    span = (f'the attitude covers {first:.3f} s to {last:.3f} s, the readings '
            f'{reading_time[0]:.3f} s to {reading_time[-1]:.3f} s')
    if not np.any(inside):
        raise InputDataError(f'{where}: the attitude stamps do not cover the readings ({span})')
    outside = int(np.count_nonzero(~inside))
    if outside > MAX_TRIMMED_SHARE * len(reading_time):
        gap = max(first - float(reading_time[0]), float(reading_time[-1]) - last, 0.0)
        raise InputDataError(f'{where}: the attitude stamps do not cover the readings: a gap '
                             f'of {gap:.3f} s ({span}; {outside} of {len(reading_time)} '
                             'readings outside)')
    notes = []
    if outside:
        notes.append(f'{outside} of {len(reading_time)} readings before or after the attitude '
                     f'left out ({span})')
    if len(attitude_time) > 1:
        steps = np.diff(attitude_time)
        limit = max(max_gap_s, 10.0 * float(np.median(steps)))
        index = np.clip(np.searchsorted(attitude_time, reading_time, side='right') - 1, 0,
                        len(steps) - 1)
        wide = inside & (steps[index] > limit) & (reading_time > attitude_time[index])
        if np.any(wide):
            gaps = np.unique(index[wide])
            k = int(gaps[np.argmax(steps[gaps])])
            longest = (f'{len(gaps)} gap{"s" if len(gaps) > 1 else ""} of the attitude longer '
                       f'than {limit:.3g} s, the longest {steps[k]:.3f} s from '
                       f'{attitude_time[k]:.3f} s to {attitude_time[k + 1]:.3f} s')
            held = int(np.count_nonzero(wide))
            if outside + held > MAX_TRIMMED_SHARE * len(reading_time):
                raise InputDataError(
                    f'{where}: the attitude stamps do not cover the readings: {longest}, hold '
                    f'{held} of {len(reading_time)} readings (--max-attitude-gap S slerps '
                    'across shorter gaps)')
            inside &= ~wide
            notes.append(f'{held} of {len(reading_time)} readings in {longest} left out')
    return inside, '; '.join(notes)


def field_date(args: argparse.Namespace, log, time_s: np.ndarray) -> tuple[datetime.date, str]:
    """Return (date of the IGRF evaluation, where it came from)."""
    from ..field.geomagnetic import parse_date
    from ..field.reference_field import stamp_date

    if args.date is not None:
        try:
            return parse_date(args.date), 'the --date'
        except ValueError as err:
            raise MagcalError(f'--date: {err}') from None
    date = log.utc_date()
    if date is not None:
        return date, "the log's GPS time"
    date = stamp_date(time_s)
    if date is not None:
        return date, 'the first stamp'
    return datetime.datetime.now(datetime.timezone.utc).date(), \
        'today: the log has no GPS date and its stamps are not wall-clock time'


def field_at_readings(args: argparse.Namespace, log, time_s: np.ndarray,
                      date: datetime.date) -> tuple[np.ndarray, str]:
    """Return (IGRF-14 ENU field (N, 3) [T] at each reading, where it was evaluated)."""
    from ..field.geomagnetic import igrf_enu, parse_site
    from ..ingest.vehicle_log import position

    if args.site is not None:
        try:
            site = parse_site(args.site)
        except ValueError as err:
            raise MagcalError(f'--site: {err}') from None
        field = igrf_enu(site.latitude_deg, site.longitude_deg, site.altitude_m, date)
        text = (f'--site {site.latitude_deg:g}, {site.longitude_deg:g}, {site.altitude_m:g} m')
        return np.repeat(field, len(time_s), axis=0), text
    if args.position is None and not log.topics_of_kind('position'):
        raise MagcalError(f'{log.where}: no position in the log: give --site LAT,LON[,ALT] '
                          '(degrees, metres) for the field model')
    fixes = position(log, args.position)
    try:
        field = igrf_enu(fixes.values[:, 0], fixes.values[:, 1], fixes.values[:, 2], date)
    except ValueError as err:
        raise InputDataError(f'{log.where}: {fixes.name}: {err}') from None
    at = np.stack([np.interp(time_s, fixes.time, field[:, j]) for j in range(3)], axis=1)
    return at, f'{fixes.name} ({len(fixes)} fixes)'


def operation_data(args: argparse.Namespace):
    """Read the log and return (OperationData, the log, the notes for stderr)."""
    from ..calibration.models.interference import channel_name, Regressor
    from ..calibration.operation.fit import OperationData, slerp_attitude
    from ..ingest.vehicle_log import attitude, magnetometer, scalar, split_channel
    from ..ingest.vehicle_sources import open_vehicle_log

    log = open_vehicle_log(args.file)
    notes: list[str] = []
    if hasattr(log, 'prefetch'):
        wanted = [t for t in (args.topic, args.attitude, args.position) if t]
        wanted += [split_channel(spec)[0] for spec in args.current]
        wanted += log.topics_of_kind('magnetometer') if args.topic is None else []
        wanted += log.topics_of_kind('position') if args.position is None else []
        log.prefetch(wanted)
    mag = magnetometer(log, args.topic)
    att = attitude(log, args.attitude)
    for series in (mag, att):
        if series.note:
            notes.append(f'{series.name}: {series.note}')
    inside, note = cover_readings(mag.time, att.time, log.where,
                                  getattr(args, 'max_attitude_gap', MAX_GAP_S))
    if note:
        notes.append(note)
    time = mag.time[inside]
    raw = mag.values[inside]
    try:
        quat = slerp_attitude(att.time, att.values, time, max_gap_s=math.inf)
    except InputDataError as err:
        raise InputDataError(f'{log.where}: {att.name}: {err}') from err
    regressors = []
    for spec in args.current:
        channel = scalar(log, spec)
        regressors.append(Regressor(channel_name(channel.source), channel.source,
                                    channel.unit, channel.time, channel.values))
    date, source = field_date(args, log, time)
    field, where = field_at_readings(args, log, time, date)
    modulus = float(np.mean(np.linalg.norm(field, axis=1)))
    channels = ', '.join(f'{r.source} [{r.unit}]' for r in regressors) or 'none'
    notes.append(f'IGRF-14 at {where} on {date.isoformat()} ({source}): |B| = '
                 f'{modulus * 1e9:.1f} nT, {len(time)} readings of {mag.name}, attitude '
                 f'{att.name}, regressors: {channels}')
    bias = bias_options(args)
    data = OperationData(raw=raw, time=time, attitude=quat, field_world=field,
                         regressors=tuple(regressors),
                         attitude_std_rad=math.radians(args.attitude_std),
                         field_model_std_T=args.field_model_std * 1e-9,
                         attitude_bias_std_rad=np.radians(bias[0]),
                         attitude_bias_time_s=bias[1],
                         frame_id=mag.frame_id, reference_frame_id='base_link', units='T')
    return data, log, notes


def fit_in_operation(args: argparse.Namespace):
    """Read the log and fit it in operation (notes on stderr); return (data, result).

    What ``magcal fit --attitude`` fits, and so each task of ``magcal fleet --attitude``
    (through ``fit.fit_file``).
    """
    from ..calibration.operation.fit import fit_operation

    _check_options(args)
    data, _, notes = operation_data(args)
    for note in notes:
        _note(note)
    return data, fit_operation(data, model=args.model, robust=not args.no_robust)


def run(args: argparse.Namespace) -> int:
    """Fit in operation; print the summary (or JSON), save on success; 0 exactly on success."""
    data, result = fit_in_operation(args)
    saved = False
    if args.out and result.success:
        save_calibration(args.out, result)
        saved = True
    if args.json:
        print(json.dumps(result.to_json_dict(), allow_nan=False))
    else:
        print(format_summary(result))
        if saved:
            print(f'saved {args.out}')
        elif args.out:
            print(f'not saved: the fit failed ({args.out} left unchanged)')
    return 0 if result.success else 1


def load_log_samples(file, topic: Optional[str] = None) -> CalibrationData:
    """Return a ULog's or DataFlash log's magnetometer readings as samples (no reference).

    ``magcal fit LOG.ulg --field igrf --site ...`` without ``--attitude`` fits them against
    the modulus, as a bag of free readings.
    """
    from ..ingest.vehicle_log import magnetometer
    from ..ingest.vehicle_sources import open_vehicle_log

    series = magnetometer(open_vehicle_log(file), topic)
    return CalibrationData(series.values, time=series.time, frame_id=series.frame_id,
                           units='T', source_units='T')
