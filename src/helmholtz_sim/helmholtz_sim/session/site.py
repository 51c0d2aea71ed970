"""The ``--site`` and ``--date`` of ``magcal session``'s scenarios, and their node parameters.

Also the options the vehicle scenarios (tumble, drone) check alike.
"""

from __future__ import annotations

import argparse

from magcal_node.calibration.errors import MagcalError


def parse_site_and_date(args: argparse.Namespace) -> None:
    """Set ``args.site_value`` and ``args.date_value`` from ``--site`` and ``--date``.

    No ``--site``: the default site; no ``--date``: None (today's, where the nodes need one).
    A bad value is a MagcalError naming both options.
    """
    from magcal_node.field.geomagnetic import DEFAULT_SITE, parse_date, parse_site

    try:
        args.site_value = parse_site(args.site) if args.site else DEFAULT_SITE
        args.date_value = parse_date(args.date) if args.date else None
    except ValueError as err:
        raise MagcalError(f'--site/--date: {err}') from None


def site_parameters(args: argparse.Namespace) -> dict:
    """Return a simulated source's site and date parameters (deg, m, ISO date; '': today)."""
    site = args.site_value
    return {'site_latitude_deg': float(site.latitude_deg),
            'site_longitude_deg': float(site.longitude_deg),
            'site_altitude_m': float(site.altitude_m),
            'date': args.date_value.isoformat() if args.date_value else ''}


def check_vehicle_options(args: argparse.Namespace, scenario: str, duration: tuple[float, float],
                          speed: float, reference: str, foreign: tuple[str, ...]) -> None:
    """Check the options a vehicle scenario shares with the others (MagcalError naming one).

    Parses ``--site``/``--date``; ``--duration`` defaults to ``duration[0]`` [s] and must lie
    in ``duration[1]``..3600 s; ``--speed`` defaults to ``speed``; ``--field`` may only be
    ``igrf`` (``reference`` says at what); the options ``foreign`` do not belong to it.
    """
    parse_site_and_date(args)
    if args.duration is None:
        args.duration = duration[0]
    if not duration[1] <= args.duration <= 3600.0:
        raise MagcalError(f'--duration must be {duration[1]:g}..3600 s, got {args.duration:g}')
    if args.speed is None:
        args.speed = speed
    if args.field is not None and args.field.strip().lower() != 'igrf':
        raise MagcalError(f'--scenario {scenario} calibrates against --field igrf {reference}, '
                          f'not {args.field}')
    for name in foreign:
        if getattr(args, name) is not None:
            raise MagcalError(f'--{name.replace("_", "-")} does not belong to --scenario '
                              f'{scenario}')
