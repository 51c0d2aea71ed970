"""A fit function for the fleet tests whose worker process dies on a log named ``poison``.

Importable by the LocalCluster's worker processes (they start with this process's
``sys.path``, where test/conftest.py put this folder), so a task can be given it by name.
"""

from __future__ import annotations

import argparse
import os

from magcal_node.cli.fit import fit_file


def fit_or_die(args: argparse.Namespace):
    """Fit ``args.file`` as magcal fit does, or end the worker process if it is ``poison``."""
    if 'poison' in os.path.basename(str(args.file)):
        os._exit(1)  # a worker lost at every try: a segfault, the OOM killer
    return fit_file(args)
