"""Conversions between ROS messages and the calibration library's plain-number types.

The only place where magcal_msgs / geometry_msgs meet numpy: nodes and the command line call
these at their edge, the library never sees a message. The input side converts its
messages to the accumulator's events in :mod:`magcal_node.ingest.messages`.
"""

from __future__ import annotations

import math
from typing import Any, Mapping, Optional, Sequence

import numpy as np
from numpy.typing import NDArray

from ..calibration import CalibrationResult


def vector3_to_array(vector) -> NDArray[np.float64]:
    """Return a geometry_msgs/Vector3 as a (3,) array."""
    return np.array([vector.x, vector.y, vector.z], dtype=float)


def field_readings(msgs: Sequence) -> tuple[NDArray[np.float64], NDArray[np.float64],
                                            NDArray[np.float64]]:
    """Return the stamps, fields and covariances of sensor_msgs/MagneticField messages.

    Stamps (N,) [s], fields (N, 3) [T], covariances (N, 3, 3) [T^2], of a batch the
    subscription took at once.
    """
    n = len(msgs)
    stamps = np.empty(n)
    raw = np.empty((n, 3))
    covariance = np.empty((n, 9))
    for i, msg in enumerate(msgs):
        stamp, field = msg.header.stamp, msg.magnetic_field
        stamps[i] = stamp.sec + stamp.nanosec * 1e-9
        raw[i] = (field.x, field.y, field.z)
        covariance[i] = msg.magnetic_field_covariance
    return stamps, raw, covariance.reshape(n, 3, 3)


def field_msg(stamp, frame_id: str, field: NDArray[np.float64],
              covariance: NDArray[np.float64]):
    """Return a sensor_msgs/MagneticField of ``field`` (3,) [T] and ``covariance`` (3, 3)."""
    from sensor_msgs.msg import MagneticField

    msg = MagneticField()
    msg.header.stamp = stamp
    msg.header.frame_id = frame_id
    vector = msg.magnetic_field
    vector.x, vector.y, vector.z = float(field[0]), float(field[1]), float(field[2])
    msg.magnetic_field_covariance = np.ascontiguousarray(covariance, dtype=np.float64).ravel()
    return msg


def result_to_msg(result: CalibrationResult, stamp,
                  budget: Optional[Mapping[str, Any]] = None):
    """Return a magcal_msgs/Calibration carrying ``result``, stamped ``stamp``.

    ``budget``: its uncertainty budget as the JSON and the calibration file carry it
    (``Budget.to_json_dict()``'s keys ``budget``, ``combined_std``, ``expanded_uncertainty``,
    ``coverage_factor``, ``budget_notes``; :func:`fill_budget`); None leaves them empty.
    """
    from magcal_msgs.msg import Calibration

    msg = Calibration()
    msg.header.stamp = stamp
    msg.header.frame_id = result.frame_id
    msg.model = result.model
    msg.method = result.method
    msg.parameter_names = list(result.parameter_names)
    msg.parameter_values = [float(v) for v in result.parameters]
    msg.parameter_units = list(result.parameter_units)
    if result.covariance is not None:
        msg.covariance = [float(v) for v in np.asarray(result.covariance).ravel()]
    msg.crlb_std = [float(v) for v in np.asarray(result.crlb_std).ravel()]
    msg.matrix = [float(v) for v in np.asarray(result.matrix).ravel()]
    msg.offset = [float(v) for v in np.asarray(result.offset).ravel()]
    msg.reference_temperature_sensor = float(result.reference_temperature_sensor)
    msg.reference_temperature_electronics = float(result.reference_temperature_electronics)
    msg.reference_time = (float(result.reference_time) if result.reference_time is not None
                          else float('nan'))
    msg.field = float(result.field) if result.field is not None else float('nan')
    msg.residual_rms = float(result.residual_rms)
    msg.sigma_eq2 = float(result.sigma_eq2)
    msg.noise_floor = float(result.noise_floor)
    msg.samples_used = int(result.n_samples)
    msg.samples_rejected = int(result.n_rejected)
    msg.iterations = int(result.iterations)
    msg.condition_number = float(result.condition_number)
    msg.coverage = float(result.coverage)
    msg.unobservable = list(result.unobservable)
    msg.warnings = list(result.warnings)
    msg.success = bool(result.success)
    msg.message = result.message
    if budget is not None:
        fill_budget(msg, budget)
    return msg


def fill_budget(msg, budget: Mapping[str, Any]) -> None:
    """Fill the budget fields of a magcal_msgs/Calibration whose parameters are filled.

    ``budget_std`` holds each parameter's standard uncertainty from each budget line,
    row-major (parameters in ``parameter_names`` order, lines in ``budget_lines`` order), in
    the parameter's SI unit, as ``combined_std`` and ``expanded_uncertainty`` do.
    """
    names = list(msg.parameter_names)
    per_parameter = budget['budget']
    lines = list(per_parameter[names[0]]) if names else []
    msg.budget_lines = lines
    msg.budget_std = [float(per_parameter[n][line]) for n in names for line in lines]
    msg.combined_std = [float(budget['combined_std'][n]) for n in names]
    msg.expanded_uncertainty = [float(budget['expanded_uncertainty'][n]) for n in names]
    msg.coverage_factor = float(budget['coverage_factor'])
    msg.budget_notes = [str(note) for note in budget.get('budget_notes', [])]


def budget_from_msg(msg) -> Optional[dict[str, Any]]:
    """Return the budget a magcal_msgs/Calibration carries, in the JSON's form, or None."""
    lines = list(getattr(msg, 'budget_lines', []))
    names = list(msg.parameter_names)
    if not lines or len(msg.budget_std) != len(names) * len(lines):
        return None
    std = np.asarray(msg.budget_std, dtype=float).reshape(len(names), len(lines))
    return {'budget': {n: {line: float(std[i, j]) for j, line in enumerate(lines)}
                       for i, n in enumerate(names)},
            'combined_std': {n: float(v) for n, v in zip(names, msg.combined_std)},
            'expanded_uncertainty': {n: float(v)
                                     for n, v in zip(names, msg.expanded_uncertainty)},
            'coverage_factor': float(msg.coverage_factor),
            'budget_notes': list(msg.budget_notes)}


def calibration_from_msg(msg) -> CalibrationResult:
    """Return the CalibrationResult a magcal_msgs/Calibration carries."""
    n = len(msg.parameter_names)
    covariance = np.array(msg.covariance, dtype=float)
    if covariance.size == n * n:
        covariance = covariance.reshape(n, n)
    else:
        covariance = None
    return CalibrationResult(
        success=bool(msg.success), status=0 if msg.success else -1, message=msg.message,
        model=msg.model, method=msg.method, parameter_names=list(msg.parameter_names),
        parameters=np.array(msg.parameter_values, dtype=float),
        parameter_units=list(msg.parameter_units), covariance=covariance,
        std=(np.sqrt(np.clip(np.diag(covariance), 0.0, None)) if covariance is not None
             else np.full(n, np.nan)),
        crlb_std=np.array(msg.crlb_std, dtype=float),
        matrix=np.array(msg.matrix, dtype=float).reshape(3, 3),
        offset=np.array(msg.offset, dtype=float),
        residual_rms=msg.residual_rms, sigma_eq2=msg.sigma_eq2, noise_floor=msg.noise_floor,
        n_samples=msg.samples_used, n_rejected=msg.samples_rejected,
        iterations=msg.iterations, converged=bool(msg.success),
        condition_number=msg.condition_number, unobservable=list(msg.unobservable),
        coverage=msg.coverage, warnings=list(msg.warnings),
        reference_temperature_sensor=msg.reference_temperature_sensor,
        reference_temperature_electronics=msg.reference_temperature_electronics,
        reference_time=(None if np.isnan(msg.reference_time) else msg.reference_time),
        # Bags recorded before the message had a field modulus decode without it.
        field=(None if np.isnan(getattr(msg, 'field', math.nan)) else float(msg.field)),
        frame_id=msg.header.frame_id)
