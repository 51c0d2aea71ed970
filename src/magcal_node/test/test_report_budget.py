"""The report's uncertainty budget: its table on the page, and `magcal report` with a certificate.

Each row is a derived quantity of ``magcal fit``'s budget lines (offset x, scale y, ...): its
1-sigma per budget line, combined (k=1) and expanded (k=2), rounded as the summary rounds them.
"""

from __future__ import annotations

from html.parser import HTMLParser
import os
import pathlib
import sys

import numpy as np

_PACKAGE_ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
try:
    import magcal_node  # noqa: F401
except ImportError:  # a source checkout without the workspace installed
    sys.path.insert(0, _PACKAGE_ROOT)

from magcal_node import report  # noqa: E402
from magcal_node.calibration import fit  # noqa: E402
from magcal_node.calibration.presentation.precision import format_sigma  # noqa: E402
from magcal_node.calibration.presentation.summary import (derived_budget,  # noqa: E402
                                                          labelled_quantities)
from magcal_node.cli import main  # noqa: E402
from magcal_node.ingest import load_samples  # noqa: E402
from magcal_node.ingest.certificate_file import budget_outputs, load_certificate  # noqa: E402
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from coil_session import coil_csv  # noqa: E402 - beside conftest.py

COIL_CERT = str(pathlib.Path(_PACKAGE_ROOT) / 'config' / 'coil_certificate.yaml')
TITLE = 'Uncertainty budget'


class _Tables(HTMLParser):
    """Collect the tables that follow an ``<h3>`` whose text starts with :data:`TITLE`."""

    def __init__(self) -> None:
        super().__init__()
        self.tables: list[list[list[str]]] = []
        self._heading: list[str] | None = None
        self._wanted = False
        self._cell: list[str] | None = None

    def handle_starttag(self, tag, attrs):
        if tag == 'h3':
            self._heading = []
        elif tag == 'table' and self._wanted:
            self.tables.append([])
            self._wanted = False
        elif tag == 'tr' and self.tables and self._cell is None:
            self.tables[-1].append([])
        elif tag in ('td', 'th'):
            self._cell = []

    def handle_endtag(self, tag):
        if tag == 'h3' and self._heading is not None:
            self._wanted = ''.join(self._heading).startswith(TITLE)
            self._heading = None
        elif tag in ('td', 'th') and self._cell is not None:
            if self.tables and self.tables[-1]:
                self.tables[-1][-1].append(''.join(self._cell).strip())
            self._cell = None
        elif tag == 'table':
            self._wanted = False

    def handle_data(self, data):
        if self._heading is not None:
            self._heading.append(data)
        if self._cell is not None:
            self._cell.append(data)


def budget_tables(page: str) -> list[list[list[str]]]:
    """Return the rows (cells as text) of each uncertainty-budget table of ``page``."""
    parser = _Tables()
    parser.feed(page)
    return parser.tables


def test_the_page_tables_the_budget_line_by_line(tmp_path):
    data = load_samples(coil_csv(tmp_path))
    result = fit(data)
    budget, _ = budget_outputs(result, load_certificate(COIL_CERT), COIL_CERT, data=data)
    built = report.build_report(data, result, source='coil.csv', budget=budget)
    (table,) = budget_tables(built.html)
    head, rows = table[0], {row[0]: row for row in table[1:]}
    lines = list(budget.contributions)
    assert head == ['quantity', 'value', *lines, 'combined (k=1)', 'expanded (k=2)', 'unit']
    values, parts = derived_budget(result, budget)
    combined = np.sqrt(sum(std ** 2 for std in parts.values()))
    expected = [f'{label} {axis}' for label, _, _, axes in labelled_quantities(result)
                for axis in axes]
    assert list(rows) == expected
    for label, unit, start, axes in labelled_quantities(result):
        if unit == 'arcsec':
            continue   # shown in the angle unit the page picks; the offsets and scales suffice
        for i, axis in enumerate(axes):
            j = start + i
            row = rows[f'{label} {axis}']
            assert row[2:2 + len(lines)] == [format_sigma(parts[line][j]) for line in lines]
            assert row[-3:] == [format_sigma(combined[j]), format_sigma(2 * combined[j]), unit]
    # The coil residual field dominates the offsets, as the summary's budget lines say.
    assert float(rows['offset x'][2 + lines.index('coil residual field')]) > float(
        rows['offset x'][2 + lines.index('stat')])
    assert 'coil residual field' in built.html.split('<h2>Summary</h2>')[1].split('</pre>')[0]


def test_no_budget_table_without_a_certificate(tmp_path):
    data = load_samples(coil_csv(tmp_path))
    built = report.build_report(data, fit(data), source='coil.csv')
    assert budget_tables(built.html) == []


def test_magcal_report_takes_the_reference_certificate(tmp_path):
    path, out = coil_csv(tmp_path), tmp_path / 'report'
    assert main(['report', path, '--reference-certificate', COIL_CERT, '--out', str(out),
                 '--dpi', '20']) == 0
    (table,) = budget_tables((out / 'index.html').read_text(encoding='utf-8'))
    assert 'coil constant' in table[0] and len(table) == 1 + 9
    cal = tmp_path / 'cal.yaml'
    assert main(['fit', path, '--out', str(cal)]) == 0
    again = tmp_path / 'again'
    assert main(['report', path, '--calibration', str(cal), '--reference-certificate',
                 COIL_CERT, '--out', str(again), '--dpi', '20']) == 0
    assert len(budget_tables((again / 'index.html').read_text(encoding='utf-8'))) == 1
