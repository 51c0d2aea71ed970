"""The ``magcal`` command line: one subcommand per module of this package.

Each subcommand module defines ``HELP`` (one line), ``add_arguments(parser)`` and
``run(args) -> int``. Errors a user can cause are :class:`MagcalError` and print as one line
with a non-zero exit; an unexpected exception prints one line too (``MAGCAL_DEBUG=1`` shows the
traceback).
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys
from typing import Sequence

from ..calibration.errors import MagcalError

#: Subcommands in the order ``--help`` lists them, with the module that implements each.
SUBCOMMANDS: dict[str, str] = {
    'session': 'session',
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

#: Exit status for bad input or a failed calibration, and for an internal error.
EXIT_FAILURE = 1
EXIT_USAGE = 2
EXIT_INTERNAL = 70


def build_parser() -> argparse.ArgumentParser:
    """Return the parser of ``magcal`` with every subcommand."""
    parser = argparse.ArgumentParser(
        prog='magcal',
        description='Calibrate three-axis magnetometers: live sessions on a ROS 2 graph, '
                    'recorded bags and offline files.')
    subparsers = parser.add_subparsers(dest='command', metavar='COMMAND')
    for name in SUBCOMMANDS:
        module = importlib.import_module(f'{__name__}.{SUBCOMMANDS[name]}')
        sub = subparsers.add_parser(name, help=module.HELP, description=module.HELP)
        module.add_arguments(sub)
        sub.set_defaults(_run=module.run)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run ``magcal`` with ``argv`` (default: the process arguments); return the exit status."""
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help()
        return EXIT_USAGE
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
