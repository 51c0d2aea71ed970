"""Each vehicle's calibrations in time, and the changes between one and the next.

A vehicle's history is its successful fits ordered by time (then source). A change is flagged
where a parameter differs from the vehicle's previous calibration by more than ``threshold``
times their combined uncertainty ``sqrt(s1^2 + s2^2)`` (each fit's 1-sigma ``std``): it names
the parameter, the difference (in the parameter's unit, SI) and how many sigma it is. The
default threshold is the one the orbit's windows use for a drift (4 combined sigma,
:data:`magcal_node.calibration.operation.windows.DRIFT_SIGMA`): with a dozen parameters compared
over hundreds of pairs of logs, one sigma would flag a third of the pairs and three several a week
from noise alone.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, Iterable, Optional, Sequence

from ..calibration.operation.windows import DRIFT_SIGMA

#: The default threshold of a change [combined sigma]: a window's drift's.
DEFAULT_THRESHOLD_SIGMA = DRIFT_SIGMA


@dataclasses.dataclass(frozen=True)
class Change:
    """A parameter of a vehicle that changed between two consecutive calibrations.

    ``delta`` = value - previous value and ``combined_std`` = sqrt(std^2 + previous std^2),
    both in ``unit`` (SI); ``sigma`` = |delta| / combined_std.
    """

    vehicle: str
    parameter: str
    unit: str
    time_s: Optional[float]
    source: str
    previous_time_s: Optional[float]
    previous_source: str
    value: float
    previous_value: float
    delta: float
    combined_std: float
    sigma: float

    def to_dict(self) -> dict[str, Any]:
        """Return the change as plain types (the ``changes`` of the JSON and the CSV)."""
        return dataclasses.asdict(self)


def _order(record: dict[str, Any]) -> tuple:
    time_s = record.get('time_s')
    return (time_s is None, time_s if time_s is not None else 0.0, record.get('source', ''))


def vehicle_histories(records: Iterable[dict[str, Any]]) -> dict[str, list[dict[str, Any]]]:
    """Return each vehicle's successful records in time order, vehicles sorted by name."""
    by_vehicle: dict[str, list[dict[str, Any]]] = {}
    for record in records:
        if record.get('success') and record.get('fit'):
            by_vehicle.setdefault(record.get('vehicle', ''), []).append(record)
    return {vehicle: sorted(by_vehicle[vehicle], key=_order) for vehicle in sorted(by_vehicle)}


def compare(vehicle: str, previous: dict[str, Any], current: dict[str, Any],
            threshold: float = DEFAULT_THRESHOLD_SIGMA) -> list[Change]:
    """Return the parameters of ``current`` beyond ``threshold`` sigma from ``previous``.

    Only parameters both fits have, in the same unit and with a finite positive std, are
    compared (a fit with another model or method has other parameters).
    """
    old, new = previous['fit'], current['fit']
    changes = []
    for name, value in new.get('parameters', {}).items():
        before = old.get('parameters', {}).get(name)
        unit = new.get('parameter_units', {}).get(name, '')
        if before is None or value is None or old.get('parameter_units', {}).get(name) != unit:
            continue
        s_new, s_old = new.get('std', {}).get(name), old.get('std', {}).get(name)
        if s_new is None or s_old is None:
            continue
        combined = math.hypot(s_new, s_old)
        if not math.isfinite(combined) or combined <= 0.0:
            continue
        delta = value - before
        sigma = abs(delta) / combined
        if sigma > threshold:
            changes.append(Change(vehicle, name, unit, current.get('time_s'),
                                  current.get('source', ''), previous.get('time_s'),
                                  previous.get('source', ''), value, before, delta, combined,
                                  sigma))
    return changes


def find_changes(histories: dict[str, Sequence[dict[str, Any]]],
                 threshold: float = DEFAULT_THRESHOLD_SIGMA) -> list[Change]:
    """Return every flagged change of every vehicle, the largest (in sigma) first."""
    changes = []
    for vehicle, history in histories.items():
        for previous, current in zip(history, history[1:]):
            changes.extend(compare(vehicle, previous, current, threshold))
    return sorted(changes, key=lambda c: (-c.sigma, c.vehicle, c.parameter))
