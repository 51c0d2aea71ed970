"""The calibration node's /diagnostics status and the age of a calibration."""

from __future__ import annotations

import dataclasses
import datetime

from magcal_node.ros.diagnostics import (age_s, calibration_node_status, describe_age, ERROR, OK,
                                         WARN)


@dataclasses.dataclass
class Fit:
    model: str = 'linear12'
    method: str = 'vector'
    residual_rms: float = 1.0e-10
    noise_floor: float = 1.0e-10


def test_age_of_a_created_time_in_seconds_and_words():
    now = datetime.datetime(2026, 12, 16, 12, 0, 0, tzinfo=datetime.timezone.utc)
    assert age_s('2026-12-16T11:59:15+00:00', now) == 45.0
    assert age_s('2026-12-16T09:00:00', now) == 3 * 3600.0     # no zone: UTC
    assert age_s('', now) is None and age_s('yesterday', now) is None
    assert [describe_age(s) for s in (45.0, 3 * 3600.0, 12 * 86400.0, None)] == [
        '45 s', '3.0 h', '12.0 days', 'unknown']


def test_calibration_node_levels_follow_state_residual_and_the_calibration_in_use():
    level, message, values = calibration_node_status('done', 'fit ok', 200, 200, 0.9, Fit(),
                                                     Fit(), 30.0, True)
    assert level == OK and 'calibration in use for 30 s' in message
    assert values['steps_seen'] == 200 and values['residual_to_noise_floor'] == 1.0
    level, message, _ = calibration_node_status('done', 'fit ok', 200, 200, 0.9,
                                                Fit(residual_rms=5e-10), None, None, False)
    assert level == WARN and 'is 5 x the noise floor' in message
    assert 'no calibration in use' in message
    level, message, _ = calibration_node_status('error', 'too few samples', 3, 200, 0.1, None,
                                                Fit(), 5.0, False)
    assert level == ERROR and 'cannot correct magnetic_field' in message
