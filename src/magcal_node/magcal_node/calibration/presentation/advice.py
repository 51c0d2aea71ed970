"""Advice after a fit: which ``--model`` would describe a residual far above the noise.

A static fit (``linear12``, ``orsted9``) of data whose temperatures vary, or that span time,
leaves the temperature and time dependence of the sensor (the Ørsted terms of eq. 7: ``bA``,
``SA`` with the electronics temperature, ``SS`` with the sensor temperature, ``bt``, ``St`` with
time) in its residual. :func:`model_advice` tests that on the fit's own residual: it regresses
the modulus residual ``|M (raw - b)| - |B_ref|`` [T] on the first-order effect of those terms
(an offset change along the field direction ``u``: ``v u_i``; a scale change: ``v u_i^2 |B|``,
for each varying quantity ``v``, with the static terms beside them) and, when they explain
most of the residual's variance, names the model with its expected residual.

It does not refit: the fit's numbers stay as they are, and the advice is one warning
(``model_suggested``) with its figures. It costs one least-squares solve over at most
:data:`MAX_SAMPLES` samples (evenly strided through a larger set), and nothing when the
residual is at the noise.
"""

from __future__ import annotations

from typing import Optional

import numpy as np
from numpy.typing import NDArray

from ..inputs.data import CalibrationData
from ..models.catalog import is_orsted
from ..result import CalibrationResult
from ..warning_codes import FitWarning, warning

#: A residual rms above this many noise floors is worth explaining (the summary's note).
FAR_ABOVE_NOISE = 2.0
#: A temperature that varies by less than this [degC] is not a candidate.
MIN_TEMPERATURE_SPAN_C = 1.0
#: The share of the residual's variance the Ørsted terms must explain to be named.
MIN_EXPLAINED = 0.75
#: Samples further than this many scaled MADs from the median residual are left out (outliers
#: the robust fit rejected).
OUTLIER_MADS = 8.0
#: The regression takes at most this many samples, evenly spaced in the data's order.
MAX_SAMPLES = 20000

SUGGESTED_MODEL = 'orsted'


def _varying(data: CalibrationData) -> list[tuple[str, NDArray[np.float64], bool, bool]]:
    """Return (name, centred values, has offset terms, has scale terms) of each candidate.

    As in eq. 7: the electronics temperature moves offsets (``bA``) and scales (``SA``), the
    sensor temperature the scales (``SS``), time both (``bt``, ``St``).
    """
    out = []
    for name, values, offset in (('electronics temperature', data.temperature_electronics,
                                  True),
                                 ('sensor temperature', data.temperature_sensor, False)):
        if values is None:
            continue
        values = np.asarray(values, dtype=float)
        if np.all(np.isfinite(values)) and np.ptp(values) >= MIN_TEMPERATURE_SPAN_C:
            out.append((name, values - values.mean(), offset, True))
    if data.time is not None:
        time = np.asarray(data.time, dtype=float)
        if np.all(np.isfinite(time)) and np.ptp(time) > 0.0:
            out.append(('time', time - time.mean(), True, True))
    return out


def _reference_modulus(data: CalibrationData, result: CalibrationResult
                       ) -> Optional[NDArray[np.float64]]:
    n = data.raw.shape[0]
    if data.reference_vector is not None:
        return np.linalg.norm(np.asarray(data.reference_vector, dtype=float), axis=1)
    if data.reference_scalar is not None:
        return np.asarray(data.reference_scalar, dtype=float)
    if result.field:
        return np.full(n, float(result.field))
    return None


def explained_share(data: CalibrationData, result: CalibrationResult,
                    varying: list[tuple[str, NDArray[np.float64], bool, bool]]
                    ) -> tuple[float, float]:
    """Return (share of the residual's variance explained, rms [T] left) by ``varying``.

    The share is that of the modulus residual's variance the static and the ``varying``
    terms explain together, over the samples within :data:`OUTLIER_MADS`; the rms is what
    they leave. NaN, NaN when the residual cannot be formed (no reference modulus, too few
    samples).
    """
    modulus = _reference_modulus(data, result)
    if modulus is None:
        return float('nan'), float('nan')
    raw = np.asarray(data.raw, dtype=float)
    pick = slice(None)
    if raw.shape[0] > MAX_SAMPLES:
        pick = np.linspace(0, raw.shape[0] - 1, MAX_SAMPLES).astype(int)
    modulus = modulus[pick]
    varying = [(name, values[pick], offset, scale) for name, values, offset, scale in varying]
    calibrated = np.asarray(result.matrix) @ (raw[pick] - np.asarray(result.offset)).T
    size = np.linalg.norm(calibrated, axis=0)
    residual = size - modulus
    direction = calibrated / np.where(size > 0.0, size, 1.0)
    columns = [direction, direction ** 2 * size]  # the static offsets and scales
    for _, values, offset, scale in varying:
        if offset:
            columns.append(direction * values)
        if scale:
            columns.append(direction ** 2 * size * values)
    design = np.vstack(columns).T
    keep = np.all(np.isfinite(design), axis=1) & np.isfinite(residual)
    centre = np.median(residual[keep])
    mad = 1.4826 * np.median(np.abs(residual[keep] - centre))
    if mad > 0.0:
        keep &= np.abs(residual - centre) <= OUTLIER_MADS * mad
    design, residual = design[keep], residual[keep]
    if residual.size <= 2 * design.shape[1]:
        return float('nan'), float('nan')
    scale = np.linalg.norm(design, axis=0)
    design = design / np.where(scale > 0.0, scale, 1.0)
    coefficients = np.linalg.lstsq(design, residual, rcond=None)[0]
    left = residual - design @ coefficients
    before = float(residual @ residual)
    if before <= 0.0:
        return float('nan'), float('nan')
    return 1.0 - float(left @ left) / before, float(np.sqrt(np.mean(left ** 2)))


def model_advice(data: CalibrationData, result: CalibrationResult) -> Optional[FitWarning]:
    """Return the ``model_suggested`` warning for ``result`` of ``data``, or None.

    Given when the model is static (``linear12`` or ``orsted9``), the residual rms is above
    :data:`FAR_ABOVE_NOISE` noise floors, a temperature varies by at least
    :data:`MIN_TEMPERATURE_SPAN_C` or the samples span time, and the Ørsted terms of those
    quantities explain at least :data:`MIN_EXPLAINED` of the residual's variance.
    """
    static = result.model == 'linear12' or is_orsted(result.model)
    if not static or result.model == SUGGESTED_MODEL:
        return None
    if not (result.success and result.noise_floor > 0.0
            and np.isfinite(result.residual_rms)):
        return None
    excess = result.residual_rms / result.noise_floor
    if excess <= FAR_ABOVE_NOISE:
        return None
    varying = _varying(data)
    if not varying:
        return None
    share, left = explained_share(data, result, varying)
    if not share >= MIN_EXPLAINED:
        return None
    names = [name for name, *_ in varying]
    listed = ' and '.join([', '.join(names[:-1]), names[-1]] if len(names) > 1 else names)
    return warning('model_suggested', excess=excess, model=result.model,
                   share=100.0 * share, variables=listed,
                   suggested=SUGGESTED_MODEL, left=left, floor=result.noise_floor)


def advise(data: CalibrationData, result: CalibrationResult) -> CalibrationResult:
    """Add :func:`model_advice`'s warning to ``result`` (in place) when it has one; return it."""
    item = model_advice(data, result)
    if item is not None:
        result.add_warning(item)
    return result
