"""Atomic writes: the old file survives a failed write, and no temporary file is left."""

from __future__ import annotations

import os

import pytest

from magcal_node.calibration.errors import CalibrationFileError
from magcal_node.calibration.files.atomic_file import write_atomic, write_text_atomic


def test_replaces_the_file_with_the_new_content(tmp_path):
    path = tmp_path / 'cal.yaml'
    path.write_text('old')
    write_text_atomic(path, 'new\n')
    assert path.read_text() == 'new\n'
    assert os.listdir(tmp_path) == ['cal.yaml']


def test_a_write_that_fails_half_way_leaves_the_old_file(tmp_path):
    path = tmp_path / 'cal.yaml'
    path.write_text('old')

    def half_then_fail(handle):
        handle.write('half of the new conte')
        raise RuntimeError('crash while writing')

    with pytest.raises(RuntimeError):
        write_atomic(path, half_then_fail)
    assert path.read_text() == 'old'
    assert os.listdir(tmp_path) == ['cal.yaml']


def test_an_unwritable_place_is_a_one_line_error_of_the_callers_kind(tmp_path):
    target = tmp_path / 'missing_dir' / 'cal.yaml'
    with pytest.raises(CalibrationFileError, match='cannot write'):
        write_text_atomic(target, 'x', error=CalibrationFileError)


def test_binary_mode_writes_bytes(tmp_path):
    path = tmp_path / 'fig.png'
    write_atomic(path, lambda handle: handle.write(b'\x89PNG'), binary=True)
    assert path.read_bytes() == b'\x89PNG'
