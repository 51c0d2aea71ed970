"""The calibration node's coil-free mode (``steps:=free``), without ROS.

Every ``sensor_msgs/MagneticField`` reading goes into a bounded
:class:`~magcal_node.calibration.inputs.sample_set.SampleSet`; the fit is the ``scalar`` one of the
kept samples against the field's modulus:

- ``reference: field``: a constant modulus, ``field_T`` [T], or IGRF-14 at the site
  (``site_latitude_deg``, ``site_longitude_deg``, ``site_altitude_m``, ``date``; computed once
  by :func:`magcal_node.field.reference_field.reference_modulus`, as ``magcal fit --field igrf``
  does), whose inclination then names the missing directions up/down.
- ``reference: scalar``: the ``scalar_field`` topic; each kept sample takes the scalar
  reference interpolated at its stamp from :class:`ScalarSeries` (one mean per second, so its
  memory grows by 24 bytes a second of a run, and halves its resolution past ``max_bins``).

Also :class:`CoilWatch`: a coil-mode node that gets readings but no ``field_command``
publisher for ``COIL_HINT_AFTER_S`` suggests ``steps:=free``.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Optional

import numpy as np

from ..calibration import CalibrationData
from ..calibration.errors import InputDataError, MagcalError
from ..calibration.inputs.sample_set import SampleSet
from ..ingest.accumulator import take_frame

#: Wall seconds of readings without any field_command publisher before the coil hint.
COIL_HINT_AFTER_S = 10.0
#: Kept samples a free-mode fit needs (the scalar linear12 fit has 9 parameters).
MIN_FREE_SAMPLES = 24
#: The status names at most this many missing directions.
MISSING_SHOWN = 2


class ScalarSeries:
    """The scalar reference [T] as one mean per ``bin_s`` of stamps, for interpolation."""

    def __init__(self, bin_s: float = 1.0, max_bins: int = 86_400) -> None:
        """Average readings per ``bin_s`` [s]; at ``max_bins`` bins merge pairs (coarser)."""
        self.bin_s = float(bin_s)
        self.max_bins = int(max_bins)
        self._bins: dict[int, list[float]] = {}     # bin -> [sum of stamps, sum of T, n]
        self.count = 0

    def add(self, stamp_s: float, field_T: float) -> None:
        """Take one scalar reading (stamp [s], modulus [T]); non-finite ones are ignored."""
        if not (math.isfinite(stamp_s) and math.isfinite(field_T) and field_T > 0.0):
            return
        self.count += 1
        entry = self._bins.setdefault(int(stamp_s // self.bin_s), [0.0, 0.0, 0])
        entry[0] += stamp_s
        entry[1] += field_T
        entry[2] += 1
        if len(self._bins) > self.max_bins:
            self.bin_s *= 2.0
            merged: dict[int, list[float]] = {}
            for key, (ts, fs, n) in self._bins.items():
                into = merged.setdefault(key // 2, [0.0, 0.0, 0])
                into[0] += ts
                into[1] += fs
                into[2] += n
            self._bins = merged

    def at(self, stamps_s: np.ndarray) -> np.ndarray:
        """Return the reference [T] at the stamps (held constant beyond the ends)."""
        if not self._bins:
            raise InputDataError('no scalar reference readings yet')
        rows = sorted((ts / n, fs / n) for ts, fs, n in self._bins.values())
        t, f = np.array(rows).T
        return np.interp(stamps_s, t, f)


@dataclasses.dataclass
class FreeReference:
    """What the free-mode samples are fitted against: a modulus [T] or the scalar topic."""

    kind: str                                  # 'field' or 'scalar'
    field_T: Optional[float] = None
    inclination_deg: Optional[float] = None
    note: str = ''


def free_reference(reference: str, field_T: float, latitude_deg: float, longitude_deg: float,
                   altitude_m: float, date: str, inclination_deg: float) -> FreeReference:
    """Return the free-mode reference from the node's parameters (raise MagcalError if bad).

    A site (latitude and longitude not NaN) means IGRF-14 there; ``inclination_deg`` (NaN:
    unknown) names the missing directions up/down for a constant ``field_T``.
    """
    inclination = inclination_deg if math.isfinite(inclination_deg) else None
    if reference == 'scalar':
        return FreeReference('scalar', inclination_deg=inclination)
    if reference not in ('field', 'vector'):
        raise MagcalError(f"free mode: reference {reference!r} must be 'field' or 'scalar'")
    if math.isfinite(latitude_deg) and math.isfinite(longitude_deg):
        from ..field.reference_field import reference_modulus
        from ..field.geomagnetic import igrf_ned, parse_date, parse_site

        site = f'{latitude_deg},{longitude_deg},{altitude_m}'
        modulus, note = reference_modulus('igrf', site, date or None)
        when = parse_date(date) if date else None
        if when is None:
            import datetime
            when = datetime.datetime.now(datetime.timezone.utc).date()
        ned = igrf_ned(parse_site(site), when)
        dip = math.degrees(math.atan2(ned[2], math.hypot(ned[0], ned[1])))
        return FreeReference('field', modulus, dip, note or '')
    if not field_T > 0.0:
        raise MagcalError('free mode needs the modulus: field_T [T], a site '
                          '(site_latitude_deg, site_longitude_deg) or reference:=scalar')
    return FreeReference('field', float(field_T), inclination)


class FreeSamples:
    """The free-mode state of a calibration node: the sample set and the reference."""

    def __init__(self, reference: FreeReference, frame_id: str = '',
                 max_rate_rad_s: float = 2.0) -> None:
        """Keep samples of the readings of ``frame_id`` (empty: the first frame seen)."""
        self.reference = reference
        self._frame_id = frame_id
        self._max_rate_rad_s = max_rate_rad_s
        self.reset()

    def reset(self) -> None:
        """Forget every reading, sample and scalar reading (the reference stays)."""
        self.samples = SampleSet(max_rate_rad_s=self._max_rate_rad_s, frame_id=self._frame_id)
        self.scalar = ScalarSeries()
        self.other_frame = 0

    def add_reading(self, stamp_s: float, raw: np.ndarray, frame_id: str = '') -> None:
        """Take one reading: header stamp [s], raw (3,) [T], its frame.

        The journal's replay and the node's callback both call this, as they call a
        StepAccumulator's ``add_reading``.
        """
        if not take_frame(self.samples, frame_id):
            self.other_frame += 1
            return
        self.samples.add(raw, stamp_s)

    def add_scalar(self, stamp_s: float, field_T: float, variance_T2: float = math.nan) -> None:
        """Take one scalar reference reading [T] (its variance [T^2] is not used here)."""
        self.scalar.add(stamp_s, field_T)

    def add_command(self, event) -> None:
        """Ignore a coil announcement: free mode has no coil steps."""

    def add_temperature(self, which: str, stamp_s: float, celsius: float) -> None:
        """Ignore a temperature: the free-mode fit is the scalar linear12 one, with no terms."""

    @property
    def readings(self) -> int:
        """Return the readings taken."""
        return self.samples.counts['seen'] + self.other_frame

    def missing_text(self) -> str:
        """Return what to turn next (the emptiest directions), or '' when all are covered."""
        missing = self.samples.missing_directions(
            inclination_deg=self.reference.inclination_deg)
        return '; '.join(m.text for m in missing[:MISSING_SHOWN])

    def missing(self) -> Optional[str]:
        """Say what is missing before a fit makes sense, or None."""
        if self.readings == 0:
            return 'no magnetometer readings received yet'
        if len(self.samples) < MIN_FREE_SAMPLES:
            return (f'{len(self.samples)} samples kept so far; the free-mode fit needs at '
                    f'least {MIN_FREE_SAMPLES}: turn the sensor')
        if self.reference.kind == 'scalar' and self.scalar.count == 0:
            return 'no scalar reference readings received yet'
        return None

    def data(self) -> CalibrationData:
        """Return the kept samples for the fit (with the scalar reference when it is used)."""
        data = self.samples.to_calibration_data()
        if self.reference.kind == 'scalar':
            data = dataclasses.replace(data, reference_scalar=self.scalar.at(data.time))
        return data

    def status_text(self) -> str:
        """Return the free-mode counts for the status message."""
        counts = self.samples.counts
        return (f'free mode: readings {self.readings}, kept {len(self.samples)}, too fast '
                f'{counts["fast"]}, non-finite {counts["non_finite"]}, out of order '
                f'{counts["out_of_order"]}, other frame {self.other_frame}')


class CoilWatch:
    """Notice a coil-mode node that gets readings while nothing publishes coil commands."""

    def __init__(self, after_s: float = COIL_HINT_AFTER_S) -> None:
        """Hint after ``after_s`` [s of wall time] of readings with no command publisher."""
        self.after_s = after_s
        self._since: Optional[float] = None

    def hint(self, now_s: float, readings: int, command_publishers: int,
             commands_seen: bool) -> str:
        """Return the hint for the status ('' while none is due)."""
        if command_publishers or commands_seen or not readings:
            self._since = None
            return ''
        if self._since is None:
            self._since = now_s
        if now_s - self._since < self.after_s:
            return ''
        return (f'readings arrive but nothing has published field_command for '
                f'{now_s - self._since:.0f} s: no coil? Calibrate by turning the sensor by '
                'hand with steps:=free (magcal calibrate)')
