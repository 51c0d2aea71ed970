"""``magcal fit``: fit a calibration to a file of samples and print or save it."""

from __future__ import annotations

import argparse
import json
import sys
from typing import Any, NamedTuple, Optional

from ..calibration import (CalibrationData, CalibrationResult, fit, format_summary,
                           METHODS, MODELS, save_calibration)
from ..calibration.errors import InputDataError
from ..calibration.metrology.budget import Budget
from ..calibration.presentation.advice import advise
from ..calibration.units import TESLA_PER_UNIT
from ..field.reference_field import add_site_arguments, FIELD_HELP, reference_modulus
from ..ingest import load_samples
from ..ingest.certificate_file import budget_outputs, load_certificate
from . import fit_operation

HELP = 'fit a calibration offline to a CSV file or a recorded bag of raw samples'


class FitOutcome(NamedTuple):
    """What :func:`fit_file` gives: the samples, the result, its budget, the JSON object."""

    data: CalibrationData
    result: CalibrationResult
    budget: Optional[Budget]
    json: dict[str, Any]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the arguments of ``magcal fit``."""
    parser.add_argument('file', metavar='FILE', help='CSV with t,bx,by,bz[,ref_x,ref_y,ref_z]'
                        '[,ref_f][,temp_sensor,temp_electronics] columns, or a rosbag2 bag '
                        '(a coil session, or any bag with sensor_msgs/MagneticField and '
                        '--field)')
    parser.add_argument('--model', choices=tuple(MODELS), default='linear12',
                        help='calibration model (default linear12)')
    parser.add_argument('--method', choices=METHODS, default='auto',
                        help='estimator (default auto: vector with reference vectors, else '
                        'scalar)')
    parser.add_argument('--units', default='T', help='unit of bx,by,bz: '
                        + '|'.join(TESLA_PER_UNIT) + ' (default T)')
    parser.add_argument('--field', metavar='VALUE|igrf', help=FIELD_HELP)
    add_site_arguments(parser)
    parser.add_argument('--no-robust', action='store_true',
                        help='plain least squares (no Huber weights or outlier rejection)')
    parser.add_argument('--topic', help='the MagneticField topic of a bag with several')
    add_frame_arguments(parser)
    add_certificate_argument(parser)
    parser.add_argument('--window', metavar='LEN',
                        help="an orbit session's bag: fit per window of this length (e.g. 1d, "
                             '12h; default the whole session), as magcal session --scenario '
                             'orbit --bag')
    parser.add_argument('--out', metavar='CAL.yaml', help='write the calibration here')
    parser.add_argument('--json', action='store_true', help='print one JSON object')
    fit_operation.add_arguments(parser)


def add_frame_arguments(parser: argparse.ArgumentParser) -> None:
    """Add ``--frame-id`` and ``--reference-frame-id`` (the frames a CSV cannot carry)."""
    parser.add_argument('--frame-id', metavar='FRAME',
                        help="the sensor frame of the raw readings (a CSV has none; a bag's "
                             'must agree): the frame_id the corrector expects')
    parser.add_argument('--reference-frame-id', metavar='FRAME',
                        help='the frame of the reference vectors (ref_x,ref_y,ref_z), which '
                             "a vector fit's matrix maps into: what the corrector's "
                             "output_frame reference publishes in (a bag's must agree)")


def name_frames(data: CalibrationData, frame_id: Optional[str] = None,
                reference_frame_id: Optional[str] = None, file='') -> CalibrationData:
    """Give ``data`` the frames named on the command line, where it has none; return it.

    A frame the file names already (a bag's ``header.frame_id``, its coil's frame) is kept
    and must agree: a calibration labelled with another frame than its readings' would be
    refused by the corrector of the live stream, or put on the wrong sensor, so a mismatch is
    an :class:`InputDataError` rather than an override. A reference frame needs reference
    vectors: a modulus fit does not see the frame its field is in.
    """
    for option, value in (('--frame-id', frame_id),
                          ('--reference-frame-id', reference_frame_id)):
        if value is not None and (not value or value.startswith('/')
                                  or any(c.isspace() for c in value)):
            raise InputDataError(f'{option} must be a frame name without spaces or a leading '
                                 f'"/" (as tf2 names frames), got {value!r}')
    if reference_frame_id is not None and data.reference_vector is None:
        raise InputDataError(f'--reference-frame-id names the frame of reference vectors, and '
                             f'{file} has none (a modulus fit has no reference frame)')
    for attr, option, value in (('frame_id', '--frame-id', frame_id),
                                ('reference_frame_id', '--reference-frame-id',
                                 reference_frame_id)):
        if value is None:
            continue
        own = getattr(data, attr)
        if own and own != value:
            raise InputDataError(f'{option} {value}: {file} names its frame {own!r} already '
                                 '(the option names the frames of a file that has none)')
        setattr(data, attr, value)
    return data


def add_certificate_argument(parser: argparse.ArgumentParser) -> None:
    """Add ``--reference-certificate`` (``magcal fit``, ``session``, ``report``, ``calibrate``)."""
    parser.add_argument('--reference-certificate', metavar='CERT.yaml',
                        help="the reference's certificate (kind: coil, scalar or modulus; "
                             'standard uncertainties, SI): adds the uncertainty budget, Type '
                             'A and B, expanded at k=2')


def load_file(file, units: str = 'T', topic: Optional[str] = None) -> CalibrationData:
    """Load ``file`` (CSV, journal or bag); ``topic`` picks a bag's MagneticField topic."""
    from ..ingest.vehicle_sources import is_vehicle_log

    if is_vehicle_log(file):  # a PX4 .ulg or an ArduPilot .bin: its readings, no reference
        return fit_operation.load_log_samples(file, topic)
    if topic is None:
        return load_samples(file, units)
    from ..ingest.bags import looks_like_bag
    from ..ingest.sources import load_bag

    if not looks_like_bag(file):
        raise InputDataError(f'--topic applies to a bag, and {file} is not one')
    return load_bag(file, units, topic)


def load_and_fit(file, units: str = 'T', field: Optional[str] = None,
                 model: str = 'linear12', method: str = 'auto', robust: bool = True,
                 topic: Optional[str] = None, site: Optional[str] = None,
                 date: Optional[str] = None, frame_id: Optional[str] = None,
                 reference_frame_id: Optional[str] = None
                 ) -> tuple[CalibrationData, CalibrationResult]:
    """Load ``file`` (CSV or bag) and fit it; return (data, result). Shared with ``report``.

    ``field`` is the text of ``--field`` (e.g. ``'50uT'``, or ``'igrf'`` with ``site`` and
    ``date``, whose modulus is said on stderr); ``topic`` picks the MagneticField topic of
    a bag that has several; ``frame_id`` and ``reference_frame_id`` name the frames of a
    file without them (:func:`name_frames`). Data without reference columns and without
    ``field`` raise :class:`InputDataError`. A static model whose residual the temperatures
    or time explain gets the ``model_suggested`` warning (:mod:`..calibration.advice`).
    """
    data = name_frames(load_file(file, units, topic), frame_id, reference_frame_id, file)
    value, note = reference_modulus(field, site, date, data.time)
    if note:
        print(note, file=sys.stderr)
    if value is None and data.reference_vector is None and data.reference_scalar is None:
        raise InputDataError(f'{file}: no reference columns (ref_x,ref_y,ref_z or ref_f): '
                             'give the field modulus with --field (e.g. --field 50uT)')
    return data, advise(data, fit(data, model=model, method=method, robust=robust,
                                  field=value))


def fit_file(args: argparse.Namespace) -> FitOutcome:
    """Load and fit ``args.file`` with the options of ``magcal fit``; return the outcome.

    The one function behind ``magcal fit`` and each task of ``magcal fleet``: its ``json``
    is the object ``magcal fit --json`` prints (``to_json_dict`` plus the budget's keys;
    with ``--attitude``, the fit in operation's ``to_json_dict``).
    """
    frames = _frames(args)
    if getattr(args, 'attitude', None):
        data, result = fit_operation.fit_in_operation(args)
        return FitOutcome(data, result, None, result.to_json_dict())
    certificate = None
    if args.reference_certificate:
        certificate = load_certificate(args.reference_certificate)
    data, result = load_and_fit(args.file, args.units, args.field, args.model, args.method,
                                not args.no_robust, args.topic, args.site, args.date, *frames)
    budget, keys = budget_outputs(result, certificate, args.reference_certificate or '',
                                  data=data)
    return FitOutcome(data, result, budget, {**result.to_json_dict(), **keys})


def _frames(args: argparse.Namespace) -> tuple[Optional[str], Optional[str]]:
    """Return the frames ``args`` names; refuse them with ``--attitude`` (the log's own)."""
    frames = getattr(args, 'frame_id', None), getattr(args, 'reference_frame_id', None)
    if getattr(args, 'attitude', None) and frames != (None, None):
        raise InputDataError('--frame-id and --reference-frame-id name the frames of a file '
                             'of samples; with --attitude the log names them')
    return frames


def run(args: argparse.Namespace) -> int:
    """Fit, print the summary (or JSON), save on success; return 0 exactly on success."""
    if getattr(args, 'attitude', None):
        _frames(args)
        return fit_operation.run(args)
    if _orbit_bag(args.file):
        return _run_orbit(args)
    data, result, budget, obj = fit_file(args)
    saved = False
    if args.out and result.success:
        save_calibration(args.out, result)
        saved = True
    if args.json:
        print(json.dumps(obj, allow_nan=False))
    else:
        print(format_summary(result, budget))
        if saved:
            print(f'saved {args.out}')
        elif args.out:
            print(f'not saved: the fit failed ({args.out} left unchanged)')
    return 0 if result.success else 1


def _orbit_bag(file) -> bool:
    from ..ingest.orbit_streams import is_orbit_bag

    return is_orbit_bag(file)


def _run_orbit(args: argparse.Namespace) -> int:
    """Fit an orbit session's bag as ``magcal session --scenario orbit --bag`` does."""
    import yaml

    from .orbit_bag import fit_orbit_bag, format_result

    result = fit_orbit_bag(args.file, args.window)
    print(json.dumps(result) if args.json else format_result(result))
    if args.out and result['success']:
        from ..calibration.files.atomic_file import write_text_atomic

        write_text_atomic(args.out, yaml.safe_dump(result, sort_keys=False))
        if not args.json:
            print(f'saved {args.out}')
    return 0 if result['success'] else 1
