"""The calibration library (numpy and scipy only), grouped by role.

At the root: :func:`fit` (:mod:`.fitting`, the front door), its result (:mod:`.result`), the
errors, units and warning codes. Below it, each subpackage imports only those under it
(``.importlinter``, contract ``calibration-layers``):

* ``operation``, ``presentation``, ``files``: calibration in operation, in orbit and over
  time; text for people; calibration files;
* ``estimators``: vector, scalar, Ørsted, thin shell;
* ``metrology``: Cramér-Rao bounds, observability, the budget, screening, heading error;
* ``inputs``: the samples, the free-mode sample set, the input checks, the resolved request;
* ``numerics`` and ``models``: factorizations, robust weights, least squares; the linear12
  and Ørsted models, frames, orientations, interference terms.

The names below are loaded on first use (PEP 562), so a process that needs one small module
(the simulated coil needs :mod:`.geometry`, the driver :mod:`.errors`) does not pay for the
estimators' imports: scipy's linear algebra and optimizers cost a node about a second of CPU
at every start, and the test suite starts a few hundred nodes.
"""

from __future__ import annotations

import importlib
from typing import Any

#: Each public name and the module of this package that defines it.
_SOURCES = {
    'CalibrationData': 'inputs.data',
    'CalibrationFileError': 'errors', 'InputDataError': 'errors', 'MagcalError': 'errors',
    'UnitsError': 'errors',
    'cramer_rao_bound': 'fitting', 'default_parameter_names': 'fitting', 'fit': 'fitting',
    'METHODS': 'models.catalog', 'MODELS': 'models.catalog',
    'load_calibration': 'files.persistence', 'save_calibration': 'files.persistence',
    'CalibrationResult': 'result',
    'format_summary': 'presentation.summary',
}

__all__ = sorted(_SOURCES)


def __getattr__(name: str) -> Any:
    """Return the public ``name``, importing the module that defines it on first use."""
    try:
        module = _SOURCES[name]
    except KeyError:
        raise AttributeError(f'module {__name__!r} has no attribute {name!r}') from None
    value = getattr(importlib.import_module(f'.{module}', __name__), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    """Return the public names (loaded or not) and the module's own."""
    return sorted(set(globals()) | set(__all__))
