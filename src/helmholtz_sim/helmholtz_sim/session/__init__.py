"""``magcal session``: a simulated calibration session, start to finish (the simulated lab).

A plugin of the ``magcal`` command line (magcal_node): setup.py registers
:mod:`.command` in the entry-point group ``magcal.commands``, which magcal_node's command line
reads. The modules, by scenario: :mod:`.command` the subcommand and the supervisor of the
``helmholtz`` (coil) and ``orsted`` (rotating platform) sessions, :mod:`.scenarios` their
nodes, options and checks, :mod:`.site` the ``--site`` and ``--date`` of the scenarios in the
Earth's field, :mod:`.tumble` a robot turned by hand, :mod:`.drone` a multirotor in flight,
:mod:`.orbit` a satellite (its fit, :mod:`magcal_node.cli.orbit_bag`, is magcal_node's).
"""
