"""``magcal session`` is helmholtz_sim's: an entry point of magcal_node's command line.

setup.py registers :mod:`helmholtz_sim.session.command` in the group ``magcal.commands``; the
built workspace (colcon's egg-info) must show it, and ``magcal`` must list it first.
"""

from __future__ import annotations

import importlib.metadata

import pytest

from helmholtz_sim.session import command
from magcal_node.cli import build_parser, ENTRY_POINT_GROUP, main, plugin_commands


def test_the_installed_entry_point_is_the_session_module():
    (point,) = [p for p in importlib.metadata.entry_points(group=ENTRY_POINT_GROUP)
                if p.name == 'session']
    assert point.value == 'helmholtz_sim.session.command'
    assert point.dist.name.replace('-', '_') == 'helmholtz_sim'
    assert plugin_commands()['session'].load() is command
    assert command.HELP and callable(command.add_arguments) and callable(command.run)


def test_magcal_lists_the_session_first_with_its_help(capsys):
    action = next(a for a in build_parser()._subparsers._actions if a.choices)
    assert list(action.choices)[0] == 'session'
    with pytest.raises(SystemExit) as exit_info:
        main(['session', '--help'])
    assert exit_info.value.code == 0
    out = capsys.readouterr().out
    assert out.startswith('usage: magcal session [-h] [--sensor-config SENSOR_CONFIG]')
    assert '--scenario {helmholtz,orsted,tumble,drone,orbit}' in out
