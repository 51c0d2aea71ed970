"""The ``--site`` and ``--date`` of ``magcal session``'s scenarios, and their node parameters."""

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
