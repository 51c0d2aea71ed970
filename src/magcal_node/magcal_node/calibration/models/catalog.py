"""The models and methods ``fit`` knows, and their parameters' names, units and words.

``linear12`` (:mod:`.models.linear12`) and ``orsted``, ``orsted9`` (:mod:`.models.orsted`).
"""

from __future__ import annotations

from typing import Sequence

from .linear12 import LINEAR12_NAMES, SCALAR_LINEAR_NAMES
from .orsted import ORSTED_NAMES, ORSTED_STATIC

#: Model name -> the names of all its parameters.
MODELS: dict[str, tuple[str, ...]] = {
    'linear12': LINEAR12_NAMES,
    'orsted': ORSTED_NAMES,
    'orsted9': ORSTED_STATIC,
}

#: Estimators ``fit`` knows.
METHODS: tuple[str, ...] = ('auto', 'vector', 'scalar', 'thin_shell_bisection', 'orsted')


def is_orsted(model: str) -> bool:
    """Return True for the Ørsted family of models (``orsted``, ``orsted9``)."""
    return model.startswith('orsted')


def default_parameter_names(model: str, method: str) -> tuple[str, ...]:
    """Return the parameter names a method estimates for a model (before any dropping)."""
    if is_orsted(model):
        return MODELS[model]
    if method == 'scalar':
        return SCALAR_LINEAR_NAMES
    return LINEAR12_NAMES


def resolve_model_method(model: str, method: str, has_vector: bool) -> tuple[str, str]:
    """Return the (model, method) a request fits: one resolution for fit() and the CRLB.

    ``orsted`` is the Ørsted estimator, the scalar fit of an Ørsted model (``orsted`` when
    the model is linear12); ``auto`` is vector with reference vectors, else scalar.
    """
    if method == 'orsted':
        model = 'orsted' if model == 'linear12' else model
        method = 'scalar'
    if method == 'auto':
        method = 'vector' if has_vector else 'scalar'
    return model, method


def parameter_units(names: Sequence[str], counts: bool = False) -> list[str]:
    """Return the unit of each parameter name (raw in tesla, or in counts)."""
    raw = 'count' if counts else 'T'
    gain = 'T/count' if counts else '1'
    sens = 'count/T' if counts else '1'
    table = {'M': gain, 'b': raw, 'b0': raw, 'S0': sens, 'u': 'rad', 'bA': f'{raw}/degC',
             'bt': f'{raw}/s', 'SA': f'{sens}/degC' if counts else '1/degC',
             'SS': f'{sens}/degC' if counts else '1/degC',
             'St': f'{sens}/s' if counts else '1/s'}
    return [table[name.split('_')[0]] for name in names]


def describe_parameter(name: str) -> str:
    """Return a short description of a parameter in words, e.g. 'offset along z'."""
    group, _, index = name.partition('_')
    if group == 'b':
        return f'offset along {index}'
    if group == 'M':
        if index[0] == index[1]:
            return f'scale of axis {index[0]}'
        return f'cross-axis term {name}'
    words = {'b0': 'offset of axis {i}', 'S0': 'scale of axis {i}',
             'u': 'non-orthogonality angle {n}', 'bA': 'electronics-temperature coefficient '
             'of b_{i}', 'bt': 'drift of b_{i}', 'SA': 'electronics-temperature coefficient '
             'of S_{i}', 'SS': 'temperature coefficient of S_{i}', 'St': 'drift of S_{i}'}
    return words[group].format(i=index, n=name) + f' ({name})'
