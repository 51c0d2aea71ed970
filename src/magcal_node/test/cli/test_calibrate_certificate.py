"""``magcal calibrate --reference-certificate``: a certificate that cannot apply is one line.

A free-mode fit is a modulus fit against the ``--field`` given: a modulus (or scalar)
certificate applies, a coil's does not; a fit in operation has no certificate budget. Each is
refused before any node starts (test_calibrate_live runs the accepted case on a graph).
"""

from __future__ import annotations

import pathlib

import pytest

from magcal_node.cli import main

CONFIG = pathlib.Path(__file__).resolve().parents[2] / 'config'


@pytest.mark.parametrize('args, words', [
    (['--field', '50uT', '--reference-certificate', str(CONFIG / 'coil_certificate.yaml')],
     'a coil certificate is for a vector fit'),
    (['--field', '50uT', '--reference-certificate', 'no_such_certificate.yaml'],
     'no_such_certificate.yaml'),
    (['--attitude', '/imu/data', '--reference-certificate',
      str(CONFIG / 'modulus_certificate.yaml')], 'has no certificate budget'),
])
def test_a_certificate_that_cannot_apply_is_refused_in_one_line(args, words, tmp_path,
                                                                capsys):
    code = main(['calibrate', '--out', str(tmp_path / 'cal.yaml'), *args])
    err = capsys.readouterr().err.strip()
    assert code == 1 and len(err.splitlines()) == 1 and words in err, err
    assert not (tmp_path / 'cal.yaml').exists()
