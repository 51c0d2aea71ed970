"""Tests of the unit conversions at the edges (calibration/units.py)."""

from __future__ import annotations

import pytest

from magcal_node.calibration.errors import InputDataError
from magcal_node.calibration.units import (
    canonical_unit, parse_field, TESLA_PER_UNIT, tesla_per_unit, UnitsError)


@pytest.mark.parametrize('text, tesla', [
    ('50uT', 50e-6), ('0.5G', 0.5e-4), ('48500nT', 48500e-9), ('5e-5', 5e-5),
    (' -3 mT ', -3e-3), ('+.25T', 0.25), ('1.5E3pT', 1.5e-9), ('500mG', 500e-7),
    ('50µT', 50e-6), ('50μT', 50e-6), ('0.5gauss', 0.5e-4), ('1tesla', 1.0),
])
def test_a_field_value_is_read_in_tesla(text, tesla):
    assert parse_field(text) == pytest.approx(tesla, rel=1e-15)


def test_a_bare_number_is_read_in_the_default_unit():
    assert parse_field('48500', default_unit='nT') == pytest.approx(48500e-9, rel=1e-15)
    assert parse_field('50', default_unit='uT') == pytest.approx(50e-6, rel=1e-15)
    # A unit written in the text wins over the default.
    assert parse_field('0.5G', default_unit='nT') == pytest.approx(0.5e-4, rel=1e-15)


@pytest.mark.parametrize('unit', [u for u in TESLA_PER_UNIT if u != 'counts'])
def test_every_physical_unit_converts_with_its_table_scale(unit):
    assert parse_field(f'2{unit}') == pytest.approx(2.0 * TESLA_PER_UNIT[unit], rel=1e-15)


@pytest.mark.parametrize('text, fragment', [
    ('50 furlongs', "unknown unit 'furlongs'"),
    ('50counts', 'needs a physical unit'),
    ('12 count', 'needs a physical unit'),
    ('fifty uT', 'cannot read a field value'),
    ('', 'cannot read a field value'),
    ('50uT 3', 'cannot read a field value'),
    ('1e-5e3T', 'cannot read a field value'),
])
def test_a_field_value_that_is_not_one_is_refused_in_one_line(text, fragment):
    with pytest.raises(UnitsError, match=fragment) as err:
        parse_field(text)
    assert '\n' not in str(err.value)


def test_counts_are_refused_even_as_the_default_unit():
    with pytest.raises(UnitsError, match='physical unit'):
        parse_field('7', default_unit='counts')


def test_an_unknown_default_unit_is_refused():
    with pytest.raises(UnitsError, match="unknown unit 'kT'"):
        parse_field('7', default_unit='kT')


@pytest.mark.parametrize('alias, unit', [('µT', 'uT'), ('μT', 'uT'), ('gauss', 'G'),
                                         ('Gs', 'G'), ('tesla', 'T'), ('count', 'counts'),
                                         ('nT', 'nT')])
def test_aliases_have_one_canonical_spelling(alias, unit):
    assert canonical_unit(alias) == unit


def test_unit_names_are_case_sensitive():
    # mT and MT, or mG and MG, differ by 1e9: a wrong case is refused, never guessed.
    for name in ('MT', 'ut', 'g', 'NT'):
        with pytest.raises(UnitsError, match='use one of'):
            canonical_unit(name)


def test_tesla_per_unit_counts_have_no_physical_scale():
    assert tesla_per_unit('counts') == 1.0
    assert tesla_per_unit('µT') == 1e-6
    with pytest.raises(UnitsError):
        tesla_per_unit('Oe')


def test_a_units_error_is_an_input_error_and_a_value_error():
    assert issubclass(UnitsError, InputDataError)
    with pytest.raises(ValueError):
        parse_field('50 furlongs')
