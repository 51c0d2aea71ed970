"""The ``magcal`` command line: one subcommand per module of this package, and plugins.

Each subcommand module defines ``HELP`` (one line), ``add_arguments(parser)`` and
``run(args) -> int``. Errors a user can cause are :class:`MagcalError` and print as one line
with a non-zero exit; an unexpected exception prints one line too (``MAGCAL_DEBUG=1`` shows the
traceback).

Another package adds a subcommand through an entry point of the group :data:`ENTRY_POINT_GROUP`
naming a module with the same contract: helmholtz_sim (the simulated lab) adds ``session``
(``session = helmholtz_sim.session.command`` in its setup.py). This package imports nothing of
the packages above it: it finds their commands in the installed distributions' metadata.
"""

from __future__ import annotations

import argparse
import importlib
import importlib.metadata
import os
import sys
import warnings
from typing import Sequence

from ..calibration.errors import MagcalError

#: Subcommands in the order ``--help`` lists them, with the module that implements each
#: (None: a plugin's, found through :data:`ENTRY_POINT_GROUP`).
SUBCOMMANDS: dict[str, str | None] = {
    'session': None,
    'calibrate': 'calibrate',
    'get': 'get',
    'fit': 'fit',
    'apply': 'apply',
    'record': 'record',
    'replay': 'replay',
    'report': 'report',
    'export': 'export',
    'fleet': 'fleet',
}

#: The entry-point group of the subcommands other packages add (name: the subcommand's).
ENTRY_POINT_GROUP = 'magcal.commands'

#: The package each plugin subcommand of :data:`SUBCOMMANDS` comes with, for the one-line
#: error when no installed package provides it.
PROVIDERS = {'session': 'helmholtz_sim (the simulated lab)'}

#: Exit status for bad input or a failed calibration, and for an internal error.
EXIT_FAILURE = 1
EXIT_USAGE = 2
EXIT_INTERNAL = 70


def _entry_points() -> list:
    """Return the installed entry points of :data:`ENTRY_POINT_GROUP`."""
    return list(importlib.metadata.entry_points(group=ENTRY_POINT_GROUP))


def plugin_commands() -> dict:
    """Return the subcommands installed packages add: name -> entry point (first one wins).

    A name of a built-in subcommand is left to the built-in one.
    """
    found: dict = {}
    for point in _entry_points():
        if SUBCOMMANDS.get(point.name, None) is None and point.name not in found:
            found[point.name] = point
    return found


class _Unavailable:
    """A plugin subcommand that no installed package provides (or that does not load)."""

    def __init__(self, name: str, reason: str, help_text: str) -> None:
        self.name = name
        self.reason = reason
        self.HELP = help_text

    def add_arguments(self, parser: argparse.ArgumentParser) -> None:
        """Take no options: whatever follows is refused in one line by :func:`main`."""
        parser.set_defaults(_unavailable=self.reason)

    def run(self, args: argparse.Namespace) -> int:
        """Refuse, in one line."""
        raise MagcalError(self.reason)


def _missing(name: str) -> _Unavailable:
    """Return the stand-in of plugin subcommand ``name`` that no installed package provides."""
    provider = PROVIDERS.get(name, 'a package')
    return _Unavailable(name, f'magcal {name} comes with {provider}, which is not installed '
                              '(build the workspace: tools/bootstrap.sh)',
                        f'(not installed: comes with {provider})')


def _load(name: str, point):
    """Return the module of a plugin's entry point, or an :class:`_Unavailable` saying why."""
    try:
        return point.load()
    except Exception as err:  # noqa: BLE001 - a broken plugin must not break every command
        if os.environ.get('MAGCAL_DEBUG'):
            raise
        return _Unavailable(name, f'magcal {name} ({point.value}) does not load: '
                                  f'{type(err).__name__}: {err}'.splitlines()[0],
                            '(does not load: MAGCAL_DEBUG=1 shows why)')


def _modules() -> dict:
    """Return every subcommand's module in ``--help`` order: built-ins, then other plugins."""
    plugins = plugin_commands()
    modules = {}
    for name, module in SUBCOMMANDS.items():
        if module is not None:
            modules[name] = importlib.import_module(f'{__name__}.{module}')
        elif name in plugins:
            modules[name] = _load(name, plugins[name])
        else:
            modules[name] = _missing(name)
    for name in sorted(set(plugins) - set(SUBCOMMANDS)):
        modules[name] = _load(name, plugins[name])
    return modules


def build_parser() -> argparse.ArgumentParser:
    """Return the parser of ``magcal`` with every subcommand (the plugins' too)."""
    parser = argparse.ArgumentParser(
        prog='magcal',
        description='Calibrate three-axis magnetometers: live sessions on a ROS 2 graph, '
                    'recorded bags and offline files.')
    subparsers = parser.add_subparsers(dest='command', metavar='COMMAND')
    for name, module in _modules().items():
        unavailable = isinstance(module, _Unavailable)
        sub = subparsers.add_parser(name, help=module.HELP, description=module.HELP,
                                    add_help=not unavailable)
        module.add_arguments(sub)
        sub.set_defaults(_run=module.run)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run ``magcal`` with ``argv`` (default: the process arguments); return the exit status."""
    parser = build_parser()
    args, extra = parser.parse_known_args(argv)
    if getattr(args, '_unavailable', None):
        print(f'magcal {args.command}: error: {args._unavailable}', file=sys.stderr)
        return EXIT_FAILURE
    if extra:
        parser.error(f'unrecognized arguments: {" ".join(extra)}')
    if args.command is None:
        parser.print_help()
        return EXIT_USAGE
    with warnings.catch_warnings():
        if not os.environ.get('MAGCAL_DEBUG'):
            # Degenerate data (readings at the offset, on a line) meet 0/0 in the fit's
            # arithmetic; the result says what the data do not determine, and numpy's warnings
            # about the same would be noise on the user's terminal (MAGCAL_DEBUG=1 shows them).
            warnings.filterwarnings('ignore', category=RuntimeWarning,
                                    module=r'magcal_node\.calibration')
        return _run(args)


def _run(args: argparse.Namespace) -> int:
    """Run the parsed command; turn every error into one line and an exit status."""
    try:
        return int(args._run(args))
    except MagcalError as err:
        print(f'magcal {args.command}: error: {err}', file=sys.stderr)
        return EXIT_FAILURE
    except KeyboardInterrupt:
        print(f'magcal {args.command}: interrupted', file=sys.stderr)
        return 130
    except Exception as err:  # noqa: BLE001 - the last line of defence against tracebacks
        if os.environ.get('MAGCAL_DEBUG'):
            raise
        print(f'magcal {args.command}: internal error: {type(err).__name__}: {err} '
              '(run with MAGCAL_DEBUG=1 for the traceback)', file=sys.stderr)
        return EXIT_INTERNAL


if __name__ == '__main__':
    sys.exit(main())
