"""The CSV reader and load_samples' choice of reader by suffix."""

from __future__ import annotations

import os

from numpy.testing import assert_allclose
import pytest

from magcal_node.calibration import InputDataError, MagcalError, UnitsError
from magcal_node.ingest import load_samples, read_csv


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
        # A directory with metadata.yaml is taken for a rosbag2 bag and read by ingest.bags.
        bag = tmp_path / 'bag'
        bag.mkdir()
        (bag / 'metadata.yaml').write_text('x: 1\n')
        with pytest.raises(MagcalError, match='cannot open the bag'):
            load_samples(bag)
