"""The calibration node's ``steps`` parameter: coil steps (default) or free readings.

A mixin of :class:`magcal_node.nodes.calibration_node.node.CalibrationNode` (kept apart so the coil
plumbing stays as it was). With ``steps:=free`` every MagneticField reading goes into a
bounded sample set (:mod:`magcal_node.calibrator.free_mode`), ``~/get_calibration`` fits the kept
samples with the ``scalar`` estimator against the modulus (``field_T``, IGRF-14 at the
``site_*`` parameters, or the ``scalar_field`` topic with ``reference:=scalar``), and
``~/status`` carries ``coverage_cells`` (kept samples per cell of the 48-cell grid) and
names the directions still missing. With ``steps:=coil`` a node that gets readings while no
``field_command`` publisher exists for 10 s says so and suggests ``steps:=free``.

Free mode keeps no journal (a restart starts a new set: turning the sensor again takes a
minute).
"""

from __future__ import annotations

import dataclasses
import math
from typing import Optional

import numpy as np

from ...calibration.errors import MagcalError
from ...calibrator.free_mode import CoilWatch, free_reference, FreeSamples
from ...ros.node_support import declare_table

#: Values of the ``steps`` parameter.
STEPS = ('coil', 'free')

#: The free-mode parameters (all read-only): (name, default, description), as declare_table.
FREE_PARAMETERS = (
    ('steps', 'coil',
     "'coil': samples are coil steps (field_command); 'free': every reading of a sensor "
     'turned by hand is a candidate sample, fitted against the modulus.'),
    ('site_latitude_deg', math.nan,
     'free mode: the site latitude [deg] for an IGRF-14 modulus (NaN: use field_T).'),
    ('site_longitude_deg', math.nan,
     'free mode: the site longitude [deg] for an IGRF-14 modulus.'),
    ('site_altitude_m', 0.0, 'free mode: the site altitude [m].'),
    ('date', '',
     'free mode: the date of the IGRF-14 evaluation, YYYY-MM-DD (empty: today, UTC).'),
    ('inclination_deg', math.nan,
     'free mode with field_T: the inclination [deg, positive down] that names missing '
     'directions up or down (NaN: unknown; with a site, IGRF gives it).'),
    ('max_rate_rad_s', 2.0,
     'free mode: readings taken while turning faster than this [rad/s] are left out.'),
)


class FreeModeMixin:
    """The free-mode parts of the calibration node (see the module docstring)."""

    def _declare_free_parameters(self) -> None:
        """Declare ``steps`` and the site of an IGRF reference (read-only)."""
        declare_table(self, FREE_PARAMETERS)
        self._coil_watch = CoilWatch()

    def _make_free_samples(self) -> Optional[FreeSamples]:
        """Return the free-mode state for ``steps:=free`` (None for coil); MagcalError if bad."""
        steps = self._param('steps')
        if steps not in STEPS:
            raise MagcalError(f"steps must be 'coil' or 'free', got {steps!r}")
        if steps == 'coil':
            return None
        reference = free_reference(
            self._param('reference'), float(self._param('field_T')),
            float(self._param('site_latitude_deg')), float(self._param('site_longitude_deg')),
            float(self._param('site_altitude_m')), self._param('date'),
            float(self._param('inclination_deg')))
        free = FreeSamples(reference, frame_id=self._param('frame_id'),
                           max_rate_rad_s=float(self._param('max_rate_rad_s')))
        return free

    def _on_free_readings(self, msgs: list, stamps, raw, covariance) -> None:
        """Take a batch of readings into the sample set; correct it with the calibration."""
        with self._lock:
            for msg, stamp, value in zip(msgs, stamps, raw):
                if self._journal is not None:
                    self._journal.reading(stamp, value, msg.header.frame_id)
                self._free.add_reading(stamp, value, msg.header.frame_id)
            correction = self._correction
            if self._state == 'waiting':
                self._set_state('accumulating', 'readings arriving')
        if correction is not None:
            keep = np.isfinite(raw).all(axis=1)
            self._publish_corrected(msgs, stamps, raw, covariance, keep, correction)

    def _fit_free(self, model: str, method: str) -> tuple[bool, str]:
        """Fit the kept samples against the modulus (worker thread)."""
        method = 'scalar' if method == 'auto' else method
        with self._lock:
            free = self._free
            missing = free.missing()
            data = None
            if missing is None:
                try:
                    data = free.data()
                except MagcalError as err:
                    missing = str(err)
            counts = dataclasses.replace(self._accumulator.counts)
            if missing is None:
                self._set_state('fitting', f'fitting {model} with {method} on '
                                f'{data.n_samples} kept samples')
        if missing is not None:
            return self._fit_failed(model, method, missing)
        reference = free.reference
        return self._fit_data(data, model, method, reference.field_T,
                              'scalar' if reference.kind == 'scalar' else 'field', [],
                              counts, None, [])

    def _mode_status(self, msg, coil_text: str) -> str:
        """Fill the free-mode status fields; return the status message (lock held)."""
        free = self._free
        if free is None:
            hint = self._coil_watch.hint(
                self._wall.now().nanoseconds * 1e-9, self._accumulator.counts.readings,
                self.count_publishers(self.resolve_topic_name('field_command')),
                self._accumulator.sequence_id is not None)
            return f'{coil_text}; {hint}' if hint else coil_text
        cells = free.samples.coverage_cells()
        msg.coverage_cells = [int(c) for c in cells]
        msg.coverage = float(np.count_nonzero(cells)) / len(cells)
        msg.samples = len(free.samples)
        msg.samples_rejected = int(free.samples.counts['fast'] + free.other_frame
                                   + free.samples.counts['non_finite']
                                   + free.samples.counts['out_of_order'])
        msg.scalar_readings = free.scalar.count
        msg.header.frame_id = free.samples.frame_id
        turn = free.missing_text()
        return (f'{self._state_message}; {free.status_text()}; '
                + (f'next: {turn}' if turn else 'every direction has samples'))
