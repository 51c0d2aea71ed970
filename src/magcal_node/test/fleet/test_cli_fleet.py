"""``magcal fleet``'s options and its bad input: one line and a non-zero exit, no cluster."""

from __future__ import annotations

import contextlib
import io
import socket
import time

import pytest

from magcal_node.cli import build_parser, main


def magcal(*argv: str) -> tuple[int, str, str]:
    """Run ``magcal ARGV`` in this process; return (status, stdout, stderr)."""
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        status = main(list(argv))
    return status, out.getvalue(), err.getvalue()


def subparser(name: str):
    """Return the parser of ``magcal NAME``."""
    action = next(a for a in build_parser()._subparsers._actions if a.choices)
    return action.choices[name]


def test_every_option_of_magcal_fit_is_forwarded():
    """Each option of magcal fit (but FILE, --out and --json) is an option of magcal fleet."""
    fit_options = {s for a in subparser('fit')._actions for s in a.option_strings}
    fleet_options = {s for a in subparser('fleet')._actions for s in a.option_strings}
    assert {'--field', '--model', '--method', '--units', '--topic', '--no-robust',
            '--site', '--date'} <= fit_options
    assert fit_options - {'--out', '--json', '-h', '--help'} <= fleet_options
    args = subparser('fleet').parse_args(['logs', '--field', '50uT', '--no-robust',
                                          '--model', 'linear12'])
    assert (args.field, args.no_robust, args.out) == ('50uT', True, 'fleet')
    assert set(args._fit_options) >= {'field', 'no_robust', 'model', 'units', 'topic'}
    assert not {'file', 'out', 'json'} & set(args._fit_options)


@pytest.fixture
def one_csv(tmp_path):
    """Write one CSV log."""
    path = tmp_path / 'v1' / 'log.csv'
    path.parent.mkdir()
    path.write_text('t,bx,by,bz\n0,1e-5,2e-5,3e-5\n')
    return path


def closed_port() -> int:
    """Return a port on 127.0.0.1 nobody listens on (bound, then released)."""
    with socket.socket() as sock:
        sock.bind(('127.0.0.1', 0))
        return sock.getsockname()[1]


@pytest.mark.parametrize('argv, message', [
    (['missing_dir'], 'missing_dir: no such file or directory'),
    (['{root}', '--vehicle', 'x/*.csv'], 'holds {vehicle} once'),
    (['{root}', '--vehicle', '{vehicle}/*.mcap'], 'does not match the log'),
    (['{root}', '--workers', '0'], '--workers must be at least 1, got 0'),
    (['{root}', '--flag-sigma', '0'], '--flag-sigma must be positive'),
    (['{root}', '--scheduler', 'not-an-address', '--connect-timeout', '2'],
     '--scheduler not-an-address: cannot connect'),
    (['{root}', '--scheduler', 'tcp://127.0.0.1:{port}', '--connect-timeout', '1'],
     'cannot connect'),
])
def test_bad_input_is_one_line_and_a_non_zero_exit(one_csv, tmp_path, argv, message):
    """A source, pattern, count or scheduler that cannot work: one error line, exit 1."""
    root = str(one_csv.parent.parent)
    argv = [a.format(root=root, port=closed_port()) if '{root}' in a or '{port}' in a
            else a for a in argv]
    start = time.monotonic()
    status, out, err = magcal('fleet', *argv, '--out', str(tmp_path / 'out'))
    assert status == 1 and out == ''
    assert err.startswith('magcal fleet: error: ') and err.count('\n') == 1, err
    assert message in err
    assert time.monotonic() - start < 20.0
