"""The magcal_msgs interfaces build, import and carry the fields the design names (SI units)."""

from __future__ import annotations

import numpy as np
from numpy.testing import assert_allclose


def test_field_command_fields():
    from geometry_msgs.msg import Vector3
    from magcal_msgs.msg import FieldCommand

    msg = FieldCommand(step_index=3, step_count=200, settled=True, sequence_id=7,
                       field=Vector3(x=50e-6, y=0.0, z=-1e-9))
    assert (msg.step_index, msg.step_count, msg.settled, msg.sequence_id) == (3, 200, True, 7)
    assert_allclose([msg.field.x, msg.field.z], [50e-6, -1e-9])
    assert msg.header.frame_id == ''


def test_scalar_field_fields():
    from magcal_msgs.msg import ScalarField

    msg = ScalarField(field=48_500e-9, variance=(0.1e-9) ** 2)
    assert_allclose([msg.field, msg.variance], [48_500e-9, 1e-20])


def test_calibration_fixed_size_arrays_and_statistics():
    from magcal_msgs.msg import Calibration

    msg = Calibration()
    assert len(msg.matrix) == 9 and len(msg.offset) == 3
    msg.matrix = np.eye(3).ravel().tolist()
    msg.parameter_names = ['b_x', 'b_y']
    msg.parameter_values = [1e-7, -2e-7]
    msg.covariance = [1e-20, 0.0, 0.0, 1e-20]
    msg.unobservable = ['rotation about z']
    msg.success = True
    assert_allclose(np.reshape(msg.matrix, (3, 3)), np.eye(3))
    assert list(msg.unobservable) == ['rotation about z']
    for name in ('residual_rms', 'sigma_eq2', 'samples_used', 'samples_rejected', 'coverage',
                 'model', 'method', 'message', 'warnings', 'crlb_std', 'parameter_units'):
        assert hasattr(msg, name), name


def test_a_calibration_crosses_the_message_and_back_unchanged():
    from builtin_interfaces.msg import Time

    from magcal_node.calibration import CalibrationData, fit
    from magcal_node.ros.conversions import calibration_from_msg, result_to_msg

    rng = np.random.default_rng(3)
    directions = rng.standard_normal((60, 3))
    directions /= np.linalg.norm(directions, axis=1)[:, None]
    raw = 48e-6 * directions / np.array([1.001, 0.999, 1.002]) + np.array([1e-7, -2e-7, 3e-8])
    raw += 1e-9 * rng.standard_normal(raw.shape)
    for result in (fit(CalibrationData(raw), field=48e-6),
                   fit(CalibrationData(raw, reference_scalar=np.full(60, 48e-6)))):
        back = calibration_from_msg(result_to_msg(result, Time(sec=5)))
        assert back.field == result.field
        assert back.parameter_names == list(result.parameter_names)
        assert_allclose(back.parameters, result.parameters, rtol=0, atol=0)
        assert_allclose(back.covariance, result.covariance, rtol=0, atol=0)
        assert (back.n_samples, back.model, back.method) == (
            result.n_samples, result.model, result.method)
    assert fit(CalibrationData(raw), field=48e-6).field == 48e-6


def test_calibration_status_fields():
    from magcal_msgs.msg import CalibrationStatus

    msg = CalibrationStatus(steps_seen=10, steps_expected=200, samples=500, coverage=0.25,
                            running_residual=1e-9, state='accumulating')
    assert (msg.steps_seen, msg.steps_expected, msg.state) == (10, 200, 'accumulating')


def test_services_request_and_response():
    from magcal_msgs.srv import GetCalibration, LoadCalibration, SaveCalibration, SetMethod

    req = GetCalibration.Request(refit=True, method='scalar')
    assert req.refit and req.method == 'scalar'
    resp = GetCalibration.Response(success=False, message='no samples yet')
    assert resp.calibration.model == '' and not resp.success
    assert SaveCalibration.Response(path='/x').path == '/x'
    assert SetMethod.Request(model='linear12', method='vector').model == 'linear12'
    assert LoadCalibration.Request(path='/x/cal.yaml').path == '/x/cal.yaml'
    answer = LoadCalibration.Response(success=False, message='no such calibration file')
    assert not answer.success and answer.message == 'no such calibration file'
