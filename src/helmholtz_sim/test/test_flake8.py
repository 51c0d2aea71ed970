"""ament_flake8's check of helmholtz_sim, as ros2/examples runs it under `colcon test`."""

import pathlib

from flake8.api import legacy
import pytest


@pytest.mark.linter
@pytest.mark.flake8
def test_flake8():
    guide = legacy.get_style_guide(max_line_length=99, inline_quotes='single', extend_ignore=['D'])
    errors = guide.check_files([str(pathlib.Path(__file__).resolve().parents[1])]).total_errors
    assert errors == 0, f'{errors} flake8 errors in helmholtz_sim'
