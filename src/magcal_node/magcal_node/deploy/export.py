"""Export a calibration to the parameter files that autopilots and ROS filters load.

Pure conversion (numpy/scipy and the calibration library; no ROS). Each format's numbers are
the sensor-frame part of the polar split ``M = R K``
(:mod:`magcal_node.calibration.models.frames`): the offset ``b`` and the symmetric soft iron ``K``,
so that the format's own formula turns a raw reading into ``K (raw - b)``. The mounting rotation
``R`` is left to the format's own orientation parameter; the export says how large it is and names
the nearest standard rotation. What a format cannot hold (Ørsted temperature and time terms, the
soft iron for imu_filter_madgwick, counts, an interference term's delay, more than one interference
channel, a channel that is neither a current nor a throttle) is listed in
:attr:`Export.lost`.

Interference (a fit in operation, ``raw = A B + b + c u``): the autopilots hold one channel,
the battery current [A] or the throttle [0-1], with no delay; the export takes the term of
the largest stray field (``|K c| value_std``) of those two kinds.

Formats, with the formula each applies (the round-trip tests apply exactly these):

* ``ardupilot`` (``.param``, ``NAME,VALUE`` lines as Mission Planner saves them; milligauss):
  ``AP_Compass_Backend::correct_field`` computes ``mat * ((mag + OFS) * SCALE)`` with
  ``mat = [[DIA_X, ODI_X, ODI_Y], [ODI_X, DIA_Y, ODI_Z], [ODI_Y, ODI_Z, DIA_Z]]``, after
  ``rotate_field`` has turned ``mag`` by COMPASS_ORIENT. The offset is added: ``OFS = -b``.
  Then (COMPASS_MOT_ENABLED) ``mag += motor_offset`` with ``motor_offset = COMPASS_MOT * u``,
  ``u`` the throttle 0-1 (``set_throttle``; COMPASS_MOTCT 1) or the battery monitor's current
  [A] (``AP::battery().current_amps``; COMPASS_MOTCT 2): added after the matrix, in the
  rotated frame and in corrected milligauss, so ``COMPASS_MOT = -Q K c`` (mGauss per A, or
  per unit throttle).
* ``px4`` (QGroundControl ``.params``, tab separated; gauss): ``calibration::Magnetometer::
  Correct`` computes ``rotation * (scale * (data - offset))``, with ``scale`` the symmetric
  matrix of CAL_MAG0_XSCALE.. on its diagonal and CAL_MAG0_XODIAG (xy), YODIAG (xz), ZODIAG
  (yz) off it; the rotation (CAL_MAG0_ROT) comes last. The power compensation is inside:
  ``rotation * (scale * ((data + power * CAL_MAG0_[XYZ]COMP) - offset))``, in the sensor
  frame before the offset (although the parameters' description says body frame), with
  ``power`` the throttle 0-1 (CAL_MAG_COMP_TYP 1) or ``battery_status.current_a * 0.001``
  [kA] (CAL_MAG_COMP_TYP 2, battery instance 0), so ``COMP = -c`` in gauss per kA (or gauss
  per unit throttle).
* ``madgwick`` (ROS 2 params YAML; tesla): imu_filter_madgwick's ``imu_filter_ros.cpp``
  subtracts ``mag_bias_x/y/z`` from the MagneticField and nothing else.
* ``ros-params`` (ROS 2 params YAML): the ``magnetometer_corrector`` node loads the whole
  calibration file (``calibration_file``) and applies it with ``output_frame: sensor``.
"""

from __future__ import annotations

import dataclasses
import math
import os
from pathlib import Path
from typing import Any, Optional

import numpy as np
from numpy.typing import NDArray
from scipy import optimize
from scipy.spatial.transform import Rotation
import yaml

from ..calibration import CalibrationResult
from ..calibration.errors import MagcalError
from ..calibration.models.frames import polar_split
from ..calibration.models.interference import InterferenceTerm
from ..calibration.models.linear12 import LINEAR12_NAMES
from ..calibration.models.orientations import (angle_between, ARDUPILOT_ROTATIONS,
                                               nearest_rotation, PX4_ROTATIONS, rotation_matrix)
from ..calibration.models.orsted import ORSTED_STATIC
from .correction import VECTOR_METHODS

FORMATS = ('ardupilot', 'px4', 'madgwick', 'ros-params')

#: Milligauss and gauss per tesla.
MILLIGAUSS_PER_TESLA = 1e7
GAUSS_PER_TESLA = 1e4

#: A mounting rotation within this angle [deg] of a standard rotation is named after it.
STANDARD_ROTATION_TOLERANCE_DEG = 3.0
#: Rotations smaller than this [rad] (1 arcsec) are not reported as left out.
ROTATION_REPORT_FLOOR_RAD = math.radians(1.0 / 3600.0)
#: An interference channel's unit -> its kind in the autopilots (battery current, throttle).
CHANNEL_KINDS = {'A': 'current', '1': 'throttle'}
#: COMPASS_MOTCT and CAL_MAG_COMP_TYP of each kind.
ARDUPILOT_MOTCT = {'current': 2, 'throttle': 1}
PX4_COMP_TYP = {'current': 2, 'throttle': 1}


class ExportError(MagcalError):
    """A calibration that cannot be exported, or an option the format does not take."""


@dataclasses.dataclass
class Export:
    """One exported parameter file and what the conversion had to leave out."""

    #: The format's name (one of :data:`FORMATS`).
    format: str
    #: The file's content.
    text: str
    #: The parameters written, name to value (the format's units).
    parameters: dict[str, Any]
    #: What the fit found and the format cannot hold (one line each).
    lost: list[str]
    #: What the user should know to use the file (one line each).
    notes: list[str]


def heading_error_deg(soft_iron: NDArray[np.float64]) -> float:
    """Return the worst heading error [deg] of leaving the soft iron ``K`` uncorrected.

    A level sensor (z vertical) in a horizontal field ``B`` reads, after the offset only,
    ``K^-1 B``; the heading error is the angle between the horizontal parts of the two,
    maximised over the field's direction (it repeats every 180 degrees).
    """
    inverse = np.linalg.inv(np.asarray(soft_iron, float))

    def error(theta: float) -> float:
        seen = inverse[:2, :2] @ np.array([math.cos(theta), math.sin(theta)])
        delta = math.atan2(seen[1], seen[0]) - theta
        return abs(math.remainder(delta, 2.0 * math.pi))

    grid = np.linspace(0.0, math.pi, 3601)
    values = [error(t) for t in grid]
    i = int(np.argmax(values))
    step = grid[1] - grid[0]
    best = optimize.minimize_scalar(lambda t: -error(t), bounds=(grid[i] - step, grid[i] + step),
                                    method='bounded', options={'xatol': 1e-12})
    return math.degrees(max(values[i], -float(best.fun)))


def _fmt(value: float) -> str:
    return repr(float(value))


def _angle_text(radians: float) -> str:
    degrees = math.degrees(radians)
    return f'{degrees:.3f} deg' if degrees >= 1.0 else f'{degrees * 3600.0:.1f} arcsec'


@dataclasses.dataclass
class _SensorFrame:
    offset_t: NDArray[np.float64]   # b [T]
    soft_iron: NDArray[np.float64]  # K, dimensionless
    rotation: NDArray[np.float64]   # R
    lost: list[str]
    notes: list[str]
    gain: float = 1.0               # tesla per raw unit (1 for tesla readings)


def _sensor_frame(result: CalibrationResult, fmt: str) -> _SensorFrame:
    """Return ``b`` [T], ``K`` and ``R`` of ``result`` and what a parameter format loses."""
    if not result.success:
        raise ExportError(f'the calibration is of a failed fit ({result.message}): '
                          'nothing to export')
    try:
        split = polar_split(result.matrix)
    except ValueError as err:
        raise ExportError(f'cannot export this calibration: {err}') from None
    offset = np.asarray(result.offset, float)
    if not np.all(np.isfinite(offset)):
        raise ExportError('cannot export this calibration: its offset is not finite')
    soft, lost, notes = split.soft_iron, [], []
    gain = 1.0
    if result.units == 'counts':
        gain = float(np.cbrt(np.linalg.det(soft)))
        soft, offset = soft / gain, offset * gain
        lost.append(f'the calibration is of raw counts: the export assumes the driver '
                    f'converts counts with {gain * 1e9:.6g} nT per count (the mean gain '
                    'of the fit); with another driver gain the offsets and the scale are off by '
                    'the ratio')
    own = {name for t in result.interference
           for name in (f'c_{t.name}_x', f'c_{t.name}_y', f'c_{t.name}_z', f'tau_{t.name}')}
    variable = [n for n in result.parameter_names
                if n not in ORSTED_STATIC and n not in LINEAR12_NAMES and n not in own]
    if variable:
        when = (f'T_S = {result.reference_temperature_sensor:g} degC, T_A = '
                f'{result.reference_temperature_electronics:g} degC'
                + ('' if result.reference_time is None
                   else f', t = {result.reference_time:g} s'))
        lost.append(f'the {result.model} temperature and time terms ({", ".join(variable)}) '
                    f'are not in {fmt}: it holds the model at {when}')
    angle = split.angle
    if result.method not in VECTOR_METHODS:
        notes.append(f'a {result.method} fit measures no mounting rotation (R is a gauge '
                     'choice): only b and K apply')
    elif not split.proper:
        lost.append(f'the rotation R of M = R K is improper (an axis is reversed relative to '
                    f'{result.reference_frame_id or "the reference frame"}); no orientation '
                    f'parameter holds a reflection: the readings stay in the sensor frame')
    elif angle >= ROTATION_REPORT_FLOOR_RAD:
        axis = Rotation.from_matrix(split.rotation).as_rotvec()
        axis = axis / np.linalg.norm(axis)
        notes.append(f'left out the mounting rotation R of M = R K: {_angle_text(angle)} '
                     f'about [{axis[0]:.4f}, {axis[1]:.4f}, {axis[2]:.4f}] (sensor '
                     f'{result.frame_id or "frame"} to '
                     f'{result.reference_frame_id or "the reference frame"}); the readings '
                     'stay in the sensor frame')
    return _SensorFrame(offset, soft, split.rotation, lost, notes, gain)


def _orientation_note(frame: _SensorFrame, result: CalibrationResult, parameter: str,
                      table: dict[int, str]) -> None:
    if result.method not in VECTOR_METHODS or np.linalg.det(frame.rotation) < 0:
        return
    if angle_between(frame.rotation, np.eye(3)) < ROTATION_REPORT_FLOOR_RAD:
        return
    value, name, off = nearest_rotation(frame.rotation, table)
    if off <= STANDARD_ROTATION_TOLERANCE_DEG:
        frame.notes.append(f'R is nearest the standard rotation {parameter} = {value} '
                           f'({name}), {off:.3f} deg from it')
    else:
        frame.notes.append(f'R is no standard {parameter} rotation (the nearest, {value} '
                           f'{name}, is {off:.1f} deg from it)')


def discharging_sign(term: InterferenceTerm) -> float:
    """Return -1 for a channel that is negative while the battery discharges, else +1.

    The autopilots multiply by a current that is positive while discharging (ArduPilot's
    ``current_amps``, PX4's ``battery_status.current_a``, as their logs' ``BAT.Curr`` and
    ``current_a`` hold it). sensor_msgs/BatteryState's ``current`` is negative while
    discharging, so a coupling fitted per amp of it is the opposite per amp of theirs.
    """
    field = term.source.rsplit(':', 1)[-1]
    return -1.0 if term.unit == 'A' and field == 'current' else 1.0


def _interference(result: CalibrationResult, frame: _SensorFrame, fmt: str,
                  parameter: str) -> Optional[tuple[InterferenceTerm, str]]:
    """Return the one interference term ``fmt`` can hold and its kind; name what is lost.

    The format holds one channel, a current [A] or a throttle [1], without delay: the term
    of those with the largest stray field ``|K c| value_std`` (``c`` [T per unit]), its
    coupling per unit of the autopilot's channel (:func:`discharging_sign`).
    """
    kinds = [(t, CHANNEL_KINDS.get(t.unit)) for t in result.interference]
    for term, kind in kinds:
        if kind is None:
            frame.lost.append(f'the interference term {term.name} ({term.source}, unit '
                              f'{term.unit!r}) is neither a current [A] nor a throttle [1]: '
                              f'not in {fmt}')
    held = [(t, k) for t, k in kinds if k is not None]
    if not held:
        return None
    size = [float(np.linalg.norm(frame.soft_iron @ t.coefficient)) * frame.gain * t.value_std
            for t, _ in held]
    best = int(np.argmax(size))
    term, kind = held[best]
    for i, (other, _) in enumerate(held):
        if i != best:
            frame.lost.append(f'the interference term {other.name} ({other.source}): {fmt} '
                              f'holds one channel ({parameter}), given to {term.name}')
    if term.delay_s != 0.0:
        sigma = term.delay_std_s
        if math.isfinite(sigma) and sigma > 0.0:
            # to the precision its 1-sigma supports
            digits = max(0, 1 - math.floor(math.log10(sigma)))
            delay = f'{term.delay_s:.{digits}f} +- {sigma:.2g}'
        else:
            delay = f'{term.delay_s:.3g}'
        frame.lost.append(f'the delay of {term.name}, {delay} s: {fmt} applies the latest '
                          f'{kind}')
    what = 'battery current' if kind == 'current' else 'throttle (0-1)'
    frame.notes.append(f'{parameter} ({kind}): the autopilot multiplies by the {what} it '
                       f"measures; the fit's channel was {term.source}")
    if discharging_sign(term) < 0:
        frame.notes.append(f'{term.source} is negative while discharging (sensor_msgs/'
                           f"BatteryState), the autopilot's current positive: {parameter}'s "
                           "coupling has the opposite sign of the fit's")
        term = dataclasses.replace(term, coefficient=-term.coefficient)
    return term, kind


def _symmetric(k: NDArray[np.float64]) -> tuple[list[float], list[float]]:
    """Return the diagonal and the off-diagonal (xy, xz, yz) of a symmetric matrix."""
    return [float(k[0, 0]), float(k[1, 1]), float(k[2, 2])], \
        [float(k[0, 1]), float(k[0, 2]), float(k[1, 2])]


def export_ardupilot(result: CalibrationResult, orientation: Optional[int] = None) -> Export:
    """Return the ArduPilot ``.param`` file (COMPASS_OFS/DIA/ODI/SCALE, milligauss).

    ArduPilot corrects after it rotates (``rotate_field`` before ``correct_field``), so with
    ``orientation`` (a COMPASS_ORIENT value, written too) the numbers are turned into the
    rotated frame: ``OFS = -Q b``, ``mat = Q K Q^T``; without it they hold for
    COMPASS_ORIENT 0.
    """
    frame = _sensor_frame(result, 'ardupilot')
    q = np.eye(3)
    if orientation is not None:
        if orientation not in ARDUPILOT_ROTATIONS:
            raise ExportError(f'--orientation {orientation} is no ArduPilot rotation this '
                              f'export knows (0-37, 39-41)')
        q = rotation_matrix(ARDUPILOT_ROTATIONS[orientation])
    else:
        _orientation_note(frame, result, 'COMPASS_ORIENT', ARDUPILOT_ROTATIONS)
    offsets = -(q @ frame.offset_t) * MILLIGAUSS_PER_TESLA
    diagonal, off = _symmetric(q @ frame.soft_iron @ q.T)
    params: dict[str, Any] = {}
    for i, axis in enumerate('XYZ'):
        params[f'COMPASS_OFS_{axis}'] = float(offsets[i])
    for i, axis in enumerate('XYZ'):
        params[f'COMPASS_DIA_{axis}'] = diagonal[i]
    for i, axis in enumerate('XYZ'):
        params[f'COMPASS_ODI_{axis}'] = off[i]
    # 1, not 0: a scale left on the vehicle by an earlier calibration would multiply K.
    params['COMPASS_SCALE'] = 1.0
    if orientation is not None:
        params['COMPASS_ORIENT'] = int(orientation)
    held = _interference(result, frame, 'ardupilot', 'COMPASS_MOTCT')
    if held is not None:
        term, kind = held
        # Added after the matrix, in the rotated frame: the field's -Q K c u.
        motor = -(q @ frame.soft_iron @ term.coefficient) * frame.gain * MILLIGAUSS_PER_TESLA
        params['COMPASS_MOTCT'] = ARDUPILOT_MOTCT[kind]
        for i, axis in enumerate('XYZ'):
            params[f'COMPASS_MOT_{axis}'] = float(motor[i])
    frame.notes.append('ArduPilot applies COMPASS_ORIENT before these offsets and this '
                       'matrix: they hold for COMPASS_ORIENT '
                       f'{orientation or 0} (re-export with --orientation N for another)')
    lines = ['# magcal export --format ardupilot (milligauss; ArduPilot adds COMPASS_OFS)']
    lines += [f'{name},{value if isinstance(value, int) else _fmt(value)}'
              for name, value in params.items()]
    return Export('ardupilot', '\n'.join(lines) + '\n', params, frame.lost, frame.notes)


def export_px4(result: CalibrationResult, orientation: Optional[int] = None) -> Export:
    """Return the PX4 QGroundControl ``.params`` file (CAL_MAG0_*, gauss)."""
    frame = _sensor_frame(result, 'px4')
    if orientation is not None and orientation not in PX4_ROTATIONS:
        raise ExportError(f'--orientation {orientation} is no PX4 rotation (0-47)')
    if orientation is None:
        _orientation_note(frame, result, 'CAL_MAG0_ROT', PX4_ROTATIONS)
    offsets = frame.offset_t * GAUSS_PER_TESLA
    diagonal, off = _symmetric(frame.soft_iron)
    params: dict[str, Any] = {}
    for i, axis in enumerate('XYZ'):
        params[f'CAL_MAG0_{axis}OFF'] = float(offsets[i])
    for i, axis in enumerate('XYZ'):
        params[f'CAL_MAG0_{axis}SCALE'] = diagonal[i]
    for i, axis in enumerate('XYZ'):
        params[f'CAL_MAG0_{axis}ODIAG'] = off[i]
    if orientation is not None:
        params['CAL_MAG0_ROT'] = int(orientation)
    held = _interference(result, frame, 'px4', 'CAL_MAG_COMP_TYP')
    if held is not None:
        term, kind = held
        # Added to the raw reading, sensor frame: -c, per kA for a current.
        per_unit = 1e3 if kind == 'current' else 1.0
        compensation = -term.coefficient * frame.gain * GAUSS_PER_TESLA * per_unit
        params['CAL_MAG_COMP_TYP'] = PX4_COMP_TYP[kind]
        for i, axis in enumerate('XYZ'):
            params[f'CAL_MAG0_{axis}COMP'] = float(compensation[i])
    frame.notes.append('PX4 applies CAL_MAG0_* to the magnetometer whose device id is '
                       "CAL_MAG0_ID: check it is your sensor's (the export cannot know it)")
    lines = ['# Onboard parameters for Vehicle 1', '#',
             '# magcal export --format px4 (gauss)', '#',
             '# Vehicle-Id Component-Id Name Value Type']
    for name, value in params.items():
        kind = 6 if isinstance(value, int) else 9  # MAV_PARAM_TYPE_INT32 / _REAL32
        text = str(value) if isinstance(value, int) else _fmt(value)
        lines.append(f'1\t1\t{name}\t{text}\t{kind}')
    return Export('px4', '\n'.join(lines) + '\n', params, frame.lost, frame.notes)


def export_madgwick(result: CalibrationResult) -> Export:
    """Return the imu_filter_madgwick params YAML (``mag_bias_x/y/z`` [T])."""
    frame = _sensor_frame(result, 'madgwick')
    inverse = np.linalg.inv(frame.soft_iron)
    distortion = float(np.linalg.norm(inverse - np.eye(3), 2))
    heading = heading_error_deg(frame.soft_iron)
    frame.lost.append(f'imu_filter_madgwick takes offsets only: the soft iron and scale it '
                      f'drops distort the field by up to {distortion * 1e6:.0f} ppm and the '
                      f'heading by up to {heading:.3g} deg (level sensor, horizontal field)')
    params = {f'mag_bias_{axis}': float(frame.offset_t[i]) for i, axis in enumerate('xyz')}
    # Its executable names the node imu_filter_madgwick; its launch file, imu_filter.
    doc = {f'/**/{node}': {'ros__parameters': {'use_mag': True, **params}}
           for node in ('imu_filter_madgwick', 'imu_filter')}
    text = ('# magcal export --format madgwick (tesla; imu_filter_madgwick subtracts '
            'mag_bias)\n' + yaml.safe_dump(doc, sort_keys=False))
    return Export('madgwick', text, params, frame.lost, frame.notes)


def export_ros_params(result: CalibrationResult, calibration_file: str | os.PathLike) -> Export:
    """Return the magnetometer_corrector params YAML naming ``calibration_file``."""
    if not result.success:
        raise ExportError(f'the calibration is of a failed fit ({result.message}): '
                          'nothing to export')
    params = {'calibration_file': str(Path(calibration_file).resolve()),
              'output_frame': 'sensor'}
    notes = []
    if result.method == 'vector':
        notes.append('output_frame: sensor applies b and K and keeps the sensor frame; '
                     'output_frame: reference applies all of M and stamps '
                     f'{result.reference_frame_id or "the reference frame"!r}')
    doc = {'/**/magnetometer_corrector': {'ros__parameters': params}}
    text = '# magcal export --format ros-params\n' + yaml.safe_dump(doc, sort_keys=False)
    return Export('ros-params', text, params, [], notes)


def export(result: CalibrationResult, fmt: str, calibration_file: str | os.PathLike,
           orientation: Optional[int] = None) -> Export:
    """Return ``result`` exported as ``fmt`` (one of :data:`FORMATS`)."""
    if orientation is not None and fmt not in ('ardupilot', 'px4'):
        raise ExportError(f'--orientation applies to ardupilot and px4, not {fmt}')
    if fmt == 'ardupilot':
        return export_ardupilot(result, orientation)
    if fmt == 'px4':
        return export_px4(result, orientation)
    if fmt == 'madgwick':
        return export_madgwick(result)
    if fmt == 'ros-params':
        return export_ros_params(result, calibration_file)
    raise ExportError(f'unknown format {fmt!r} (one of {", ".join(FORMATS)})')
