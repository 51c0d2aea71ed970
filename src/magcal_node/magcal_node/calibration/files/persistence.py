"""Calibration files: YAML with ``schema_version: 1``, written atomically, read back exactly.

Floats are written by PyYAML's ``repr``-based representer, so they read back bit for bit;
NaN and infinities as ``.nan`` / ``.inf``. Files are read with ``yaml.safe_load``: Python tags
and other arbitrary objects are refused.

The frames keys (``soft_iron``, ``rotation``, ``rotation_quaternion_xyzw``, ``rotation_rpy_rad``,
``rotation_note``: the polar split ``matrix = R K``, see :meth:`CalibrationResult.frames`) are
written for the people and tools that read the file; the reader derives them from ``matrix``
again, so a file without them (written before them) loads the same.
"""

from __future__ import annotations

import datetime
import math
import os
import stat
from pathlib import Path
from typing import Any, Mapping, Optional

import numpy as np
import yaml

from ..errors import CalibrationFileError
from ..models.catalog import MODELS
from ..models.interference import InterferenceTerm
from ..result import CalibrationResult
from .atomic_file import write_text_atomic

SCHEMA_VERSION = 1

_SCALARS = ('success', 'status', 'message', 'model', 'method', 'residual_rms', 'sigma_eq2',
            'noise_floor', 'noise_std', 'n_samples', 'n_rejected', 'n_dropped', 'iterations',
            'evaluations', 'converged', 'condition_number', 'coverage',
            'reference_temperature_sensor', 'reference_temperature_electronics',
            'reference_time', 'frame_id', 'reference_frame_id', 'units', 'source_units',
            'data_hash', 'field')
_SPANS = ('time_span', 'temperature_sensor_span', 'temperature_electronics_span')
_REQUIRED = ('model', 'method', 'parameter_names', 'parameters', 'matrix', 'offset', 'units')


def _plain(value: Any) -> Any:
    """Convert numpy scalars and arrays to plain Python for safe_dump."""
    if isinstance(value, np.ndarray):
        return [_plain(v) for v in value.tolist()] if value.ndim else _plain(value.item())
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    if isinstance(value, np.generic):
        return value.item()
    return value


def calibration_to_dict(result: CalibrationResult) -> dict[str, Any]:
    """Return the YAML mapping of a calibration (plain Python types)."""
    out: dict[str, Any] = {'schema_version': SCHEMA_VERSION}
    out['created'] = result.created or datetime.datetime.now(
        datetime.timezone.utc).isoformat(timespec='seconds')
    for name in _SCALARS:
        out[name] = _plain(getattr(result, name))
    out['parameter_names'] = list(result.parameter_names)
    out['parameters'] = _plain(np.asarray(result.parameters, float))
    out['parameter_units'] = list(result.parameter_units)
    out['std'] = _plain(np.asarray(result.std, float))
    out['crlb_std'] = _plain(np.asarray(result.crlb_std, float))
    out['covariance'] = (None if result.covariance is None
                         else _plain(np.asarray(result.covariance, float)))
    out['matrix'] = _plain(np.asarray(result.matrix, float))
    out['offset'] = _plain(np.asarray(result.offset, float))
    # Derived from matrix (read back from it, never from these keys), for URDFs and tf.
    out.update(result.frames())
    out['unobservable'] = list(result.unobservable)
    out['warnings'] = list(result.warnings)
    for name in _SPANS:
        span = getattr(result, name)
        out[name] = None if span is None else [float(span[0]), float(span[1])]
    # A fit in operation's keys (none for the other fits, whose files stay as they were).
    out.update(_plain(result.operation_keys()))
    return out


def save_calibration(path: str | os.PathLike, result: CalibrationResult,
                     extra: Optional[Mapping[str, Any]] = None) -> None:
    """Write ``result`` to ``path`` atomically (temp file, flush, fsync, rename).

    ``extra``: keys written after the calibration's own (the uncertainty budget), which the
    reader ignores; one that names a calibration key raises ValueError.
    """
    path = Path(path)
    doc = calibration_to_dict(result)
    if extra:
        clash = sorted(set(extra) & set(doc))
        if clash:
            raise ValueError(f'extra keys would replace the calibration\'s: {", ".join(clash)}')
        doc.update({key: _plain(value) for key, value in extra.items()})
    text = yaml.safe_dump(doc, sort_keys=False,
                          default_flow_style=None, width=99, allow_unicode=True)
    write_text_atomic(path, text, error=CalibrationFileError)


def load_calibration(path: str | os.PathLike) -> CalibrationResult:
    """Read a calibration file written by :func:`save_calibration`."""
    path = Path(path)
    try:
        mode = path.stat().st_mode
    except OSError:
        mode = None
    if mode is not None and not (stat.S_ISREG(mode) or stat.S_ISDIR(mode)):
        # Before open(): a FIFO with no writer blocks it, /dev/zero never ends.
        raise CalibrationFileError(f'{path}: is not a regular file (a device or a pipe?)')
    try:
        text = path.read_text(encoding='utf-8')
    except FileNotFoundError:
        raise CalibrationFileError(f'{path}: no such calibration file') from None
    except IsADirectoryError:
        raise CalibrationFileError(f'{path}: is a directory, not a calibration file') from None
    except UnicodeDecodeError:
        raise CalibrationFileError(f'{path}: not a text (YAML) file') from None
    except OSError as err:
        raise CalibrationFileError(f'{path}: cannot read: {err.strerror}') from None
    if not text.strip():
        raise CalibrationFileError(f'{path}: is empty')
    try:
        doc = yaml.safe_load(text)
    except yaml.constructor.ConstructorError as err:
        raise CalibrationFileError(f'{path}: not a magcal calibration: '
                                   f'{_one_line(err.problem or err)}') from None
    except yaml.YAMLError as err:
        mark = getattr(err, 'problem_mark', None)
        where = f' at line {mark.line + 1}' if mark is not None else ''
        raise CalibrationFileError(f'{path}: malformed YAML{where}') from None
    if not isinstance(doc, dict):
        raise CalibrationFileError(f'{path}: not a magcal calibration (expected a mapping, '
                                   f'got {type(doc).__name__})')
    version = doc.get('schema_version')
    if version != SCHEMA_VERSION:
        raise CalibrationFileError(f'{path}: unsupported schema_version {version!r} '
                                   f'(this magcal reads {SCHEMA_VERSION})')
    missing = [key for key in _REQUIRED if key not in doc]
    if missing:
        raise CalibrationFileError(f'{path}: missing keys: {", ".join(missing)}')
    try:
        return _from_dict(doc)
    except (TypeError, ValueError, KeyError) as err:
        raise CalibrationFileError(f'{path}: invalid calibration: {_one_line(err)}') from None


def _one_line(err: Any) -> str:
    return ' '.join(str(err).split())


def _array(value, shape=None) -> np.ndarray:
    arr = np.asarray(value, dtype=float)
    if shape is not None and arr.shape != shape:
        raise ValueError(f'expected shape {shape}, got {arr.shape}')
    return arr


def _from_dict(doc: dict[str, Any]) -> CalibrationResult:
    names = doc['parameter_names']
    if not isinstance(names, list) or not all(isinstance(n, str) for n in names):
        raise ValueError('parameter_names must be a list of strings')
    if doc['model'] not in MODELS:
        raise ValueError(f'unknown model {doc["model"]!r}')
    p = len(names)
    covariance = doc.get('covariance')

    def opt(key, default, cast=None):
        value = doc.get(key, default)
        return value if value is None or cast is None else cast(value)

    def span(key):
        value = doc.get(key)
        return None if value is None else (float(value[0]), float(value[1]))

    return CalibrationResult(
        success=bool(opt('success', True)), status=int(opt('status', 1)),
        message=str(opt('message', '')), model=doc['model'], method=str(doc['method']),
        parameter_names=names, parameters=_array(doc['parameters'], (p,)),
        parameter_units=list(opt('parameter_units', [''] * p)),
        covariance=None if covariance is None else _array(covariance, (p, p)),
        std=_array(opt('std', [math.nan] * p), (p,)),
        crlb_std=_array(opt('crlb_std', [math.nan] * p), (p,)),
        matrix=_array(doc['matrix'], (3, 3)), offset=_array(doc['offset'], (3,)),
        residual_rms=float(opt('residual_rms', math.nan)),
        sigma_eq2=float(opt('sigma_eq2', math.nan)),
        noise_floor=float(opt('noise_floor', math.nan)),
        n_samples=int(opt('n_samples', 0)), n_rejected=int(opt('n_rejected', 0)),
        iterations=int(opt('iterations', 0)), converged=bool(opt('converged', True)),
        condition_number=float(opt('condition_number', math.nan)),
        unobservable=list(opt('unobservable', [])), coverage=float(opt('coverage', math.nan)),
        warnings=list(opt('warnings', [])),
        reference_temperature_sensor=float(opt('reference_temperature_sensor', 20.0)),
        reference_temperature_electronics=float(opt('reference_temperature_electronics',
                                                    20.0)),
        reference_time=opt('reference_time', None, float),
        frame_id=str(opt('frame_id', '')), units=str(doc['units']),
        data_hash=str(opt('data_hash', '')), noise_std=float(opt('noise_std', math.nan)),
        field=opt('field', None, float), n_dropped=int(opt('n_dropped', 0)),
        evaluations=int(opt('evaluations', 0)), source_units=opt('source_units', None, str),
        time_span=span('time_span'), temperature_sensor_span=span('temperature_sensor_span'),
        temperature_electronics_span=span('temperature_electronics_span'),
        created=opt('created', None, str),
        reference_frame_id=str(opt('reference_frame_id', '')),
        interference=[InterferenceTerm.from_dict(term) for term in opt('interference', [])],
        mounting=_mapping(doc, 'mounting'), operation=_mapping(doc, 'operation'))


def _mapping(doc: dict[str, Any], key: str) -> Optional[dict[str, Any]]:
    """Return the mapping ``doc[key]`` (None when absent); refuse another type."""
    value = doc.get(key)
    if value is not None and not isinstance(value, dict):
        raise ValueError(f'{key} must be a mapping')
    return value
