"""The orbit scenario's parameters and how they build the spacecraft (pure, no ROS).

The node :mod:`.orbit` declares :data:`PARAMETERS` and calls :func:`build_spacecraft`; a test
or a script calls it with the same values (``defaults()`` overridden) and gets the very
readings the node publishes (the noise is keyed by reading, :mod:`.orbit_spacecraft`).
"""

from __future__ import annotations

import datetime
import pathlib
from typing import Any, Callable, Mapping

from magcal_node.ros.node_support import ParameterRow
from magcal_node.sensor.model import load_sensor_config
from .orbit_model import ModelErrorField, OrbitModel, OrbitModelError
from .orbit_spacecraft import Spacecraft, SpacecraftConfig

#: The default TLE: a synthetic near-polar LEO like Ørsted's (96.5 deg, 670-850 km,
#: epoch 2026-12-24 00:00 UTC). Not a real satellite's elements (catalogue number 99901).
DEFAULT_TLE = ('1 99901U 26001A   26358.00000000  .00000100  00000-0  25000-4 0  9993\n'
               '2 99901  96.5000 250.0000 0110000 140.0000 220.0000 14.42618245    16\n')

_CRAFT = SpacecraftConfig()

#: Parameters: name, default, description (SI units).
PARAMETERS: list[ParameterRow] = [
    ParameterRow('tle', DEFAULT_TLE,
                 'The orbit: a two-line element set (text; an optional name line).'),
    ParameterRow('tle_file', '', 'A file holding the TLE (overrides tle when set).'),
    ParameterRow('days', 1.0, 'Length of the session [days of sim time].'),
    ParameterRow('period_s', 1.0, 'Reading period of every per-reading stream [s].'),
    ParameterRow('start_unix_s', 0.0, 'UTC Unix time of reading 0 [s] (0: the TLE epoch).'),
    ParameterRow('attitude', 'spin',
                 "Spacecraft attitude: 'nadir' or 'spin' (nadir turned about z)."),
    ParameterRow('spin_period_s', 600.0, 'Spin period about the nadir axis [s] (attitude spin).'),
    ParameterRow('sensor_config', '',
                 "Fluxgate's sensor YAML ('': magcal_node's sensor_orbit.yaml)."),
    ParameterRow('crustal_rms_T', 3.0e-9, 'Crustal field IGRF lacks, rms per component [T].'),
    ParameterRow('external_rms_T', 2.0e-9, 'External field IGRF lacks, rms [T].'),
    ParameterRow('camera_noise_arcsec', _CRAFT.camera_noise_arcsec,
                 'Star camera attitude noise, rms per axis [arcsec].'),
    ParameterRow('scalar_noise_T', _CRAFT.scalar_noise_T, 'Overhauser noise rms [T].'),
    ParameterRow('magnetorquer_coupling_T_per_A', list(_CRAFT.magnetorquer_coupling_T_per_A),
                 'Stray field at the fluxgate per magnetorquer current, 3x3 row-major, column k '
                 'channel k [T/A].'),
    ParameterRow('magnetorquer_max_A', _CRAFT.magnetorquer_max_A,
                 'Largest magnetorquer current [A].'),
    ParameterRow('sunlit_sensor_C', _CRAFT.sunlit_sensor_C,
                 "Sensor head zone's air in sunlight [degC]."),
    ParameterRow('eclipse_sensor_C', _CRAFT.eclipse_sensor_C,
                 "Sensor head zone's air in eclipse [degC]."),
    ParameterRow('sunlit_electronics_C', _CRAFT.sunlit_electronics_C,
                 "Electronics zone's air in sunlight [degC]."),
    ParameterRow('eclipse_electronics_C', _CRAFT.eclipse_electronics_C,
                 "Electronics zone's air in eclipse [degC]."),
    ParameterRow('drift_start_s', 0.0, 'Session time an injected offset drift begins [s].'),
    ParameterRow('drift_offset_T_per_s', [0.0, 0.0, 0.0],
                 'Injected offset drift from drift_start_s [T/s] (zero: none).'),
    ParameterRow('rng_seed', 0,
                 'Seed of every noise stream, the model-error field and the magnetorquers.'),
]


def defaults(**overrides: Any) -> dict[str, Any]:
    """Return the parameters' defaults with ``overrides`` (unknown names: ValueError)."""
    values = {row.name: row.default for row in PARAMETERS}
    unknown = sorted(set(overrides) - set(values))
    if unknown:
        raise ValueError(f'unknown orbit parameter(s): {", ".join(unknown)}')
    values.update(overrides)
    return values


def default_sensor_config() -> pathlib.Path:
    """Return magcal_node's ``config/sensor_orbit.yaml`` (installed share, else the source)."""
    try:
        from ament_index_python.packages import get_package_share_directory

        return pathlib.Path(get_package_share_directory('magcal_node')) / 'config' / \
            'sensor_orbit.yaml'
    except (ImportError, LookupError, ValueError):
        return (pathlib.Path(__file__).resolve().parents[2] / 'magcal_node' / 'config'
                / 'sensor_orbit.yaml')


def tle_text(get: Callable[[str], Any]) -> str:
    """Return the TLE text of the parameters (``tle_file`` read when set)."""
    path = str(get('tle_file'))
    if not path:
        return str(get('tle'))
    try:
        return pathlib.Path(path).read_text(encoding='utf-8')
    except OSError as err:
        raise OrbitModelError(f'cannot read the TLE file {path!r}: '
                              f'{err.strerror or err}') from None


def build_spacecraft(values: Mapping[str, Any] | Callable[[str], Any]) -> Spacecraft:
    """Return the session's :class:`Spacecraft` from parameter values (a mapping or a get)."""
    get = values.__getitem__ if isinstance(values, Mapping) else values
    error = ModelErrorField(float(get('crustal_rms_T')), float(get('external_rms_T')),
                            int(get('rng_seed')))
    orbit = OrbitModel(tle_text(get), str(get('attitude')), float(get('spin_period_s')),
                       model_error=error)
    sensor = load_sensor_config(str(get('sensor_config')) or default_sensor_config())
    craft = SpacecraftConfig(
        camera_noise_arcsec=float(get('camera_noise_arcsec')),
        scalar_noise_T=float(get('scalar_noise_T')),
        magnetorquer_coupling_T_per_A=tuple(float(v) for v in
                                            get('magnetorquer_coupling_T_per_A')),
        magnetorquer_max_A=float(get('magnetorquer_max_A')),
        sunlit_sensor_C=float(get('sunlit_sensor_C')),
        eclipse_sensor_C=float(get('eclipse_sensor_C')),
        sunlit_electronics_C=float(get('sunlit_electronics_C')),
        eclipse_electronics_C=float(get('eclipse_electronics_C')),
        drift_start_s=float(get('drift_start_s')),
        drift_offset_T_per_s=tuple(float(v) for v in get('drift_offset_T_per_s')),
        rng_seed=int(get('rng_seed')))
    days, period = float(get('days')), float(get('period_s'))
    if not 0.0 < days <= 30.0:
        raise ValueError(f'days must be in (0, 30], not {days:g}')
    start = float(get('start_unix_s')) or orbit.epoch_unix_s
    epoch = datetime.datetime.fromtimestamp(orbit.epoch_unix_s, datetime.timezone.utc)
    if abs(start - orbit.epoch_unix_s) > 30 * 86400.0:
        raise ValueError(f'start_unix_s is more than 30 days from the TLE epoch '
                         f'({epoch.isoformat()}): SGP4 degrades')
    return Spacecraft(orbit, sensor, craft, start, int(round(days * 86400.0 / period)), period)
