"""Subcommands from other packages: found through entry points, listed, run; or refused in a line.

The entry-point lookup (``magcal_node.cli._entry_points``) is replaced here, so these tests
hold with or without helmholtz_sim installed (it provides ``session``).
"""

from __future__ import annotations

import importlib.metadata

import pytest

import magcal_node.cli as cli
from magcal_node.cli import build_parser, ENTRY_POINT_GROUP, main

PLUGIN = '''"""A subcommand of a test's own."""

HELP = 'say a word (a test plugin)'


def add_arguments(parser):
    """Add --word."""
    parser.add_argument('--word', default='hello')


def run(args):
    """Print the word; exit 3."""
    print(f'plugin says {args.word}')
    return 3
'''


def _point(name: str, value: str) -> importlib.metadata.EntryPoint:
    return importlib.metadata.EntryPoint(name=name, value=value, group=ENTRY_POINT_GROUP)


@pytest.fixture
def plugin_module(tmp_path, monkeypatch) -> str:
    (tmp_path / 'magcal_test_plugin.py').write_text(PLUGIN)
    monkeypatch.syspath_prepend(str(tmp_path))
    return 'magcal_test_plugin'


def _commands(parser) -> list[str]:
    action = next(a for a in parser._subparsers._actions if a.choices)
    return list(action.choices)


def test_a_command_an_entry_point_provides_is_listed_and_runs(plugin_module, monkeypatch,
                                                              capsys):
    monkeypatch.setattr(cli, '_entry_points', lambda: [_point('hello', plugin_module)])
    commands = _commands(build_parser())
    assert commands[0] == 'session' and commands[-1] == 'hello'
    assert commands[1:-1] == [n for n in cli.SUBCOMMANDS if n != 'session']
    with pytest.raises(SystemExit):
        main(['--help'])
    assert 'say a word (a test plugin)' in capsys.readouterr().out
    assert main(['hello', '--word', 'magnetometer']) == 3
    assert capsys.readouterr().out == 'plugin says magnetometer\n'


def test_a_session_provider_is_listed_first_with_its_help(plugin_module, monkeypatch, capsys):
    monkeypatch.setattr(cli, '_entry_points', lambda: [_point('session', plugin_module)])
    assert _commands(build_parser())[0] == 'session'
    assert main(['session', '--word', 'coil']) == 3
    assert capsys.readouterr().out == 'plugin says coil\n'


@pytest.mark.parametrize('argv', [['session'], ['session', '--rng-seed', '1', '--out', 's.json'],
                                  ['session', '--help']])
def test_without_a_session_provider_magcal_session_is_a_one_line_error(
        argv, monkeypatch, capsys):
    monkeypatch.setattr(cli, '_entry_points', lambda: [])
    assert main(argv) == 1
    captured = capsys.readouterr()
    assert captured.out == ''
    err = captured.err.strip()
    assert '\n' not in err and 'Traceback' not in err
    assert err.startswith('magcal session: error: magcal session comes with helmholtz_sim '
                          '(the simulated lab)'), err


def test_without_a_session_provider_the_help_still_lists_it_first(monkeypatch, capsys):
    monkeypatch.setattr(cli, '_entry_points', lambda: [])
    assert _commands(build_parser())[0] == 'session'
    with pytest.raises(SystemExit) as exit_info:
        main(['--help'])
    assert exit_info.value.code == 0
    assert '(not installed: comes with helmholtz_sim (the simulated lab))' in \
        capsys.readouterr().out.replace('\n', ' ').replace('  ', ' ')


def test_a_plugin_that_does_not_load_is_a_one_line_error_not_a_traceback(monkeypatch, capsys):
    monkeypatch.delenv('MAGCAL_DEBUG', raising=False)
    monkeypatch.setattr(cli, '_entry_points',
                        lambda: [_point('session', 'magcal_no_such_module_anywhere')])
    assert main(['session', '--steps', '10']) == 1
    err = capsys.readouterr().err.strip()
    assert '\n' not in err and err.startswith('magcal session: error: magcal session '
                                              '(magcal_no_such_module_anywhere) does not load: '
                                              'ModuleNotFoundError'), err
    assert 'get' in _commands(build_parser())   # the other commands still build


def test_a_plugin_may_not_replace_a_built_in_command(plugin_module, monkeypatch):
    monkeypatch.setattr(cli, '_entry_points', lambda: [_point('fit', plugin_module)])
    assert cli.plugin_commands() == {}
    assert build_parser().parse_args(['fit', 'x.csv']).command == 'fit'


def test_unknown_options_of_a_command_are_still_argparse_errors(monkeypatch, capsys):
    monkeypatch.setattr(cli, '_entry_points', lambda: [])
    with pytest.raises(SystemExit) as exit_info:
        main(['get', '--no-such-option'])
    assert exit_info.value.code == 2
    assert 'magcal: error: unrecognized arguments: --no-such-option' in capsys.readouterr().err
