"""Read a reference certificate YAML file (``--reference-certificate``) into the library's type.

The schema is :mod:`magcal_node.calibration.metrology.certificate`'s (examples in
``config/coil_certificate.yaml`` and ``config/scalar_certificate.yaml``). YAML is read with
``safe_load``; every failure is one :class:`CertificateError` line naming the file.
"""

from __future__ import annotations

import math
import os
from typing import Any, Optional

import numpy as np
import yaml

from ..calibration import CalibrationData, CalibrationResult
from ..calibration.errors import CertificateError, InputDataError
from ..calibration.metrology.budget import Budget, build_budget
from ..calibration.metrology.certificate import Certificate, certificate_from_mapping
from ..calibration.presentation.summary import derived_budget, labelled_quantities
from ..calibration.result import relative_note
from .files import check_readable_file


def load_certificate(path: str | os.PathLike) -> Certificate:
    """Return the certificate in ``path``; raise :class:`CertificateError` (one line)."""
    try:
        check_readable_file(path, 'reference certificate')
        with open(path, encoding='utf-8') as stream:
            doc = yaml.safe_load(stream)
    except InputDataError as err:
        raise CertificateError(str(err)) from err
    except (OSError, UnicodeDecodeError) as err:
        raise CertificateError(f'{path}: cannot read it ({err})') from err
    except yaml.YAMLError as err:
        mark = getattr(err, 'problem_mark', None)
        where = f' at line {mark.line + 1}' if mark is not None else ''
        raise CertificateError(f'{path}: malformed YAML{where}') from err
    try:
        return certificate_from_mapping(doc)
    except CertificateError as err:
        raise CertificateError(f'{path}: {err}') from err


def budget_outputs(result: CalibrationResult, certificate: Optional[Certificate],
                   source: str = '', duration_s: Optional[float] = None,
                   data: Optional[CalibrationData] = None
                   ) -> tuple[Optional[Budget], dict[str, Any]]:
    """Return (budget or None, JSON keys to merge into ``result.to_json_dict()``).

    ``data`` (the fitted samples) and ``duration_s`` go to :func:`build_budget` for the
    residual drift. Without a certificate, or for a fit that failed, there is no budget and
    ``note`` says what the coefficients are relative to.
    """
    if certificate is None or not result.success or result.covariance is None:
        return None, {'note': relative_note(result)}
    budget = build_budget(result, certificate, duration_s, data=data)
    keys = budget.to_json_dict()
    keys['quantities'] = quantity_budget(result, budget)
    keys['note'] = (f'uncertainties include the {certificate.kind} reference certificate '
                    f'{source} (Type B); expanded at k = {budget.coverage_factor:g}')
    return budget, keys


#: The summary's units of its derived quantities -> (factor to SI, SI unit).
_SI_UNITS = {'nT': (1e-9, 'T'), 'ppm': (1e-6, '1'), 'arcsec': (math.radians(1.0 / 3600.0), 'rad'),
             'nT/count': (1e-9, 'T/count'), 'nT/degC': (1e-9, 'T/degC'),
             'nT/h': (1e-9 / 3600.0, 'T/s'), 'ppm/degC': (1e-6, '1/degC'),
             'ppm/h': (1e-6 / 3600.0, '1/s')}


def quantity_budget(result: CalibrationResult, budget: Budget) -> dict[str, dict[str, Any]]:
    """Return the JSON ``quantities``: the summary's derived quantities with their budget.

    Keyed as the summary's budget lines (``offset x``, ``scale y``, ``non-orthogonality xz``;
    Ørsted ``scale S0 2``...): ``value``, ``unit``, ``combined_std`` and
    ``expanded_uncertainty``, in SI (offsets in T, scale errors as fractions, angles in rad;
    counts stay counts).
    """
    values, lines = derived_budget(result, budget)
    combined = np.sqrt(sum(std ** 2 for std in lines.values()))
    out: dict[str, dict[str, Any]] = {}
    for label, unit, start, axes in labelled_quantities(result):
        factor, si_unit = _SI_UNITS.get(unit, (1.0, unit))
        for i, axis in enumerate(axes):
            j = start + i
            out[f'{label} {axis}'] = {
                'value': float(values[j] * factor), 'unit': si_unit,
                'combined_std': float(combined[j] * factor),
                'expanded_uncertainty': float(budget.coverage_factor * combined[j] * factor)}
    return out


def budget_file_keys(budget: Budget, keys: dict[str, Any]) -> dict[str, Any]:
    """Return the keys a calibration file carries of a budget (``save_calibration(extra=)``).

    Those of the JSON (``budget``, ``combined_std``, ``expanded_uncertainty``,
    ``coverage_factor``, ``budget_notes``, ``quantities``; the ``note`` as
    ``uncertainty_note``) and the ``combined_covariance`` beside the file's statistical
    ``covariance`` (SI, the fit's parameter order).
    """
    out = {key: value for key, value in keys.items() if key != 'note'}
    out['uncertainty_note'] = keys.get('note', '')
    out['combined_covariance'] = np.asarray(budget.combined_covariance, dtype=float).tolist()
    return out
