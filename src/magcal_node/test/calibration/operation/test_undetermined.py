"""Fit in operation: what the data cannot determine is named, and the rest still fitted."""

from __future__ import annotations

import dataclasses

import numpy as np

from magcal_node.calibration.models.interference import Regressor
from magcal_node.calibration.operation.fit import fit_operation
from magcal_node.calibration.operation.sim import simulate_operation


def test_a_channel_that_never_varies_has_no_coupling():
    data, truth = simulate_operation(6000, rng_seed=2, current='constant')
    result = fit_operation(data)
    assert result.success
    assert result.parameter_names == result.parameter_names[:12]
    assert result.interference == []
    assert 'c_battery_current' in result.unobservable
    (text,) = [t for t, c in zip(result.warnings, result.warning_codes)
               if c == 'channel_constant']
    assert 'battery_current (/battery_state:current) does not vary' in text
    # the constant stray field goes into the offset, which is otherwise right
    expected = truth.offset + 12.0 * truth.coupling
    assert np.all(np.abs(result.offset - expected) < 4 * result.std[9:12])


def test_a_channel_that_follows_another_is_named():
    data, _ = simulate_operation(6000, rng_seed=3)
    battery = data.regressors[0]
    copy = Regressor('copy', '/copy:current', 'A', battery.time, 2.0 * battery.value + 1.0)
    data.regressors = [battery, copy]
    result = fit_operation(data, blocks=0)
    assert result.success
    assert 'c_copy' in result.unobservable
    assert 'channel_constant' in result.warning_codes
    assert 'does not vary apart from the other terms' in ' '.join(result.warnings)
    assert [t.name for t in result.interference] == ['battery_current']


def test_a_delay_without_change_of_load_is_held_at_zero():
    data, truth = simulate_operation(6000, rng_seed=5, current='ramp', delay_s=0.3)
    result = fit_operation(data)
    assert result.success
    assert 'tau_battery_current' in result.unobservable
    assert 'tau_battery_current' not in result.parameter_names
    assert 'delay_undetermined' in result.warning_codes
    (term,) = result.interference
    assert term.delay_s == 0.0 and np.isnan(term.delay_std_s)
    # the coupling is still determined by the ramp (the delay moves the offset only)
    assert np.all(np.abs(term.coefficient - truth.coupling) < 4 * term.coefficient_std)


def test_a_channel_without_coupling_has_no_delay():
    data, _ = simulate_operation(6000, rng_seed=6, coupling=np.zeros(3))
    result = fit_operation(data, blocks=0)
    assert result.success
    assert 'tau_battery_current' in result.unobservable
    (term,) = result.interference
    assert np.all(np.abs(term.coefficient) < 4 * term.coefficient_std)


def test_a_vehicle_that_only_yawed_level_leaves_offsets_and_vertical_gains_open():
    data, _ = simulate_operation(6000, rng_seed=7, manoeuvre='level_yaw',
                                 mounting_name='ROLL_90', misalignment_deg=0.0)
    result = fit_operation(data)
    assert not result.success
    assert 'attitude_geometry' in result.warning_codes
    assert 'turned the field about one body axis only (as a vehicle that only yawed level' \
        in result.message
    assert result.unobservable[0] == 'offsets vs. response to a field along +z'
    # sensor y is vertical (ROLL_90): the M column of sensor y, and every offset
    assert set(result.unobservable[1:]) == {'M_xy', 'M_yy', 'M_zy', 'b_x', 'b_y', 'b_z'}
    assert np.all(np.isnan(result.parameters))


def test_a_level_yaw_with_a_tilted_sensor_opens_the_columns_it_tilts_into():
    data, _ = simulate_operation(6000, rng_seed=8, manoeuvre='level_yaw',
                                 mounting_name='PITCH_45', misalignment_deg=0.0)
    result = fit_operation(data)
    assert not result.success
    open_m = {name for name in result.unobservable if name.startswith('M_')}
    assert open_m == {f'M_{i}{j}' for i in 'xyz' for j in 'xz'}


def test_a_delay_beyond_the_search_is_flagged_at_its_edge():
    data, truth = simulate_operation(6000, rng_seed=9, delay_s=0.8)
    result = fit_operation(data, max_delay_s=0.5, blocks=0)
    assert 'delay_at_limit' in result.warning_codes
    assert result.interference[0].delay_s == 0.5
    wide = fit_operation(data, blocks=0)
    assert 'delay_at_limit' not in wide.warning_codes
    term = wide.interference[0]
    assert abs(term.delay_s - truth.delay_s) < 4 * term.delay_std_s


def test_a_vehicle_that_did_not_turn_is_told_to():
    data, _ = simulate_operation(3000, rng_seed=10, manoeuvre='level_yaw')
    still = data.attitude[:1].repeat(data.n_samples, axis=0)
    result = fit_operation(dataclasses.replace(data, attitude=still))
    assert not result.success
    assert 'the attitudes hardly changed' in result.message
    assert {f'M_{i}{j}' for i in 'xyz' for j in 'xyz'} <= set(result.unobservable)
