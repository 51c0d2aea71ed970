"""The summary lines of a fit in operation: mounting, interference terms, held-out figures.

Couplings in nT per channel unit (counts per unit for counts), delays in ms, residuals in nT,
heading errors in degrees, each estimate to the precision its 1-sigma supports.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

from .precision import format_estimate, format_sigma, format_value, NOT_AVAILABLE

if TYPE_CHECKING:
    from ..result import CalibrationResult


def _nt(value) -> str:
    if value is None or not math.isfinite(float(value)):
        return NOT_AVAILABLE
    return f'{format_value(float(value) * 1e9, 4)} nT'


def mounting_text(result: 'CalibrationResult') -> list[str]:
    """Return the ``mounting`` line of a fit in operation (none without a mounting)."""
    m = result.mounting
    if not m:
        return []
    parts = [f"mounting (sensor to body, {m.get('convention', '?')} sensor axes): "
             f"{m.get('name')}"]
    ids = []
    if m.get('ardupilot_orient') is not None:
        ids.append(f"ArduPilot COMPASS_ORIENT {m['ardupilot_orient']}")
    if m.get('px4_rot') is not None:
        ids.append(f"PX4 CAL_MAGn_ROT {m['px4_rot']}")
    if ids:
        parts.append(f" ({', '.join(ids)})")
    parts.append(f", {format_value(float(m.get('angle_off_deg', math.nan)), 2)} deg off it; "
                 f"confidence {format_value(float(m.get('confidence_ratio', math.nan)), 3)}")
    if m.get('second_name'):
        parts.append(f" (next best {m['second_name']})")
    rpy = m.get('rpy_deg')
    if rpy is not None:
        parts.append('; roll, pitch, yaw ' + ', '.join(format_value(float(v), 4) for v in rpy)
                     + ' deg')
    std = m.get('rotation_std_deg')
    if std is not None:
        parts.append(' (1-sigma about body x, y, z: '
                     + ', '.join(format_sigma(float(v)) for v in std) + ' deg)')
    return [''.join(parts)]


def interference_text(result: 'CalibrationResult') -> list[str]:
    """Return one line per interference term: coupling per axis and delay, with 1-sigma."""
    lines = []
    counts = result.units == 'counts'
    scale, raw_unit = (1.0, 'count') if counts else (1e9, 'nT')
    for term in result.interference:
        unit = f'{raw_unit}/{term.unit}' if term.unit not in ('', '1') else raw_unit
        axes = ', '.join(
            f'{axis} ' + format_estimate(term.coefficient[i] * scale,
                                         term.coefficient_std[i] * scale)
            for i, axis in enumerate('xyz'))
        if math.isfinite(term.delay_std_s):
            delay = f'delay {format_estimate(term.delay_s * 1e3, term.delay_std_s * 1e3)} ms'
        else:
            delay = f'delay held at {format_value(term.delay_s * 1e3, 3)} ms'
        lines.append(f'interference {term.name} ({term.source}) [{unit}]: {axes}; {delay}')
    return lines


def operation_text(result: 'CalibrationResult') -> list[str]:
    """Return the held-out residual, heading error and reference-share lines."""
    op = result.operation
    if not op:
        return []
    blocks = op.get('heldout_blocks', 0)
    lines = []
    if blocks:
        lines.append(f'held-out residual ({blocks} time blocks): '
                     f"{_nt(op.get('heldout_rms_T'))} with the interference terms, "
                     f"{_nt(op.get('heldout_rms_without_interference_T'))} without")
    before, after = op.get('heading_error_before_deg'), op.get('heading_error_after_deg')
    if before is not None and after is not None:
        lines.append(f'heading error (rms over the data): {format_value(float(before), 3)} '
                     f'deg before, {format_value(float(after), 3)} deg after calibration')
    text = (f"residual shares: attitude {_nt(op.get('attitude_share_T'))}, field model "
            f"{_nt(op.get('field_model_share_T'))}, raw noise {_nt(op.get('noise_share_T'))}")
    seen = op.get('attitude_std_from_residual_rad')
    if seen is not None and math.isfinite(float(seen)):
        text += (f'; the residual shows an attitude error of '
                 f'{format_value(math.degrees(float(seen)), 2)} deg per axis')
    lines.append(text)
    lines.extend(reference_error_lines(op))
    return lines


def reference_error_lines(op: dict) -> list[str]:
    """Return the lines of the reference's errors the fit estimated (the nuisance)."""
    lines = []
    field = op.get('field_model_error_T')
    if field is not None:
        error = ', '.join(f'{_nt(v)}' for v in field)
        lines.append(f'field model error estimated (east, north, up): {error}; '
                     f"along the field ± {_nt(op.get('field_model_error_along_std_T'))} "
                     "(only its prior bounds it: a gain of the model's modulus), across "
                     f"± {_nt(op.get('field_model_error_across_std_T'))}")
    bias = op.get('attitude_bias_rms_rad')
    if bias is not None:
        rms = ', '.join(format_value(math.degrees(float(v)), 2) for v in bias)
        knots = int(op.get('attitude_bias_knots', 0))
        spacing = float(op.get('attitude_bias_spacing_s', math.inf))
        where = (f'on {knots} knots {format_value(spacing, 3)} s apart' if knots > 1
                 else 'constant')
        lines.append(f"attitude bias estimated ({op.get('attitude_bias_frame')} frame), rms "
                     f'per axis {rms} deg, {where}')
    return lines


def operation_lines(result: 'CalibrationResult') -> list[str]:
    """Return every summary line of a fit in operation (none for another fit)."""
    if result.method != 'attitude':
        return []
    return mounting_text(result) + interference_text(result) + operation_text(result)
