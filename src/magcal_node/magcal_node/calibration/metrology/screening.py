"""Screening the references: samples whose reference the fitted model contradicts.

A wrong coil command (a step announced as 5 uT while the coil made 50 uT, an axis commanded
with its sign swapped, a coil that made another field than the one it announced) is found
*after* a robust fit, by each sample's residual against the model: the commanded vector for
a vector fit, the reference modulus for a scalar or Ørsted fit. Comparing the uncalibrated
``|raw|`` with the reference instead would turn away exactly the sensors that need
calibrating (large hard-iron offsets, gains far from one).

A sample is contradicted when its calibrated field is further from its reference than both
``GROSS_FRACTION`` of the typical reference modulus and the rejection cut in noise units:
a gross error, not a noisy sample (those stay with the robust fit's own rejection). More than
``MAX_FRACTION`` of the samples contradicted means no model explains the data.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
from numpy.typing import NDArray

from ..warning_codes import FitWarning, warning

#: A reference this far from the calibrated field (fraction of the typical modulus) is wrong.
GROSS_FRACTION = 0.02
#: More contradicted samples than this fraction: the references as a whole are wrong.
MAX_FRACTION = 0.1
#: A sample whose field and reference are this close in direction [rad] differs in modulus.
_SAME_DIRECTION = math.radians(10.0)

#: Kinds of contradiction and what the warning says of them.
KINDS = {
    'modulus': 'their reference modulus contradicts the measured one',
    'sign': 'one component of their reference has the wrong sign (a coil axis with its sign '
            'swapped?)',
    'field': 'the field measured is not the reference (a coil that made another field than '
             'the one it announced?)',
}


@dataclasses.dataclass(frozen=True)
class Screening:
    """The samples a fit's model contradicts, each with its kind and a one-line detail."""

    contradicted: NDArray[np.bool_]
    kinds: dict[int, str]
    details: dict[int, str]

    @property
    def count(self) -> int:
        """Return the number of contradicted samples."""
        return int(np.count_nonzero(self.contradicted))

    def warnings(self) -> list[str]:
        """Return one warning per kind found, naming its count and its first sample."""
        return [w.text for w in self.fit_warnings()]

    def fit_warnings(self) -> list[FitWarning]:
        """Return :meth:`warnings` with their codes (``reference_<kind>_contradicted``)."""
        out = []
        for kind, text in KINDS.items():
            found = sorted(i for i, k in self.kinds.items() if k == kind)
            if found:
                out.append(warning(f'reference_{kind}_contradicted', count=len(found),
                                   kind=text, detail=self.details[found[0]]))
        return out

    def refusal(self, n_samples: int) -> str:
        """Return the one-line refusal of data whose references are wrong as a whole."""
        first = min(self.kinds)
        return (f'{self.count} of {n_samples} samples have a reference that contradicts the '
                f'fitted model ({KINDS[self.kinds[first]]}; {self.details[first]}): the '
                'reference fields are wrong')


def _tolerance(reference_modulus: NDArray[np.float64], noise_t: NDArray[np.float64],
               cut: float) -> NDArray[np.float64]:
    typical = float(np.median(reference_modulus))
    return np.maximum(GROSS_FRACTION * typical, cut * noise_t)


def screen_vectors(calibrated: NDArray[np.float64], reference: NDArray[np.float64],
                   noise_t: NDArray[np.float64], cut: float) -> Screening:
    """Judge each sample's calibrated field [T] against its reference vector [T].

    ``noise_t`` (N,) is the per-component noise std of the calibrated field [T]; the norm of
    the residual is compared with ``cut * sqrt(3) * noise_t``.
    """
    error = np.linalg.norm(calibrated - reference, axis=1)
    ref_mod = np.linalg.norm(reference, axis=1)
    cal_mod = np.linalg.norm(calibrated, axis=1)
    tolerance = _tolerance(ref_mod, math.sqrt(3.0) * noise_t, cut)
    bad = error > tolerance
    kinds: dict[int, str] = {}
    details: dict[int, str] = {}
    for i in np.flatnonzero(bad):
        i = int(i)
        cos = float(calibrated[i] @ reference[i]) / max(cal_mod[i] * ref_mod[i], 1e-300)
        flips = []
        for axis in range(3):
            flipped = reference[i].copy()
            flipped[axis] = -flipped[axis]
            flips.append(float(np.linalg.norm(calibrated[i] - flipped)))
        axis = int(np.argmin(flips))
        if math.acos(min(max(cos, -1.0), 1.0)) < _SAME_DIRECTION:
            kinds[i] = 'modulus'
            details[i] = (f'sample {i}: reference {ref_mod[i]:.4g} T, measured '
                          f'{cal_mod[i]:.4g} T')
        elif flips[axis] <= tolerance[i]:
            kinds[i] = 'sign'
            details[i] = (f'sample {i}: the {"xyz"[axis]} component, reference '
                          f'{reference[i, axis]:.4g} T, measured {calibrated[i, axis]:.4g} T')
        else:
            kinds[i] = 'field'
            details[i] = (f'sample {i}: {error[i]:.4g} T from its reference of '
                          f'{ref_mod[i]:.4g} T')
    return Screening(contradicted=bad, kinds=kinds, details=details)


def screen_moduli(calibrated: NDArray[np.float64], reference_modulus: NDArray[np.float64],
                  noise_t: NDArray[np.float64], cut: float) -> Screening:
    """Judge each sample's calibrated modulus [T] against its reference modulus [T]."""
    cal_mod = np.linalg.norm(calibrated, axis=1)
    bad = np.abs(cal_mod - reference_modulus) > _tolerance(reference_modulus, noise_t, cut)
    kinds = {int(i): 'modulus' for i in np.flatnonzero(bad)}
    details = {i: f'sample {i}: reference {reference_modulus[i]:.4g} T, measured '
                  f'{cal_mod[i]:.4g} T' for i in kinds}
    return Screening(contradicted=bad, kinds=kinds, details=details)
