"""ament_flake8's check of this package, as ros2/examples runs it under `colcon test`."""

import pathlib

from flake8.api import legacy
import pytest

#: The package's directory (its code, launch files and tests).
PACKAGE = pathlib.Path(__file__).resolve().parents[1]


@pytest.mark.linter
@pytest.mark.flake8
def test_flake8():
    guide = legacy.get_style_guide(max_line_length=99, inline_quotes='single',
                                   extend_ignore=['D'], exclude=['build', 'install', 'log'])
    report = guide.check_files([str(PACKAGE)])
    assert report.total_errors == 0, f'{report.total_errors} flake8 errors in {PACKAGE}'
