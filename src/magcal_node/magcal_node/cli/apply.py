"""``magcal apply``: apply a saved calibration to a CSV file of raw samples.

A fit in operation's interference terms take their channels from a CSV column (the term's
name, or ``--channel NAME=COLUMN``: the channel sampled at each row's ``t``), or from a log
(``--channels SOURCE``: a rosbag2 bag, a PX4 ULog or an ArduPilot DataFlash log, where each
term's ``source`` ``TOPIC[:FIELD]`` is read). Either way a row stamped ``t`` takes the
channel at ``t - tau`` by the corrector's rules (:mod:`magcal_node.deploy.regressors`:
interpolated, the last sample held until ``--regressor-timeout-s``); a channel that is not
given, stale or missing is taken at its term's reference value, and a warning says so.
"""

from __future__ import annotations

import argparse
import csv
import io
import sys
from typing import Optional

import numpy as np
from numpy.typing import NDArray

from ..calibration import load_calibration
from ..calibration.errors import InputDataError
from ..calibration.files.atomic_file import write_text_atomic
from ..calibration.result import CalibrationResult
from ..calibration.units import canonical_unit, tesla_per_unit
from ..deploy.correction import Correction, OUTPUT_FRAMES
from ..deploy.regressors import REGRESSOR_TIMEOUT_S, regressor_values
from ..ingest.files import check_readable_file
from ..ingest.sources import CSV_COLUMNS, read_csv_header

HELP = 'apply a calibration to a CSV file: adds cal_x,cal_y,cal_z,cal_f [T]'


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the arguments of ``magcal apply``."""
    parser.add_argument('--calibration', required=True, metavar='CAL.yaml',
                        help='calibration file written by magcal fit')
    parser.add_argument('file', metavar='FILE', help='CSV with bx,by,bz columns')
    parser.add_argument('--out', required=True, metavar='OUT.csv', help='output CSV')
    parser.add_argument('--output-frame', choices=OUTPUT_FRAMES, default='reference',
                        help='reference (default): M (raw - b), the frame the fit maps into '
                        '(the coil frame of a vector fit); sensor: b and K only (M = R K), '
                        'the axes of the sensor, as the default of magnetometer_corrector')
    parser.add_argument('--units', default=None,
                        help='unit of bx,by,bz (default: the unit the calibration was fitted '
                        'from)')
    parser.add_argument('--channel', action='append', default=[], metavar='NAME=COLUMN',
                        help="interference term NAME's channel is the CSV column COLUMN, "
                        "sampled at the rows' t (default: the column named NAME); repeatable")
    parser.add_argument('--channels', default=None, metavar='SOURCE',
                        help="read each interference term's channel (its source, "
                        'TOPIC[:FIELD]) from SOURCE: a rosbag2 bag, .ulg or DataFlash .bin '
                        '(a term given by --channel still takes its CSV column)')
    parser.add_argument('--regressor-timeout-s', type=float, default=REGRESSOR_TIMEOUT_S,
                        metavar='S', help='a channel whose latest sample is more than S '
                        "seconds older than t - tau is stale (the term's reference value is "
                        f"used), as the corrector's regressor_timeout_s (default "
                        f'{REGRESSOR_TIMEOUT_S:g})')


def run(args: argparse.Namespace) -> int:
    """Write the input columns plus the calibrated field; return 0."""
    cal = load_calibration(args.calibration)
    unit = canonical_unit(args.units or cal.source_units or cal.units)
    if (unit == 'counts') != (cal.units == 'counts'):
        raise InputDataError(f'the calibration was fitted from {cal.units} readings, '
                             f'not {unit}')
    path = check_readable_file(args.file, 'CSV file')
    header = read_csv_header(path)
    with open(path, newline='', encoding='utf-8') as handle:
        rows = list(csv.reader(handle))[1:]
    rows = [row for row in rows if row]
    if not rows:
        raise InputDataError(f'{path}: has a header but no data rows')
    index = {name: i for i, name in enumerate(header)}

    def column(name: str, required: bool):
        if name not in index:
            if required:
                raise InputDataError(f'{path}: no {name} column (expected bx,by,bz)')
            return None
        try:
            return np.array([row[index[name]] for row in rows], dtype=float)
        except (ValueError, IndexError) as err:
            raise InputDataError(f'{path}: cannot read column {name}: {err}') from None

    raw = np.stack([column(n, True) for n in CSV_COLUMNS['raw']], axis=1)
    raw = raw * tesla_per_unit(unit)
    columns = {'time': column('t', False), 'temperature_sensor': column('temp_sensor', False),
               'temperature_electronics': column('temp_electronics', False)}
    values = None
    if cal.interference:
        values = channel_values(cal, args, len(rows), columns['time'], column, path)
    if args.output_frame == 'sensor':
        calibrated = Correction(cal, 'sensor').correct(
            raw, time_s=columns['time'], temperature_sensor_C=columns['temperature_sensor'],
            temperature_electronics_C=columns['temperature_electronics'],
            regressors=values).field
    else:
        calibrated = cal.calibrate(raw, **columns, regressors=values)
    modulus = np.linalg.norm(calibrated, axis=1)
    out = io.StringIO()
    writer = csv.writer(out, lineterminator='\n')
    with open(path, newline='', encoding='utf-8') as handle:
        original_header = next(csv.reader(handle))
    writer.writerow(original_header + ['cal_x', 'cal_y', 'cal_z', 'cal_f'])
    for row, c, f in zip(rows, calibrated.tolist(), modulus.tolist()):
        writer.writerow(row + [repr(c[0]), repr(c[1]), repr(c[2]), repr(f)])
    write_text_atomic(args.out, out.getvalue(), error=InputDataError)
    print(f'wrote {len(rows)} calibrated rows to {args.out}')
    return 0


def _assignments(texts: list[str]) -> dict[str, str]:
    out = {}
    for text in texts:
        name, sep, value = text.partition('=')
        if not sep or not name.strip() or not value.strip():
            raise InputDataError(f'--channel {text!r}: expected NAME=COLUMN')
        out[name.strip()] = value.strip()
    return out


def channel_values(cal: CalibrationResult, args: argparse.Namespace, n_rows: int,
                   time: Optional[NDArray[np.float64]], column, path) -> NDArray[np.float64]:
    """Return each interference term's channel at the rows' ``t - tau`` (N, K).

    Reference values where a channel is not given, stale or missing (a warning on stderr
    names each such term). ``column(name, required)`` reads a CSV column.
    """
    terms = cal.interference
    chosen = _assignments(args.channel)
    unknown = sorted(set(chosen) - {t.name for t in terms})
    if unknown:
        raise InputDataError(f'--channel {unknown[0]}: the calibration has no interference '
                             f'term of that name (it has {", ".join(t.name for t in terms)})')
    log = None
    if args.channels is not None:
        from ..ingest.vehicle_sources import open_vehicle_log

        log = open_vehicle_log(args.channels)
    values = np.full((n_rows, len(terms)), np.nan)
    for k, term in enumerate(terms):
        if log is not None and term.name not in chosen:
            from ..ingest.vehicle_log import scalar

            series = scalar(log, term.source)
            sample_time, sample_value = series.time, series.values
        else:
            sample_value = column(chosen.get(term.name, term.name), term.name in chosen)
            if sample_value is None:
                continue
            if time is None:
                if term.delay_s != 0.0:
                    raise InputDataError(f'{path}: no t column, so the delay '
                                         f'{term.delay_s:g} s of {term.name} cannot apply')
                values[:, k] = sample_value
                continue
            sample_time = time
        if time is None:
            raise InputDataError(f'{path}: no t column, so the rows cannot be matched with '
                                 f'the {term.name} channel of {args.channels}')
        good = np.isfinite(sample_time) & np.isfinite(sample_value)
        order = np.argsort(sample_time[good], kind='stable')
        values[:, k] = regressor_values(sample_time[good][order], sample_value[good][order],
                                        time - term.delay_s, args.regressor_timeout_s)[0]
    for k, term in enumerate(terms):
        lost = np.isnan(values[:, k])
        if np.any(lost):
            print(f'magcal apply: warning: {int(np.count_nonzero(lost))} of {n_rows} rows '
                  f'have no fresh {term.name} channel: its reference value '
                  f'{term.reference_value:g} {term.unit} is used', file=sys.stderr)
            values[lost, k] = term.reference_value
    return values
