"""`magcal report` of every shipped bag draws every figure and a page that links only to them."""

from __future__ import annotations

from html.parser import HTMLParser
import pathlib

import pytest

from magcal_node.cli import main

BAGS = pathlib.Path(__file__).resolve().parents[1] / 'bags'
SHIPPED = sorted(p.name for p in BAGS.iterdir() if (p / 'metadata.yaml').is_file())
FIGURES = ('sphere.png', 'modulus.png', 'residual_histogram.png', 'residual_time.png',
           'residual_temperature_sensor.png', 'residual_temperature_electronics.png',
           'coverage.png', 'correlation.png')
#: Shipped bags of free readings (no coil, no reference, no temperatures): their --field.
FREE_FIELD = {'handheld_qmc5883l': '50uT'}
TEMPERATURE_FIGURES = ('residual_temperature_sensor.png', 'residual_temperature_electronics.png')
#: Shipped bags of an orbit session: their report is the parameters over the windows.
ORBIT_FIGURES = {'orbit_short': ('parameters_over_time.png',)}


class Links(HTMLParser):
    def __init__(self):
        super().__init__()
        self.links = []

    def handle_starttag(self, tag, attrs):
        self.links += [value for name, value in attrs if name in ('src', 'href') and value]


def test_bags_are_shipped():
    assert {'helmholtz_default', 'outliers_drift'} <= set(SHIPPED)


@pytest.mark.parametrize('bag', SHIPPED)
def test_report_of_a_shipped_bag(bag, tmp_path, capsys):
    out = tmp_path / 'report'
    field = ['--field', FREE_FIELD[bag]] if bag in FREE_FIELD else []
    assert main(['report', str(BAGS / bag), '--out', str(out), '--dpi', '20', *field]) == 0
    printed = capsys.readouterr().out
    figures = ORBIT_FIGURES.get(bag, FIGURES)
    if bag in FREE_FIELD:
        figures = tuple(f for f in FIGURES if f not in TEMPERATURE_FIGURES)
        for name in TEMPERATURE_FIGURES:
            assert f'{name}: ' in printed and 'temperature not in this data' in printed
            assert not (out / name).exists()
    for name in figures:
        assert (out / name).read_bytes()[:8] == b'\x89PNG\r\n\x1a\n', name
    parser = Links()
    parser.feed((out / 'index.html').read_text())
    assert set(figures) <= set(parser.links)
    for link in parser.links:
        assert (out / link).is_file(), link
