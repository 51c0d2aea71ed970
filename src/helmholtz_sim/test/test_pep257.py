"""ament_pep257's check of helmholtz_sim's docstrings (its tests name their behaviour instead)."""

import pathlib

from flake8.api import legacy
import pytest


@pytest.mark.linter
@pytest.mark.pep257
def test_pep257():
    code = pathlib.Path(__file__).resolve().parents[1] / 'helmholtz_sim'
    guide = legacy.get_style_guide(select=['D'], docstring_convention='pep257')
    errors = guide.check_files([str(code)]).total_errors
    assert errors == 0, f'{errors} pep257 errors in helmholtz_sim'
