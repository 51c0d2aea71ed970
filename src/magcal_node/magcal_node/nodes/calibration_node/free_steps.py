"""The calibration node's ``steps`` parameter: coil steps (default) or free readings.

With ``steps:=free`` every MagneticField reading goes into a bounded sample set
(:mod:`magcal_node.calibrator.free_mode`, held by the node's engine), ``~/get_calibration`` fits
the kept samples with the ``scalar`` estimator against the modulus (``field_T``, IGRF-14 at
the ``site_*`` parameters, or the ``scalar_field`` topic with ``reference:=scalar``), and
``~/status`` carries ``coverage_cells`` (kept samples per cell of the 48-cell grid) and names
the directions still missing. With ``steps:=coil`` a node that gets readings while no
``field_command`` publisher exists for 10 s says so and suggests ``steps:=free``.

Free mode keeps no journal (a restart starts a new set: turning the sensor again takes a
minute).
"""

from __future__ import annotations

import math
from typing import Any, Callable, Optional

from ...calibration.errors import MagcalError
from ...calibrator.free_mode import free_reference, FreeSamples
from ...ros.node_support import ParameterRow

#: Values of the ``steps`` parameter.
STEPS = ('coil', 'free')

#: The free-mode parameters (all read-only), as declare_table.
FREE_PARAMETERS = (
    ParameterRow('steps', 'coil',
                 "'coil': samples are coil steps (field_command); 'free': every reading of a "
                 'sensor turned by hand is a candidate sample, fitted against the modulus.'),
    ParameterRow('site_latitude_deg', math.nan,
                 'free mode: the site latitude [deg] for an IGRF-14 modulus (NaN: use '
                 'field_T).'),
    ParameterRow('site_longitude_deg', math.nan,
                 'free mode: the site longitude [deg] for an IGRF-14 modulus.'),
    ParameterRow('site_altitude_m', 0.0, 'free mode: the site altitude [m].'),
    ParameterRow('date', '',
                 'free mode: the date of the IGRF-14 evaluation, YYYY-MM-DD (empty: today, '
                 'UTC).'),
    ParameterRow('inclination_deg', math.nan,
                 'free mode with field_T: the inclination [deg, positive down] that names '
                 'missing directions up or down (NaN: unknown; with a site, IGRF gives it).'),
    ParameterRow('max_rate_rad_s', 2.0,
                 'free mode: readings taken while turning faster than this [rad/s] are left '
                 'out.'),
)


def free_samples(param: Callable[[str], Any]) -> Optional[FreeSamples]:
    """Return the free-mode samples for ``steps:=free`` (None for coil); MagcalError if bad.

    ``param(name)``: the node's parameter values.
    """
    steps = param('steps')
    if steps not in STEPS:
        raise MagcalError(f"steps must be 'coil' or 'free', got {steps!r}")
    if steps == 'coil':
        return None
    reference = free_reference(
        param('reference'), float(param('field_T')), float(param('site_latitude_deg')),
        float(param('site_longitude_deg')), float(param('site_altitude_m')), param('date'),
        float(param('inclination_deg')))
    return FreeSamples(reference, frame_id=param('frame_id'),
                       max_rate_rad_s=float(param('max_rate_rad_s')))
