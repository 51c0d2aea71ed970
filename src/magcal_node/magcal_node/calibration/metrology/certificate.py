"""A reference's certificate: the standard uncertainties of a coil, a scalar sensor, a modulus.

A vector calibration is relative to its coil, a modulus calibration to its scalar reference
or to the field modulus it was given (a value, or IGRF at the site: the free mode).
The certificate states how well that reference itself is known (GUM Type B terms), so that
:mod:`.budget` can carry them into the fitted parameters. Every number is a standard
uncertainty (1-sigma) about the reference's nominal behaviour (the coil makes the field it is
commanded to, the scalar magnetometer reads the modulus at the vector sensor):

``kind: coil``
    ``coil_constant_std_ppm`` (x, y, z) [ppm], stored as a fraction;
    ``nonorthogonality_std_rad`` (u1, u2, u3 of the seed's eq. 6) [rad];
    ``residual_field_std_T`` (x, y, z) [T], the field left at zero command;
    ``residual_drift_std_T_per_s`` (x, y, z) [T/s], how fast that residual may move;
    ``field_noise_T`` [T rms per axis] (statistical: it is in the fit's residual, Type A).

``kind: scalar``
    ``accuracy_std_T`` [T], the absolute accuracy of the modulus;
    ``gradient_std_T`` [T], the modulus difference between the scalar and vector sensors;
    ``noise_T`` [T rms] (statistical: it is in the fit's residual, Type A).

``kind: modulus``
    ``modulus_std_T`` [T], how well the field modulus a fit was made against is known: a
    value given (``--field 50uT``), or IGRF-14 at the site and date, whose error there is the
    crustal field, the diurnal variation and the model's own (typically 100 to 300 nT, far
    more near a magnetic anomaly or in a building).

:func:`certificate_from_mapping` checks a mapping read from a file (the YAML reading is the
caller's: this package imports numpy and scipy only) and raises :class:`CertificateError`
with one line naming what is wrong.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, Mapping, Union

import numpy as np
from numpy.typing import NDArray

from ..errors import CertificateError

PPM = 1e-6


def _vector(value: Any, name: str) -> NDArray[np.float64]:
    """Return three finite non-negative numbers as an array, or raise CertificateError."""
    if not isinstance(value, (list, tuple)) or len(value) != 3:
        raise CertificateError(f'{name} must be a list of 3 numbers, not {value!r}')
    out = np.array([_number(v, name) for v in value])
    return out


def _number(value: Any, name: str) -> float:
    """Return a finite non-negative number, or raise CertificateError."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise CertificateError(f'{name} must be a number, not {value!r}')
    number = float(value)
    if not math.isfinite(number) or number < 0.0:
        raise CertificateError(f'{name} must be a finite standard uncertainty >= 0, '
                               f'not {value!r}')
    return number


@dataclasses.dataclass(frozen=True)
class CoilCertificate:
    """Standard uncertainties of a three-axis coil (SI; the coil constants as fractions)."""

    #: Relative coil constant error of each axis, 1-sigma [1] (1e-4 is 100 ppm).
    coil_constant_std: NDArray[np.float64]
    #: Non-orthogonality angles u1, u2, u3 of the coil axes (seed eq. 6), 1-sigma [rad].
    nonorthogonality_std_rad: NDArray[np.float64]
    #: Residual field at zero command, per axis, 1-sigma [T].
    residual_field_std_T: NDArray[np.float64]
    #: Drift rate of the residual field, per axis, 1-sigma [T/s].
    residual_drift_std_T_per_s: NDArray[np.float64]
    #: White field noise, rms per axis [T].
    field_noise_T: float = 0.0

    kind = 'coil'


@dataclasses.dataclass(frozen=True)
class ScalarCertificate:
    """Standard uncertainties of a scalar (modulus) reference magnetometer [T]."""

    #: Absolute accuracy of the modulus, 1-sigma [T].
    accuracy_std_T: float
    #: Modulus difference between the scalar and the vector sensor positions, 1-sigma [T].
    gradient_std_T: float
    #: Noise of one reading, rms [T].
    noise_T: float = 0.0

    kind = 'scalar'


@dataclasses.dataclass(frozen=True)
class ModulusCertificate:
    """The standard uncertainty of a field modulus given as the reference (a value, IGRF) [T]."""

    #: The field modulus's error, 1-sigma [T].
    modulus_std_T: float

    kind = 'modulus'


Certificate = Union[CoilCertificate, ScalarCertificate, ModulusCertificate]
#: The certificate kinds, each a reference a fit can be made against.
KINDS = ('coil', 'scalar', 'modulus')

_COIL_KEYS = {'coil_constant_std_ppm', 'nonorthogonality_std_rad', 'residual_field_std_T',
              'residual_drift_std_T_per_s', 'field_noise_T'}
_SCALAR_KEYS = {'accuracy_std_T', 'gradient_std_T', 'noise_T'}
_KEYS = {'coil': _COIL_KEYS, 'scalar': _SCALAR_KEYS, 'modulus': {'modulus_std_T'}}
_OPTIONAL = {'field_noise_T', 'noise_T', 'residual_drift_std_T_per_s'}


def certificate_from_mapping(doc: Any) -> Certificate:
    """Return the certificate a mapping describes (``kind: coil``, ``scalar`` or ``modulus``).

    Raises :class:`CertificateError` (one line) for a non-mapping, an unknown kind, unknown
    or missing keys, and values that are not finite non-negative numbers of the right shape.
    """
    if not isinstance(doc, Mapping):
        raise CertificateError('a certificate is a mapping with kind: coil, scalar or '
                               'modulus')
    kind = doc.get('kind')
    if kind not in KINDS:
        raise CertificateError(f'kind must be coil or scalar (an instrument) or modulus (a '
                               f'field modulus given), not {kind!r}')
    allowed = _KEYS[kind]
    keys = set(doc) - {'kind'}
    unknown = sorted(str(k) for k in keys - allowed)
    if unknown:
        raise CertificateError(f'unknown key(s) for a {kind} certificate: {", ".join(unknown)}')
    missing = sorted(allowed - _OPTIONAL - keys)
    if missing:
        raise CertificateError(f'missing key(s) of a {kind} certificate: {", ".join(missing)}')
    if kind == 'coil':
        drift = doc.get('residual_drift_std_T_per_s', [0.0, 0.0, 0.0])
        return CoilCertificate(
            coil_constant_std=_vector(doc['coil_constant_std_ppm'],
                                      'coil_constant_std_ppm') * PPM,
            nonorthogonality_std_rad=_vector(doc['nonorthogonality_std_rad'],
                                             'nonorthogonality_std_rad'),
            residual_field_std_T=_vector(doc['residual_field_std_T'], 'residual_field_std_T'),
            residual_drift_std_T_per_s=_vector(drift, 'residual_drift_std_T_per_s'),
            field_noise_T=_number(doc.get('field_noise_T', 0.0), 'field_noise_T'))
    if kind == 'modulus':
        return ModulusCertificate(modulus_std_T=_number(doc['modulus_std_T'], 'modulus_std_T'))
    return ScalarCertificate(
        accuracy_std_T=_number(doc['accuracy_std_T'], 'accuracy_std_T'),
        gradient_std_T=_number(doc['gradient_std_T'], 'gradient_std_T'),
        noise_T=_number(doc.get('noise_T', 0.0), 'noise_T'))
