"""The workspace's conftest.py: the order ``make test`` hands test files to its workers in."""

from __future__ import annotations

import pathlib
import types

import pytest

REPO = pathlib.Path(__file__).resolve().parents[1]


def _workspace_conftest(config: pytest.Config):
    path = str(REPO / 'conftest.py')
    return next(plugin for plugin in config.pluginmanager.get_plugins()
                if getattr(plugin, '__file__', None) == path)


def test_every_file_named_longest_first_is_a_test_file_of_the_workspace(pytestconfig):
    """A renamed or removed file would silently drop out of the order (and start late)."""
    longest_first = _workspace_conftest(pytestconfig).LONGEST_FIRST
    assert len(set(longest_first)) == len(longest_first)
    missing = [p for p in longest_first
               if not (REPO / p).is_file() or not pathlib.Path(p).name.startswith('test_')]
    assert not missing, missing


def test_the_files_named_longest_first_are_collected_first_in_that_order(pytestconfig):
    """Files of LONGEST_FIRST first, in its order; every other test keeps its own order."""
    conftest = _workspace_conftest(pytestconfig)
    first, second = conftest.LONGEST_FIRST[:2]
    items = [types.SimpleNamespace(nodeid=n) for n in (
        'src/a/test/test_a.py::test_one', f'{second}::test_x', 'test/test_b.py::test_two',
        f'{first}::test_y', 'src/a/test/test_a.py::test_three', f'{second}::test_z')]
    conftest.pytest_collection_modifyitems(pytestconfig, items)
    assert [i.nodeid for i in items] == [
        f'{first}::test_y', f'{second}::test_x', f'{second}::test_z',
        'src/a/test/test_a.py::test_one', 'test/test_b.py::test_two',
        'src/a/test/test_a.py::test_three']
