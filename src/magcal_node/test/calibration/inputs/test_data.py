"""CalibrationData validation (shapes, units, non-finite rows)."""

from __future__ import annotations

import numpy as np
from numpy.testing import assert_array_equal
import pytest

from magcal_node.calibration import CalibrationData, InputDataError, UnitsError


def _raw(n=20):
    return np.random.default_rng(0).standard_normal((n, 3)) * 50e-6


class TestCalibrationData:
    """Shapes, units and non-finite rows."""

    def test_non_finite_rows_dropped_and_counted(self):
        raw = _raw()
        raw[3, 1] = np.nan
        temp = np.linspace(10, 30, 20)
        temp[7] = np.inf
        data = CalibrationData(raw, temperature_sensor=temp)
        assert data.n_samples == 18
        assert data.n_dropped == 2
        assert_array_equal(data.temperature_sensor, np.delete(temp, [3, 7]))

    def test_subset_keeps_every_column_and_the_dropped_count(self):
        raw = _raw()
        raw[3, 1] = np.nan
        columns = {'reference_vector': _raw(), 'reference_scalar': np.linspace(1, 2, 20),
                   'reference_std': np.linspace(0.1, 0.2, 20), 'raw_std': np.full(20, 1e-9),
                   'time': np.arange(20.0), 'temperature_sensor': np.linspace(10, 30, 20),
                   'temperature_electronics': np.linspace(30, 10, 20)}
        data = CalibrationData(raw, frame_id='imu', units='counts', source_units='counts',
                               **columns)
        keep = np.arange(data.n_samples) % 3 != 0
        sub = data.subset(keep)
        assert sub.n_samples == int(np.count_nonzero(keep)) and sub.n_dropped == 1
        assert (sub.frame_id, sub.units, sub.source_units) == ('imu', 'counts', 'counts')
        for name in ('raw', *columns):
            assert_array_equal(getattr(sub, name), getattr(data, name)[keep])
        assert_array_equal(data.subset(np.flatnonzero(keep)).raw, sub.raw)
        with pytest.raises(InputDataError, match='subset: a mask'):
            data.subset(np.ones(3, dtype=bool))

    def test_more_than_half_non_finite_refused(self):
        raw = _raw()
        raw[:11] = np.nan
        with pytest.raises(InputDataError, match='11 of 20 samples have non-finite'):
            CalibrationData(raw)

    @pytest.mark.parametrize('kwargs, match', [
        ({'raw': np.zeros((5, 2))}, r'raw must have shape \(N, 3\)'),
        ({'raw': np.zeros((0, 3))}, 'no samples'),
        ({'raw': np.zeros((5, 3)), 'time': np.zeros(4)}, r'time must have shape \(5,\)'),
        ({'raw': np.zeros((5, 3)), 'reference_vector': np.zeros(5)},
         r'reference_vector must have shape \(5, 3\)'),
        ({'raw': np.zeros((5, 3)), 'raw_std': np.zeros(5)}, 'raw_std must be positive'),
        ({'raw': np.zeros((5, 3)), 'units': 'uT'}, "units must be 'T' or 'counts'"),
        ({'raw': [['a', 'b', 'c']]}, 'raw must be numeric'),
        # numpy would drop the imaginary parts (with a warning only)
        ({'raw': np.ones((5, 3)) * (1 + 2j)}, 'raw must be real numbers, got complex'),
        ({'raw': np.ones((5, 3)), 'time': np.arange(5) * 1j}, 'time must be real numbers'),
    ])
    def test_bad_input_named(self, kwargs, match):
        with pytest.raises(InputDataError, match=match):
            CalibrationData(**kwargs)

    def test_unknown_unit(self):
        with pytest.raises(UnitsError, match='unknown unit'):
            CalibrationData(np.zeros((5, 3)), units='furlongs')

    def test_large_input_is_not_copied_needlessly(self):
        raw = np.random.default_rng(1).standard_normal((100_000, 3))
        data = CalibrationData(raw)
        assert data.raw is raw
        assert len(data.digest()) == 64
