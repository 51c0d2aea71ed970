"""Each vehicle's history, its flagged changes, the table and the page (no Dask)."""

from __future__ import annotations

import math

import pyarrow.parquet as pq
import pytest

from magcal_node.fleet.history import compare, find_changes, vehicle_histories
from magcal_node.fleet.page import write_page
from magcal_node.fleet.table import write_tables


def record(vehicle, time_s, source, b_y, std_b_y, m_xx=1.0, std_m_xx=1e-4, success=True):
    """Return a fleet record whose fit has parameters b_y [T] and M_xx [1]."""
    fit = {'success': success, 'model': 'linear12', 'method': 'scalar', 'n_samples': 100,
           'n_rejected': 0, 'residual_rms_T': 3e-8, 'noise_floor_T': 3e-8,
           'warning_codes': ['W1'] if vehicle == 'b' else [],
           'parameters': {'M_xx': m_xx, 'b_y': b_y},
           'std': {'M_xx': std_m_xx, 'b_y': std_b_y},
           'parameter_units': {'M_xx': '1', 'b_y': 'T'}}
    return {'vehicle': vehicle, 'time_s': time_s, 'source': source, 'hash': source * 4,
            'success': success, 'error': None if success else 'the fit failed: x',
            'fit': fit}


def test_a_change_is_flagged_beyond_the_combined_sigma():
    """|delta| / sqrt(s1^2 + s2^2) against the threshold: 3 nT and 4 nT combine to 5 nT."""
    previous = record('a', 0.0, 'p', 1e-6, 3e-9)
    changed = compare('a', previous, record('a', 1.0, 'c', 1e-6 + 26e-9, 4e-9), 5.0)
    assert [c.parameter for c in changed] == ['b_y']
    assert changed[0].combined_std == pytest.approx(5e-9)
    assert changed[0].sigma == pytest.approx(26 / 5)
    assert changed[0].delta == pytest.approx(26e-9)
    assert compare('a', previous, record('a', 1.0, 'c', 1e-6 + 24e-9, 4e-9), 5.0) == []
    assert compare('a', previous, record('a', 1.0, 'c', 1e-6 - 26e-9, 4e-9), 5.0)[0].delta < 0
    # A parameter without a finite std, or in another unit, is not compared.
    assert compare('a', previous, record('a', 1.0, 'c', 2e-6, None), 5.0) == []


def test_histories_are_in_time_order_and_skip_failed_fits():
    """Each vehicle's successful fits by time; changes compared with the previous one only."""
    records = [record('a', 2.0, 'a2', 1e-6 + 100e-9, 3e-9),
               record('a', 1.0, 'a1', 1e-6, 3e-9),
               record('a', 3.0, 'a3', 0.0, 3e-9, success=False),
               record('a', 4.0, 'a4', 1e-6 + 101e-9, 3e-9, m_xx=1.01),
               record('b', 1.0, 'b1', 5e-6, 3e-9)]
    histories = vehicle_histories(records)
    assert {v: [r['source'] for r in h] for v, h in histories.items()} == {
        'a': ['a1', 'a2', 'a4'], 'b': ['b1']}
    changes = find_changes(histories, 5.0)
    assert [(c.source, c.parameter) for c in changes] == [('a4', 'M_xx'), ('a2', 'b_y')]
    assert changes[0].sigma == pytest.approx(0.01 / math.hypot(1e-4, 1e-4))


def test_tables_and_page_carry_every_row_and_the_changes(tmp_path):
    """fleet.parquet/csv: a row per log, the flag on the changed row; the page lists it first."""
    records = [record('a', 1.0, 'a1', 1e-6, 3e-9), record('a', 2.0, 'a2', 1.2e-6, 3e-9),
               record('b', 1.0, 'b1', 5e-6, 3e-9),
               {'vehicle': 'b', 'time_s': None, 'source': 'b0', 'hash': 'h', 'success': False,
                'error': 'b0: is empty', 'fit': None}]
    histories = vehicle_histories(records)
    changes = find_changes(histories, 5.0)
    write_tables(tmp_path, records, changes)
    table = pq.read_table(tmp_path / 'fleet.parquet')
    assert table.schema.field('b_y').metadata == {b'unit': b'T'}
    rows = table.to_pylist()
    assert [r['source'] for r in rows] == ['a1', 'a2', 'b1', 'b0']
    assert rows[1]['changed'] == 'b_y:47.1' and rows[0]['changed'] == ''
    assert rows[3]['error'] == 'b0: is empty' and rows[3]['b_y'] is None
    assert rows[2]['warning_codes'] == 'W1'
    csv = (tmp_path / 'fleet.csv').read_text().splitlines()
    assert len(csv) == 5 and csv[0].startswith('"vehicle","time_s","source"')
    assert (tmp_path / 'changes.csv').read_text().count('\n') == 2
    page = write_page(tmp_path, records, histories, changes, 5.0).read_text()
    assert page.index('Flagged changes (1)') < page.index('b0: is empty') < page.index(
        '<h3>a')
    assert '<td>200.0 nT</td><td>4.2 nT</td><td>47.1</td>' in page
    assert (tmp_path / 'plots' / 'vehicle_a.png').stat().st_size > 1000
