"""The warnings a fit can carry: code -> message template (like scipy's TERMINATION_MESSAGES).

A result's ``warnings`` are the texts, ``warning_codes`` their codes in the same order: a
caller tests a code, never a text. :func:`warning` fills a template; the fields are named in
each template (tesla, degrees Celsius and seconds where they carry a unit).
"""

from __future__ import annotations

import dataclasses

#: Code -> message template (``str.format`` fields).
WARNING_MESSAGES: dict[str, str] = {
    'field_overrides_reference': 'field overrides the reference_scalar column',
    'units_suspect': ('median |raw| = {median:.3g} read as tesla looks like {unit} (the '
                      'expected field is {field:.3g} T): check the units (e.g. --units {unit})'),
    'reference_modulus_contradicted': '{count} samples left out: {kind} ({detail})',
    'reference_sign_contradicted': '{count} samples left out: {kind} ({detail})',
    'reference_field_contradicted': '{count} samples left out: {kind} ({detail})',
    'variable_absent': 'no {variable} in the data: dropped {names}',
    'term_dropped': 'dropped {term}: {reason}',
    'interval_edge': ('bisection ended outside the initial interval of {names} (widen the '
                      'intervals)'),
    'low_coverage': 'field directions cover only {percent:.0f} % of the sphere',
    'many_rejected': '{rejected} of {total} samples rejected as outliers',
    # Advice after a fit (:mod:`.advice`).
    'model_suggested': ('the residual is {excess:.3g} x the noise floor, and {share:.0f} % of '
                        'its variance follows the {variables}, which {model} does not model: '
                        '--model {suggested} describes them (its terms alone leave about '
                        '{left:.2g} T rms, noise floor {floor:.2g} T)'),
    # What the calibration node's step accumulator left out (appended to the fit's own).
    'scalar_silent_steps': ('the scalar reference sent nothing during {count} steps (first: '
                            'step {first}): they are left out'),
    'short_steps': ('{count} settled steps had fewer than {minimum} readings (first: step '
                    '{first}) and are left out: readings were lost on the way, or the dwell '
                    'is too short'),
    'other_frame': ('{count} readings of another sensor frame than {frame!r} were left out '
                    '(did the frame_id change mid-run?)'),
    'time_jump': ('{count} readings were left out: the sensor clock jumped from {before:.3f} s '
                  'to {after:.3f} s'),
    'duplicate_stamps': '{count} readings repeated the stamp of another and were left out',
    # A fit in operation (:mod:`.operation.fit`).
    'channel_constant': ('channel {name} ({source}) {reason}: its coupling c_{name} is not '
                         'determined and is left out'),
    'delay_undetermined': ('the delay of channel {name} is not determined (its load does not '
                           'change enough within +-{limit:g} s): held at 0 s'),
    'delay_at_limit': ('the delay of channel {name} ended at {delay:.3g} s, the edge of the '
                       'search (+-{limit:g} s): the true delay may lie beyond it (widen '
                       'max_delay_s)'),
    'attitude_std_estimated': ('the residual shows an attitude error of {seen:.3g} rad per axis, '
                               'more than the {given:.3g} rad given: the weights take the '
                               "residual's"),
    'attitude_geometry': 'the attitudes do not determine {names}',
    'regressor_span': ('{count} readings were left out: channel {name} covers only '
                       '{start:.3f} s to {end:.3f} s'),
    'reference_std_exceeds_residual': (
        'the attitude std ({attitude:.3g} rad) and field-model std ({model:.3g} T) alone '
        'explain more than the residual: they are overstated, and the raw noise is floored'),
    'correlated_residual': ("the residuals are correlated in time (the blocks' scores carry "
                            '{ratio:.3g} x the variance the noise model gives: a drifting '
                            'attitude bias, or a field the model lacks): the 1-sigma come '
                            'from the blocks'),
    'mounting_ambiguous': ('the mounting is not clearly {name}: {other} fits nearly as well '
                           '(confidence ratio {ratio:.3g}, below 2)'),
}


@dataclasses.dataclass(frozen=True)
class FitWarning:
    """One warning of a fit: its code (a key of :data:`WARNING_MESSAGES`) and its text."""

    code: str
    text: str


def warning(code: str, **fields) -> FitWarning:
    """Return the warning ``code`` with its template filled from ``fields``."""
    return FitWarning(code, WARNING_MESSAGES[code].format(**fields))
