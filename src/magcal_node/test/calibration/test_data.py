"""CalibrationData validation and the CSV loader."""

from __future__ import annotations

import os

import numpy as np
from numpy.testing import assert_allclose, assert_array_equal
import pytest

from magcal_node.calibration import (
    CalibrationData, InputDataError, load_samples, MagcalError, read_csv, UnitsError)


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


class TestReadCsv:
    """Columns by name, unit conversion and one-line errors."""

    def test_columns_and_units(self, tmp_path):
        path = tmp_path / 'a.csv'
        path.write_text('t,BX, by ,bz,extra,ref_f,temp_sensor\n'
                        '0,1,2,3,x,5e-5,20\n1,4,5,6,y,5e-5,21\n')
        data = read_csv(path, units='uT')
        assert_allclose(data.raw, [[1e-6, 2e-6, 3e-6], [4e-6, 5e-6, 6e-6]])
        assert_allclose(data.time, [0, 1])
        assert_allclose(data.reference_scalar, [5e-5, 5e-5])
        assert_allclose(data.temperature_sensor, [20, 21])
        assert data.units == 'T' and data.source_units == 'uT'

    def test_counts_kept(self, tmp_path):
        path = tmp_path / 'a.csv'
        path.write_text('bx,by,bz\n100,200,300\n')
        data = read_csv(path, units='counts')
        assert data.units == 'counts'
        assert_allclose(data.raw, [[100, 200, 300]])

    def test_nan_cells_dropped(self, tmp_path):
        path = tmp_path / 'a.csv'
        path.write_text('bx,by,bz\n1,2,3\nnan,2,3\n4,5,6\n')
        data = read_csv(path)
        assert data.n_samples == 2 and data.n_dropped == 1

    @pytest.mark.parametrize('text, match', [
        ('a,b,c\n1,2,3\n', 'no usable columns: expected a header with bx,by,bz'),
        ('bx,by\n1,2\n', 'incomplete columns: missing bz'),
        ('bx,by,bz\n1,2,abc\n', 'cannot read numbers'),
        ('bx,by,bz\n', 'no data rows'),
        ('', 'is empty'),
    ])
    def test_bad_files(self, tmp_path, text, match):
        path = tmp_path / 'bad.csv'
        path.write_text(text)
        with pytest.raises(InputDataError, match=match):
            read_csv(path)

    def test_missing_directory_and_device(self, tmp_path):
        with pytest.raises(InputDataError, match='no such CSV file'):
            read_csv(tmp_path / 'nope.csv')
        with pytest.raises(InputDataError, match='is a directory'):
            read_csv(tmp_path)
        if os.path.exists('/dev/null'):
            with pytest.raises(InputDataError, match='not a regular file'):
                read_csv('/dev/null')

    def test_unknown_units(self, tmp_path):
        path = tmp_path / 'a.csv'
        path.write_text('bx,by,bz\n1,2,3\n')
        with pytest.raises(UnitsError, match='unknown unit'):
            read_csv(path, units='kT')

    def test_load_samples_dispatch(self, tmp_path):
        path = tmp_path / 'a.dat'
        path.write_text('bx,by,bz\n1,2,3\n')
        assert load_samples(path).n_samples == 1
        # A directory with metadata.yaml is taken for a rosbag2 bag and read by bag_io.
        bag = tmp_path / 'bag'
        bag.mkdir()
        (bag / 'metadata.yaml').write_text('x: 1\n')
        with pytest.raises(MagcalError, match='cannot open the bag'):
            load_samples(bag)
