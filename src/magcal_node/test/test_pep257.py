"""ament_pep257's check of this package's docstrings, as ros2/examples runs it."""

import pathlib

from flake8.api import legacy
import pytest

#: The package's code (its tests name their behaviour in their function names).
CODE = pathlib.Path(__file__).resolve().parents[1] / 'magcal_node'


@pytest.mark.linter
@pytest.mark.pep257
def test_pep257():
    guide = legacy.get_style_guide(select=['D'], docstring_convention='pep257')
    report = guide.check_files([str(CODE)])
    assert report.total_errors == 0, f'{report.total_errors} pep257 errors in {CODE}'
