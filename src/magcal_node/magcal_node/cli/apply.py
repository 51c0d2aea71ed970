"""``magcal apply``: apply a saved calibration to a CSV file of raw samples."""

from __future__ import annotations

import argparse
import csv
import io

import numpy as np

from ..calibration import load_calibration
from ..calibration.atomic_file import write_text_atomic
from ..calibration.errors import InputDataError
from ..calibration.units import canonical_unit, tesla_per_unit
from ..correction import Correction, OUTPUT_FRAMES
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
    if args.output_frame == 'sensor':
        calibrated = Correction(cal, 'sensor').correct(
            raw, time_s=columns['time'], temperature_sensor_C=columns['temperature_sensor'],
            temperature_electronics_C=columns['temperature_electronics']).field
    else:
        calibrated = cal.calibrate(raw, **columns)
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
