"""The calibration library: models, estimators, bounds and files (numpy and scipy only).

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
    'CalibrationData': 'data',
    'CalibrationFileError': 'errors', 'InputDataError': 'errors', 'MagcalError': 'errors',
    'UnitsError': 'errors',
    'cramer_rao_bound': 'fitting', 'default_parameter_names': 'fitting', 'fit': 'fitting',
    'METHODS': 'models', 'MODELS': 'models',
    'load_calibration': 'persistence', 'save_calibration': 'persistence',
    'CalibrationResult': 'result',
    'format_summary': 'summary',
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
