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
    assert main(['report', str(BAGS / bag), '--out', str(out), '--dpi', '20']) == 0
    capsys.readouterr()
    for name in FIGURES:
        assert (out / name).read_bytes()[:8] == b'\x89PNG\r\n\x1a\n', name
    parser = Links()
    parser.feed((out / 'index.html').read_text())
    assert set(FIGURES) <= set(parser.links)
    for link in parser.links:
        assert (out / link).is_file(), link
